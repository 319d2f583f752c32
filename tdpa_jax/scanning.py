"""A lax.scan that keeps every ``record_every``-th step's output: fixed-shape trajectories at any length."""
from __future__ import annotations

import jax


def recorded_scan(step, state, steps: int, record_every: int):
    """Run ``step: state -> (state, output)`` ``steps`` times.

    Returns (final state, outputs of steps record_every, 2 record_every, ... stacked on a leading
    axis of steps // record_every), or (state, None) when record_every <= 0. Unrecorded steps keep
    no output, so memory does not grow with the horizon.
    """
    def no_record(state, _):
        return step(state)[0], None

    if record_every <= 0:
        return jax.lax.scan(no_record, state, None, length=steps)[0], None

    def block(state, _):
        state = jax.lax.scan(no_record, state, None, length=record_every - 1)[0]
        return step(state)

    blocks, tail = divmod(steps, record_every)
    state, trajectory = jax.lax.scan(block, state, None, length=blocks)
    if tail:
        state = jax.lax.scan(no_record, state, None, length=tail)[0]
    return state, trajectory

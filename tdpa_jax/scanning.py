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


def checkpointed_scan(step, state, steps: int, segment: int | None = None):
    """The final state of ``steps`` applications of ``step: state -> (state, output)``, written for
    reverse mode with bounded memory: an outer scan over segments of ``segment`` steps (default
    ~sqrt(steps)), each segment rematerialised in the backward pass (``jax.checkpoint``), each step
    too. Reverse mode then keeps about steps / segment + segment carries instead of ``steps`` of them
    and their intermediates, for about one more forward pass of compute. Outputs are discarded."""
    if segment is None:
        segment = max(1, int(round(steps ** 0.5)))
    one = jax.checkpoint(lambda s, _: (step(s)[0], None))

    @jax.checkpoint
    def run_segment(s, _):
        return jax.lax.scan(one, s, None, length=segment)[0], None

    blocks, tail = divmod(steps, segment)
    state = jax.lax.scan(run_segment, state, None, length=blocks)[0]
    if tail:
        state = jax.lax.scan(one, state, None, length=tail)[0]
    return state

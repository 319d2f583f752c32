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


def checkpointed_scan(step, state, steps: int, segment: int | None = None, remat_steps: bool = False, unroll: int = 1):
    """The final state of ``steps`` applications of ``step: state -> (state, output)``, written for
    reverse mode with bounded memory: an outer scan over segments of ``segment`` steps (default
    ~sqrt(steps)), each segment rematerialised in the backward pass (``jax.checkpoint``). Reverse mode
    then keeps steps / segment carries and one segment's per-step residuals instead of all ``steps``
    steps' residuals, for one more forward pass of compute. Outputs are discarded.

    ``remat_steps`` also checkpoints each step inside a segment (one more forward pass, keeping one
    carry a step instead of the step's residuals); it pays only where a step's residuals are larger
    than its carry. In the TDPA loops they are not: the residuals are ~100 scalars, while the carry
    holds the ring buffers, which reverse mode does not need to save (reads and writes are linear in
    them), so the default is off (measured: the gradient/forward ratio drops by about one forward,
    bench/RESULTS.md). ``unroll`` is ``lax.scan``'s, for the steps inside a segment."""
    if segment is None:
        segment = max(1, int(round(steps ** 0.5)))

    def one(s, _):
        return step(s)[0], None

    if remat_steps:
        one = jax.checkpoint(one)

    @jax.checkpoint
    def run_segment(s, _):
        return jax.lax.scan(one, s, None, length=segment, unroll=unroll)[0], None

    blocks, tail = divmod(steps, segment)
    state = jax.lax.scan(run_segment, state, None, length=blocks)[0]
    if tail:
        state = jax.lax.scan(one, state, None, length=tail)[0]
    return state

"""A lax.scan that keeps every ``record_every``-th step's output: fixed-shape trajectories at any length."""
from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np


class Envelope(NamedTuple):
    """A decimated trajectory that keeps its peaks: ``sample`` is every record_every-th step's output
    (as without the envelope), ``low`` / ``high`` the elementwise min / max over the record_every steps
    of each window, so a plot drawn through them reaches every peak the metrics report."""

    sample: Any
    low: Any
    high: Any


def recorded_scan(step, state, steps: int, record_every: int, envelope: bool = False, unroll_off_cpu: int = 1):
    """Run ``step: state -> (state, output)`` ``steps`` times.

    Returns (final state, outputs of steps record_every, 2 record_every, ... stacked on a leading
    axis of steps // record_every), or (state, None) when record_every <= 0. Unrecorded steps keep
    no output, so memory does not grow with the horizon. With ``envelope`` the trajectory is an
    ``Envelope`` (sample, window min, window max): three times the memory, no more steps.

    ``unroll_off_cpu``: without a trajectory, the scan's ``unroll`` where the program is lowered for a GPU (or
    another non-CPU platform; ``lax.platform_dependent``, so one trace serves both): a small step is bound by
    its kernel launches there. A CPU keeps 1 (unrolling changes its fusions, so float32 results by rounding).
    """
    # jitted so that its trace is kept: eval_shape and the scans below trace it with the same avals,
    # and the second trace is then a cache hit (an MJX step traced twice doubled the tracing time)
    step = jax.jit(step)

    def no_record(state, _):
        return step(state)[0], None

    if record_every <= 0:
        rolled = lambda s: jax.lax.scan(no_record, s, None, length=steps)[0]  # noqa: E731
        if unroll_off_cpu == 1:
            return rolled(state), None
        unrolled = lambda s: jax.lax.scan(no_record, s, None, length=steps, unroll=unroll_off_cpu)[0]  # noqa: E731
        return jax.lax.platform_dependent(state, cpu=rolled, default=unrolled), None

    def block(state, _):
        state = jax.lax.scan(no_record, state, None, length=record_every - 1)[0]
        return step(state)

    def enveloped_block(state, _):
        def extend(carry, _):
            state, low, high, _last = carry
            state, out = step(state)
            return (state, jax.tree.map(jnp.minimum, low, out), jax.tree.map(jnp.maximum, high, out), out), None

        # the window's bounds start at each dtype's extremes, so the step is traced once (an MJX step
        # traced twice would double the compile time)
        shapes = jax.eval_shape(step, state)[1]
        low = jax.tree.map(lambda a: jnp.full(a.shape, _extreme(a.dtype, +1), a.dtype), shapes)
        high = jax.tree.map(lambda a: jnp.full(a.shape, _extreme(a.dtype, -1), a.dtype), shapes)
        last = jax.tree.map(lambda a: jnp.zeros(a.shape, a.dtype), shapes)
        state, low, high, last = jax.lax.scan(extend, (state, low, high, last), None, length=record_every)[0]
        return state, Envelope(last, low, high)  # the sample is the window's last step, as without the envelope

    blocks, tail = divmod(steps, record_every)
    state, trajectory = jax.lax.scan(enveloped_block if envelope else block, state, None, length=blocks)
    if tail:
        state = jax.lax.scan(no_record, state, None, length=tail)[0]
    return state, trajectory


def batched_from_start(start, run_from, in_axes):
    """``params -> run_from(params, start(params))`` vmapped over ``in_axes`` (a tree of 0 / None), the initial
    state broadcast to the whole batch in between.

    Same numbers as ``vmap(lambda p: run_from(p, start(p)))``, traced faster: vmap's rule for ``lax.scan``
    batches the scan's body again for as long as carries that entered unbatched (a zero, a model constant)
    come out batched, and each pass re-traces the whole body (the SAM step: four passes of ~1.4 s of its
    inner scan on a CPU). With every carry batched at the start one pass suffices."""
    def run(params):
        state = jax.vmap(start, in_axes=(in_axes,))(params)  # out_axes 0: unbatched leaves broadcast
        return jax.vmap(run_from, in_axes=(in_axes, 0))(params, state)

    return run


def _extreme(dtype, sign: int):
    """The largest (sign +1) or smallest (-1) value of ``dtype``: the identity of min / max."""
    if jnp.issubdtype(dtype, jnp.bool_):
        return sign > 0
    info = jnp.finfo(dtype) if jnp.issubdtype(dtype, jnp.inexact) else jnp.iinfo(dtype)
    return info.max if sign > 0 else info.min


def trajectory_arrays(records, skip: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
    """A recorded trajectory (NamedTuple of arrays, or an ``Envelope`` of them) as {field: array}; an
    envelope adds ``<field>_min`` and ``<field>_max`` for every field but the time ``t`` (the figures
    draw through them, ``io.plots.trace``). Fields in ``skip`` are left out."""
    if not isinstance(records, Envelope):
        return {k: np.asarray(v) for k, v in records._asdict().items() if k not in skip}
    arrays = trajectory_arrays(records.sample, skip)
    for bound, suffix in ((records.low, "_min"), (records.high, "_max")):
        arrays.update({k + suffix: np.asarray(v) for k, v in bound._asdict().items() if k not in skip and k != "t"})
    return arrays


def tree_bytes(tree) -> int:
    """The bytes of a pytree's arrays (or ShapeDtypeStructs)."""
    return sum(int(np.prod(x.shape)) * jnp.dtype(x.dtype).itemsize for x in jax.tree.leaves(tree))


def memory_optimal_segment(step, state, steps: int) -> int:
    """The segment length s that minimises reverse mode's memory through ``checkpointed_scan``:
    (steps / s) carries of C bytes plus one segment's s steps of residuals of R bytes each is smallest at
    s = sqrt(steps C / R). C and R come from the shapes alone (``jax.eval_shape`` of one step's vjp: no
    compute; R counts the residuals before XLA drops any, so s errs short, where memory is flatter).
    The TDPA loops carry their ring buffers (C ~6.6 kB a 1-DoF scenario) but keep ~0.2-0.7 kB of
    residuals a step, so s ~ 10 sqrt(steps), not sqrt(steps): a 20 s, batch-1024 gradient on an H100
    took 959 MB at sqrt(steps), 363 MB at 500 and 322 MB at 1000 steps, 381 MB at this choice (451), at the same
    speed (bench/RESULTS.md)."""
    carry = tree_bytes(state)
    residuals = tree_bytes(jax.eval_shape(lambda s: jax.vjp(lambda x: step(x)[0], s)[1], state))
    return int(min(steps, max(1, round((steps * carry / max(residuals, 1)) ** 0.5))))


def checkpointed_scan(step, state, steps: int, segment: int | None = None, remat_steps: bool = False, unroll: int = 1):
    """The final state of ``steps`` applications of ``step: state -> (state, output)``, written for
    reverse mode with bounded memory: an outer scan over segments of ``segment`` steps (default
    ``memory_optimal_segment``), each segment rematerialised in the backward pass (``jax.checkpoint``).
    Reverse mode then keeps steps / segment carries and one segment's per-step residuals instead of all
    ``steps`` steps' residuals, for one more forward pass of compute. ``segment = 0``: no checkpoints, a
    plain scan whose reverse mode keeps every step's residuals (memory growing with ``steps``), the fastest
    gradient where they fit (an H100: 5.2x a forward against 7.2x; this CPU 1.7-2.8x against 3.3-3.4x). Outputs are
    discarded.

    ``remat_steps`` also checkpoints each step inside a segment (one more forward pass, keeping one
    carry a step instead of the step's residuals); it pays only where a step's residuals are larger
    than its carry. In the TDPA loops they are not: the residuals are ~100 scalars, while the carry
    holds the ring buffers, which reverse mode does not need to save (reads and writes are linear in
    them), so the default is off (measured: the gradient/forward ratio drops by about one forward,
    bench/RESULTS.md). ``unroll`` is ``lax.scan``'s, for the steps inside a segment (or of the plain scan): on a
    GPU, where a small batch is bound by kernel launches, reverse mode through the plain scan unrolled 8 steps took
    2.3x a forward against 4.2x (an H200, the 1-DoF objective at batch 1024, bench/RESULTS.md session 25); on a
    CPU it is slower. Same numbers either way, to rounding."""
    # not jitted to share its trace with the segment's eval_shape (as recorded_scan does): a jitted step made
    # forward mode through the scan 6 % slower on an H100 (its jvp through the call)
    def one(s, _):
        return step(s)[0], None

    if remat_steps:
        one = jax.checkpoint(one)
    if segment == 0:
        return jax.lax.scan(one, state, None, length=steps, unroll=unroll)[0]
    if segment is None:
        segment = memory_optimal_segment(step, state, steps)

    @jax.checkpoint
    def run_segment(s, _):
        return jax.lax.scan(one, s, None, length=segment, unroll=unroll)[0], None

    blocks, tail = divmod(steps, segment)
    state = jax.lax.scan(run_segment, state, None, length=blocks)[0]
    if tail:
        state = jax.lax.scan(one, state, None, length=tail)[0]
    return state

"""What a reverse-mode gradient's loop bodies hold, per scan variant, from the compiled HLO (issue 22 item 3).

On a GPU at batch 1024 every kernel runs 1-3 us, so a reverse-mode gradient costs what its loops launch
(bench/RESULTS.md, session 6: 107 kernels a step against a forward's 14; 45 of them
dynamic-update-slices that stack each step's residuals one array at a time, 30 copies). This counts, in the
compiled program of this machine's backend, the instructions of every while body (weighted by its trip
count, then divided by the simulated steps): a proxy for the kernels a step that a CPU can give, and the
ratio of value+gradient to a forward on this machine. Variants:

- ``segments``: the library's default (``scanning.checkpointed_scan``);
- ``plain``: one lax.scan, every step's residuals kept;
- ``segments+steps``: every step checkpointed as well (the residual a step is its carry);
- ``packed-carry``: every step checkpointed, with the carry packed into one flat array per dtype around the
  step, so a step saves one array per dtype instead of one per carry leaf.

    python bench/experiments/reverse_ops.py [BATCH] [SECONDS] [VARIANTS]     e.g. 16 0.3 segments,packed-carry

Found on the 2-core CPU (session 21, float32, batch 16, 0.3 s; bench/RESULTS.md): the CPU's HLO is a poor
proxy for a GPU's kernels (threefry lowers to inner while loops there, and the dynamic-update-slices fuse),
so the op counts do not rank the variants; value+gradient / forward: segments 2.97x, plain 2.73x,
segments+steps 4.24x. ``packed-carry`` ran 34x slower and its gradient differed from the others by 27 % at
batch 16 (it agreed at batch 4): not a candidate. The GPU ranking needs ``bench/gpu_kinds.sh rev22``.
"""
import functools
import os
import re
import sys

os.environ.setdefault("JAX_ENABLE_X64", "0")
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from tdpa_jax.core import scanning  # noqa: E402
from tdpa_jax.engines import tune  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from gradient_problem import pack_by_dtype, timed, tune_1dof_problem, unpack_by_dtype  # noqa: E402

library_scan = scanning.checkpointed_scan


def plain_scan(step, state, steps, segment=None):
    return jax.lax.scan(lambda s, _: (step(s)[0], None), state, None, length=steps)[0]


def packed(state):
    """(flat arrays, one per dtype; the function that rebuilds the state from them)."""
    leaves, treedef = jax.tree_util.tree_flatten(state)
    flats, groups, shapes = pack_by_dtype(leaves)
    return flats, lambda flats: jax.tree_util.tree_unflatten(treedef, unpack_by_dtype(flats, groups, shapes))


def packed_carry_scan(step, state, steps, segment=None):
    """The library's scan with every step checkpointed, over the state packed into one flat array per dtype."""
    flats, unpack = packed(state)
    packed_step = lambda f: (packed(step(unpack(f))[0])[0], None)
    return unpack(library_scan(packed_step, flats, steps, segment, remat_steps=True))


VARIANTS = {
    "segments": library_scan,
    "plain": plain_scan,
    "segments+steps": functools.partial(library_scan, remat_steps=True),
    "packed-carry": packed_carry_scan,
}


def _opcode(line: str) -> str | None:
    """The opcode of an HLO instruction line ``%name = SHAPE opcode(operands), ...`` (SHAPE may be a tuple)."""
    _, eq, rest = line.partition(" = ")
    if not eq:
        return None
    rest = rest.strip()
    if rest.startswith("("):  # a tuple shape: skip to its closing parenthesis
        depth = 0
        for i, ch in enumerate(rest):
            depth += (ch == "(") - (ch == ")")
            if depth == 0:
                rest = rest[i + 1:]
                break
    else:
        rest = rest.split(" ", 1)[1] if " " in rest else ""
    m = re.match(r"\s*([\w\-]+)\(", rest)
    return m.group(1) if m else None


def loop_profile(hlo: str, steps: int) -> dict:
    """Instructions per simulated step in the while bodies, by opcode class (trip counts from XLA's
    backend config where it knows them; nested loops multiply)."""
    computations = {}
    for block in re.split(r"\n(?=\S)", hlo):
        m = re.match(r"(?:ENTRY )?%?([\w.\-]+)", block)
        if m:
            computations[m.group(1)] = block
    counts: dict = {}

    def walk(name, weight):
        body = computations.get(name, "")
        for line in body.splitlines()[1:]:
            op = _opcode(line)
            if op is None:
                continue
            if op == "while":
                trip = re.search(r'"known_trip_count":\{"n":"(\d+)"', line)
                body_name = re.search(r"body=%?([\w.\-]+)", line).group(1)
                walk(body_name, weight * (int(trip.group(1)) if trip else 1))
                continue
            if weight > 1 and op not in ("parameter", "get-tuple-element", "tuple", "constant", "bitcast"):
                key = op if op in ("dynamic-update-slice", "copy", "fusion", "dynamic-slice") else "other"
                counts[key] = counts.get(key, 0) + weight

    entry = re.search(r"ENTRY %?([\w.\-]+)", hlo).group(1)
    walk(entry, 1)
    return {k: round(v / steps, 1) for k, v in sorted(counts.items())}


batch = int(sys.argv[1]) if len(sys.argv) > 1 else 16
seconds = float(sys.argv[2]) if len(sys.argv) > 2 else 0.3
labels = sys.argv[3].split(",") if len(sys.argv) > 3 else list(VARIANTS)
spec, train, holdout, theta = tune_1dof_problem(batch, seconds)
steps = int(round(seconds * 1000))
forward = tune.Problem(spec, train, holdout)
t_forward = timed(forward.evaluate_train, theta)
print(f"{jax.devices()[0].device_kind}, batch {batch}, {seconds} s ({steps} steps), float {jnp.result_type(float)}")
print("forward", loop_profile(jax.jit(forward.evaluate_train).lower(theta).compile().as_text(), steps),
      f"{t_forward:.4f} s", flush=True)
reference = None
for label in labels:
    scanning.checkpointed_scan = VARIANTS[label]
    try:
        problem = tune.Problem(spec, train, holdout)
        t_grad = timed(problem.value_and_grad, theta)
        (value, _), grad = problem.value_and_grad(theta)
        compiled = jax.jit(problem.value_and_grad).lower(theta).compile()
    finally:
        scanning.checkpointed_scan = library_scan
    g = {k: float(v) for k, v in grad.items()}
    if not all(np.isfinite(v) for v in g.values()):
        raise SystemExit(f"{label}: the gradient is not finite ({g}): no time reported")
    reference = reference or g
    temp = getattr(compiled.memory_analysis(), "temp_size_in_bytes", 0) / 2**20
    print(label, loop_profile(compiled.as_text(), steps), f"ratio {t_grad / t_forward:.2f}, temp {temp:.1f} MiB, "
          f"gradient {g} (relative to the first: {max(abs(g[k] - reference[k]) / (abs(reference[k]) or 1) for k in g):.1e})",
          flush=True)

"""NEGATIVE RESULT, kept to start the follow-up from (bench/RESULTS.md, session 6): reverse mode through
the 1-DoF tune objective with each step's residuals packed into one array per dtype (a custom_vjp around
the step, symbolic zeros, only perturbed inputs differentiated). It cuts the compiled gradient's
dynamic-update-slice ops (134 -> 38) and gives the default's gradient (since the metrics' norms are
differentiable at 0), but on the CPU it is slower than the default. Not used by the library.

    python bench/experiments/packed_residuals.py BATCH SECONDS [hlo]     e.g. 16 0.3 hlo
"""
import functools
import math
import os
import sys

os.environ.setdefault("JAX_ENABLE_X64", "1")
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from jax.custom_derivatives import SymbolicZero  # noqa: E402

from tdpa_jax.core import scanning
from tdpa_jax.engines import tune  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from gradient_problem import pack_by_dtype, timed, tune_1dof_problem, unpack_by_dtype  # noqa: E402

_layouts = {}
_fns = {}


@functools.partial(jax.custom_vjp, nondiff_argnums=(0,))

def _call(f, *args):
    return f(*args)


def _fwd(f, *primals):
    values = [p.value for p in primals]
    perturbed = [p.perturbed for p in primals]
    idx = [i for i, p in enumerate(perturbed) if p]

    def of_perturbed(*xs):
        full = list(values)
        for i, x in zip(idx, xs):
            full[i] = x
        return f(*full)

    y, vjp_fn = jax.vjp(of_perturbed, *[values[i] for i in idx])
    leaves, treedef = jax.tree_util.tree_flatten(vjp_fn)
    flats, groups, shapes = pack_by_dtype(leaves)
    pattern = "".join("1" if p else "0" for p in perturbed)
    _layouts[(f, pattern)] = (treedef, shapes, groups, idx, len(values))
    print("packed residuals per instance:", {str(k): sum(math.prod(shapes[i]) for i in g) for k, g in groups.items()},
          f"({len(idx)} of {len(values)} inputs perturbed)")
    return y, {pattern: flats}  # the pattern rides in the residuals' tree structure to the matching bwd


def _bwd(f, res, ct):
    (pattern, flats), = res.items()
    treedef, shapes, groups, idx, n = _layouts[(f, pattern)]
    leaves = unpack_by_dtype(flats, groups, shapes)
    ct = jax.tree_util.tree_map(lambda c: jnp.zeros(c.shape, c.dtype) if isinstance(c, SymbolicZero) else c, ct,
                                is_leaf=lambda c: isinstance(c, SymbolicZero))
    cts = jax.tree_util.tree_unflatten(treedef, leaves)(ct)
    out = [None] * n
    for i, c in zip(idx, cts):
        out[i] = c
    return tuple(out)


_call.defvjp(_fwd, _bwd, symbolic_zeros=True)


def residuals_packed(fn):
    def wrapped(x):
        closed, out_shape = jax.make_jaxpr(fn, return_shape=True)(x)
        out_tree = jax.tree_util.tree_structure(out_shape)
        n_x = len(jax.tree_util.tree_leaves(x))
        key = (closed.jaxpr, out_tree)
        if key not in _fns:
            def f(*flat):
                return jax.tree_util.tree_unflatten(out_tree, jax.core.eval_jaxpr(closed.jaxpr, flat[n_x:], *flat[:n_x]))
            _fns[key] = f
        leaves = jax.tree_util.tree_leaves(x)
        return _call(_fns[key], *leaves, *closed.consts)
    return wrapped


orig = scanning.checkpointed_scan


def packed_scan(step, state, steps, segment=None):
    if segment is None:
        segment = max(1, int(round(steps ** 0.5)))
    one_state = residuals_packed(lambda s: step(s)[0])
    one = lambda s, _: (one_state(s), None)
    @jax.checkpoint
    def run_segment(s, _):
        return jax.lax.scan(one, s, None, length=segment)[0], None
    blocks, tail = divmod(steps, segment)
    state = jax.lax.scan(run_segment, state, None, length=blocks)[0]
    if tail:
        state = jax.lax.scan(one, state, None, length=tail)[0]
    return state


batch, seconds = int(sys.argv[1]), float(sys.argv[2])
spec, train, holdout, theta = tune_1dof_problem(batch, seconds)

p0 = tune.Problem(spec, train, holdout)
tf = timed(p0.evaluate_train, theta)
res = {}
for label, sc in (("segments", orig), ("packed", packed_scan)):
    scanning.checkpointed_scan = sc
    p = tune.Problem(spec, train, holdout)
    tg = timed(p.value_and_grad, theta)
    (J, _), g = p.value_and_grad(theta)
    if not all(np.all(np.isfinite(np.asarray(v))) for v in g.values()):
        raise SystemExit(f"{label}: the gradient is not finite ({ {k: float(v) for k, v in g.items()} }): no time reported")
    res[label] = (J, g)
    hlo = jax.jit(p.value_and_grad).lower(theta).compile().as_text() if len(sys.argv) > 3 else ""
    print(label, f"forward {tf:.4f} grad {tg:.4f} ratio {tg/tf:.2f}", "DUS", hlo.count("dynamic-update-slice("), "J", float(J), {k: float(v) for k, v in g.items()}, flush=True)

"""Small matrix products as elementwise work off the CPU (issue 22 item 2).

Measured on an H100 (bench/RESULTS.md, session 22): vmapped over 65536 states, the hinge/slide tree's
dynamics ran at 0.67x MJX's though it is 4.8x MJX's on the CPU. XLA:GPU turns each of its small
``dot_general``s (3x3, 3x13, 13x13 an instance) into a batched GEMM (cuBLAS, or a Triton GEMM fusion) that
fuses with nothing around it, and computes it in TF32 at float32's default precision. As a broadcast
multiply and a sum they are elementwise work that XLA fuses with its neighbours: the tree's dynamics
2.14e7 -> 3.10e7 instance-calls/s, ``wbc.whole_body`` 8.2e6 -> 9.1e6, and full float32 products (against
cuBLAS's TF32 the outputs differed by up to 0.14; at ``highest`` matmul precision by 2.4e-4). On the CPU the
same rewrite is 2x slower (XLA:CPU's dots are good at these sizes), so ``dots_as_products_off_cpu`` keeps
the CPU's program as it is, through ``lax.platform_dependent`` (the platform is chosen at lowering,
not from the process's default device).

``with_dots_as_products(f)`` evaluates ``f``'s jaxpr with every ``dot_general`` as multiply + sum (nested jit
calls included; other higher-order primitives, custom derivative rules among them, are bound as they are,
their dots left as dots); it composes with jit, vmap, jvp and grad like any jax function.
"""
import jax
import jax.numpy as jnp
from jax.extend import core as jex_core


def dot_as_product(lhs, rhs, dimension_numbers, preferred_element_type=None, **_):
    """``lax.dot_general(lhs, rhs, dimension_numbers)`` as a broadcast multiply and a sum.

    The contracted dimensions go right after the batch dimensions, ahead of the free ones: vmapped, the sum then
    runs over a middle dimension with the free ones minor (one thread an output element, reading along the
    contraction with the neighbouring threads' addresses adjacent), not over the minor dimension, which on a GPU
    is a row reduction of 3-13 elements a row."""
    (lhs_contract, rhs_contract), (lhs_batch, rhs_batch) = dimension_numbers
    lhs_free = [d for d in range(lhs.ndim) if d not in lhs_contract and d not in lhs_batch]
    rhs_free = [d for d in range(rhs.ndim) if d not in rhs_contract and d not in rhs_batch]
    # lhs -> (batch..., contract..., lhs_free..., 1 x len(rhs_free)); rhs -> (batch..., contract..., 1 x len(lhs_free), rhs_free...)
    lhs_t = jnp.transpose(lhs, [*lhs_batch, *lhs_contract, *lhs_free])
    rhs_t = jnp.transpose(rhs, [*rhs_batch, *rhs_contract, *rhs_free])
    nb, nl, nr, nc = len(lhs_batch), len(lhs_free), len(rhs_free), len(lhs_contract)
    lhs_e = lhs_t.reshape(lhs_t.shape + (1,) * nr)
    rhs_e = rhs_t.reshape(rhs_t.shape[:nb + nc] + (1,) * nl + rhs_t.shape[nb + nc:])
    out = jnp.sum(lhs_e * rhs_e, axis=tuple(range(nb, nb + nc)))
    return out.astype(preferred_element_type) if preferred_element_type is not None else out


def _eval(jaxpr, consts, *args):
    env = {}
    read = lambda v: v.val if isinstance(v, jex_core.Literal) else env[v]
    for var, val in zip(jaxpr.constvars, consts):
        env[var] = val
    for var, val in zip(jaxpr.invars, args):
        env[var] = val
    for eqn in jaxpr.eqns:
        invals = [read(v) for v in eqn.invars]
        name = eqn.primitive.name
        if name == "dot_general":
            outs = [dot_as_product(*invals, **eqn.params)]
        elif name in ("pjit", "jit", "closed_call", "core_call"):
            inner = eqn.params.get("jaxpr") or eqn.params.get("call_jaxpr")
            outs = _eval(inner.jaxpr, inner.consts, *invals)
        else:  # custom derivative rules too: bound as they are, so their rules stay (their dots are left as dots)
            bound = eqn.primitive.get_bind_params(eqn.params)  # (subfuns, params) in some jax versions, params in others
            subfuns, params = bound if isinstance(bound, tuple) else ((), bound)
            outs = eqn.primitive.bind(*subfuns, *invals, **params)
            outs = outs if eqn.primitive.multiple_results else [outs]
        for var, val in zip(eqn.outvars, outs):
            env[var] = val
    return [read(v) for v in jaxpr.outvars]


def _traced(f, args):
    """(``f``'s closed jaxpr at ``args``, its output tree structure)."""
    closed, out_shape = jax.make_jaxpr(f, return_shape=True)(*args)
    return closed, jax.tree_util.tree_structure(out_shape)


def _as_products(closed, tree):
    """The function of a traced ``closed`` jaxpr (outputs in ``tree``) with its dot_generals as products."""
    return lambda *args: jax.tree_util.tree_unflatten(tree, _eval(closed.jaxpr, closed.consts, *args))


def with_dots_as_products(f):
    """``f`` (arrays -> pytree of arrays; it may close over traced values) with every dot_general as a
    broadcast product and a sum: the same values up to the summation order's rounding."""
    return lambda *args: _as_products(*_traced(f, args))(*args)


def dots_as_products_off_cpu(f):
    """``f`` as it is where the program is lowered for a CPU, ``with_dots_as_products(f)`` elsewhere (GPU).
    ``f`` is traced once and both branches evaluate its jaxpr. The switch still costs tracing: the vmapped
    ``wbc.whole_body`` lowers in 2.3 s on the 2-core CPU against 1.0 s unswitched (2.4 s tracing f per branch)."""
    def switched(*args):
        closed, tree = _traced(f, args)
        as_written = lambda *a: jax.tree_util.tree_unflatten(tree, jex_core.jaxpr_as_fun(closed)(*a))
        return jax.lax.platform_dependent(*args, cpu=as_written, default=_as_products(closed, tree))
    return switched

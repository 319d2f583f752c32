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
``with_elementwise_linalg(f)`` rewrites also the small factorisations and solves (``cholesky``,
``triangular_solve``) as unrolled column steps of elementwise work (``cholesky_elementwise``,
``triangular_solve_elementwise``): on a GPU they are batched cuSOLVER / cuBLAS kernels that fuse with
nothing (a quarter of ``wbc.whole_body``'s time on an H100, bench/RESULTS.md session 23); unrolled, they are
elementwise work over the batch like the products. Measured (session 30): the controller-model teleop step
1.14x faster on an H200 and 1.07x on an H100, its compile 6-12 s longer, so ``wbc.whole_body`` uses them only
when asked (``unrolled_factorisations``, the SAM kinds' ``sim.factorisations = "unrolled"``).
``solve_off_cpu(a, b)`` is ``jnp.linalg.solve`` on the CPU and an elementwise Cholesky or pivoted LU elsewhere:
the SAM plant's two small solves a step (session 36: the controller-model teleop step 1.015x on an H200).
"""
import jax
import jax.numpy as jnp
import numpy as np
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


def cholesky_elementwise(a):
    """The lower Cholesky factor L of a symmetric positive definite ``a`` (..., n, n), L L^T = a, as
    ``lax.linalg.cholesky`` computes it (from a's lower triangle; NaN where a is not positive definite), written
    out as n right-looking column steps for a small static n: step j takes the pivot sqrt(A_jj), scales the
    column below it and subtracts that column's outer product from the trailing block. Each step is a few
    whole-matrix elementwise operations (masked to the trailing block), so under vmap the factorisation is
    elementwise work over the batch; the subtractions come in the order of the entry-by-entry
    (Cholesky-Banachiewicz) recurrence, which took ~n^3/6 scalar operations and 10x the compile (session 29)."""
    n = a.shape[-1]
    index = np.arange(n)
    A = a  # step j reads column j on and below the diagonal only: the upper triangle is never read
    columns = []
    for j in range(n):
        pivot = jnp.sqrt(A[..., j, j])
        below = jnp.where(index > j, A[..., :, j] / pivot[..., None], 0.0)
        columns.append(jnp.where(index == j, pivot[..., None], below))
        A = A - below[..., :, None] * below[..., None, :]
    return jnp.stack(columns, axis=-1)


def triangular_solve_elementwise(a, b, left_side=False, lower=False, transpose_a=False, conjugate_a=False,
                                 unit_diagonal=False):
    """``lax.linalg.triangular_solve``'s x (its arguments and conventions: op(a) x = b for ``left_side``,
    x op(a) = b otherwise, op(a) = a^T (conjugated if ``conjugate_a``) for ``transpose_a``; only a's triangle
    ``lower`` is read), written out as column-oriented forward or back substitution for a small static n: step i
    solves row i and subtracts its multiple (column i of op(a)) from the rows not yet solved, a few whole-matrix
    elementwise operations a step."""
    if not left_side:  # x op(a) = b  <=>  op(a)^T x^T = b^T
        swap = lambda m: jnp.swapaxes(m, -1, -2)
        return swap(triangular_solve_elementwise(a, swap(b), True, lower, not transpose_a, conjugate_a, unit_diagonal))
    if conjugate_a:
        a = jnp.conj(a)
    n = a.shape[-1]
    index = np.arange(n)
    op = jnp.swapaxes(a, -1, -2) if transpose_a else a
    forward = lower != transpose_a  # op(a) is lower triangular
    x = b
    for i in (range(n) if forward else range(n - 1, -1, -1)):
        solved = x[..., i, :] if unit_diagonal else x[..., i, :] / op[..., i, i, None]
        unsolved = (index > i) if forward else (index < i)
        multiples = jnp.where(unsolved, op[..., :, i], 0.0)
        x = jnp.where((index == i)[:, None], solved[..., None, :], x - multiples[..., :, None] * solved[..., None, :])
    return x


def spd_solve_elementwise(a, b):
    """x with a x = b for a symmetric positive definite ``a`` (..., n, n) and ``b`` (..., n) or (..., n, k): its
    Cholesky factor and both substitutions as elementwise work (``cholesky_elementwise``,
    ``triangular_solve_elementwise``), no LAPACK or cuSOLVER call.

    Why not ``jnp.linalg.solve``: on a CPU, jaxlib 0.10's batched LAPACK kernels split a batch over XLA's
    intra-op thread pool and wait for the parts on a thread of that same pool; two such solves running at once
    (a master and a slave device, stepped in the same loop) then wait for each other for ever, from a batch of
    about 1024 on a 2-core machine (bench/RESULTS.md, session 32). On a GPU it is a batched kernel that fuses
    with nothing; here it is elementwise work over the batch (the SE(3) device loop 1.26x on an H100)."""
    vector = b.ndim == a.ndim - 1
    rhs = b[..., None] if vector else b
    L = cholesky_elementwise(a)
    y = triangular_solve_elementwise(L, rhs, left_side=True, lower=True)
    x = triangular_solve_elementwise(L, y, left_side=True, lower=True, transpose_a=True)
    return x[..., 0] if vector else x


def lu_solve_elementwise(a, b):
    """x with a x = b for a general nonsingular ``a`` (..., n, n) and ``b`` (..., n) or (..., n, k): Gaussian
    elimination with partial pivoting (LAPACK's ``getrf`` choice: the first row of largest magnitude in the pivot
    column) and back substitution (``triangular_solve_elementwise``), for a small static n. The pivot search and
    the row swap are selects over the rows, so under vmap it is elementwise work over the batch (a batched
    ``jnp.linalg.solve`` on a GPU is cuSOLVER's LU, pivot and substitution kernels, which fuse with nothing)."""
    vector = b.ndim == a.ndim - 1
    x = b[..., None] if vector else b
    n = a.shape[-1]
    index = np.arange(n)
    A = a
    for j in range(n):
        best, pivot_row = jnp.abs(A[..., j, j]), jnp.full(A.shape[:-2], j)
        for i in range(j + 1, n):  # strictly larger: the first of equal magnitudes, as getrf
            larger = jnp.abs(A[..., i, j]) > best
            best, pivot_row = jnp.where(larger, jnp.abs(A[..., i, j]), best), jnp.where(larger, i, pivot_row)
        is_pivot = index == pivot_row[..., None]  # (..., n)
        swapped = lambda m: _swap_rows(m, j, is_pivot)  # noqa: E731
        A, x = swapped(A), swapped(x)
        factors = jnp.where(index > j, A[..., :, j] / A[..., j, j, None], 0.0)
        A = A - factors[..., :, None] * A[..., j, None, :]
        x = x - factors[..., :, None] * x[..., j, None, :]
    x = triangular_solve_elementwise(A, x, left_side=True, lower=False)
    return x[..., 0] if vector else x


def _swap_rows(m, j, is_pivot):
    """``m`` (..., n, k) with row j and the row ``is_pivot`` marks (one-hot (..., n)) exchanged, as selects."""
    pivot = sum(jnp.where(is_pivot[..., i, None], m[..., i, :], 0.0) for i in range(m.shape[-2]))
    row_j = m[..., j, :]
    rows = is_pivot[..., :, None]
    return jnp.where((np.arange(m.shape[-2]) == j)[:, None], pivot[..., None, :], jnp.where(rows, row_j[..., None, :], m))


def solve_off_cpu(a, b, positive_definite: bool = False):
    """``jnp.linalg.solve(a, b)`` where the program is lowered for a CPU (its program unchanged), elsewhere (GPU)
    as elementwise work: ``spd_solve_elementwise`` for a symmetric positive definite ``a``
    (``positive_definite``), else ``lu_solve_elementwise``."""
    elementwise = spd_solve_elementwise if positive_definite else lu_solve_elementwise
    return jax.lax.platform_dependent(a, b, cpu=jnp.linalg.solve, default=elementwise)


def _dot_rule(invals, params):
    return [dot_as_product(*invals, **params)]


def _cholesky_rule(invals, params):
    (a,) = invals
    if params.get("symmetrize_input", False):
        a = 0.5 * (a + jnp.conj(jnp.swapaxes(a, -1, -2)))
    return [cholesky_elementwise(a)]


def _triangular_solve_rule(invals, params):
    return [triangular_solve_elementwise(*invals, **params)]


DOTS = {"dot_general": _dot_rule}  # primitive name -> rule(input values, params) -> output values
LINALG = {**DOTS, "cholesky": _cholesky_rule, "triangular_solve": _triangular_solve_rule}


def _eval(jaxpr, consts, *args, rules=DOTS):
    env = {}
    read = lambda v: v.val if isinstance(v, jex_core.Literal) else env[v]
    for var, val in zip(jaxpr.constvars, consts):
        env[var] = val
    for var, val in zip(jaxpr.invars, args):
        env[var] = val
    for eqn in jaxpr.eqns:
        invals = [read(v) for v in eqn.invars]
        name = eqn.primitive.name
        if name in rules:
            outs = rules[name](invals, eqn.params)
        elif name in ("pjit", "jit", "closed_call", "core_call"):
            inner = eqn.params.get("jaxpr") or eqn.params.get("call_jaxpr")
            outs = _eval(inner.jaxpr, inner.consts, *invals, rules=rules)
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


def _rewritten(closed, tree, rules=DOTS):
    """The function of a traced ``closed`` jaxpr (outputs in ``tree``) with the primitives of ``rules`` rewritten."""
    return lambda *args: jax.tree_util.tree_unflatten(tree, _eval(closed.jaxpr, closed.consts, *args, rules=rules))


def with_dots_as_products(f):
    """``f`` (arrays -> pytree of arrays; it may close over traced values) with every dot_general as a
    broadcast product and a sum: the same values up to the summation order's rounding."""
    return lambda *args: _rewritten(*_traced(f, args))(*args)


def with_elementwise_linalg(f):
    """``with_dots_as_products(f)`` with also every Cholesky factorisation and triangular solve unrolled
    (``cholesky_elementwise``, ``triangular_solve_elementwise``): the same values up to rounding."""
    return lambda *args: _rewritten(*_traced(f, args), rules=LINALG)(*args)


def dots_as_products_off_cpu(f, linalg: bool = False):
    """``f`` as it is where the program is lowered for a CPU, ``with_dots_as_products(f)`` elsewhere (GPU;
    ``with_elementwise_linalg(f)`` with ``linalg``). ``f`` is traced once and both branches evaluate its jaxpr.
    The switch still costs tracing: the vmapped ``wbc.whole_body`` lowers in 2.3 s on the 2-core CPU against
    1.0 s unswitched (2.4 s tracing f per branch)."""
    def switched(*args):
        closed, tree = _traced(f, args)
        as_written = lambda *a: jax.tree_util.tree_unflatten(tree, jex_core.jaxpr_as_fun(closed)(*a))
        return jax.lax.platform_dependent(*args, cpu=as_written,
                                          default=_rewritten(closed, tree, LINALG if linalg else DOTS))
    return switched

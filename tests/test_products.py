"""``core.products``: a dot_general as multiply + sum gives lax.dot_general's values for every layout of
batch, free and contracting dimensions, the unrolled Cholesky and triangular solves give lax.linalg's for every
option, and the rewrites compose with vmap, jvp and grad."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import primitive_count

from tdpa_jax.core import products

# (lhs shape, rhs shape, ((lhs contracting, rhs contracting), (lhs batch, rhs batch)))
LAYOUTS = [
    ((3, 4), (4, 5), (((1,), (0,)), ((), ()))),  # matrix @ matrix
    ((4,), (4, 5), (((0,), (0,)), ((), ()))),  # vector @ matrix
    ((3, 4), (4,), (((1,), (0,)), ((), ()))),  # matrix @ vector
    ((4,), (4,), (((0,), (0,)), ((), ()))),  # inner product
    ((3,), (5,), (((), ()), ((), ()))),  # outer product
    ((2, 3, 4), (2, 4, 5), (((2,), (1,)), ((0,), (0,)))),  # batched
    ((4, 2, 3), (5, 4, 2), (((0,), (1,)), ((1,), (2,)))),  # batch and contraction in the middle
    ((3, 4, 6), (6, 4, 5), (((1, 2), (1, 0)), ((), ()))),  # two contracting dimensions
    ((2, 3, 4, 7), (4, 2, 5, 6), (((2,), (0,)), ((0,), (1,)))),  # two free dimensions each side
]


def names(jaxpr) -> set[str]:
    """The primitives in ``jaxpr`` and every jaxpr nested in it."""
    from jax.extend.core import jaxprs_in_params

    return {e.primitive.name for e in jaxpr.eqns} | {n for e in jaxpr.eqns for j in jaxprs_in_params(e.params)
                                                     for n in names(j)}


@pytest.mark.parametrize("lhs_shape, rhs_shape, dims", LAYOUTS)
def test_dot_as_product_is_dot_general(lhs_shape, rhs_shape, dims):
    rng = np.random.default_rng(len(lhs_shape) * 10 + len(rhs_shape))
    lhs, rhs = rng.normal(size=lhs_shape), rng.normal(size=rhs_shape)
    expected = jax.lax.dot_general(lhs, rhs, dims)
    got = products.dot_as_product(jnp.asarray(lhs), jnp.asarray(rhs), dims)
    assert got.shape == expected.shape
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12)


def test_a_rewritten_function_under_jit_vmap_and_grad():
    rng = np.random.default_rng(0)
    A, x = jnp.asarray(rng.normal(size=(6, 3, 3))), jnp.asarray(rng.normal(size=(6, 3)))

    def f(A, x):  # nested jit, a solve (a higher-order primitive, bound as it is) and matrix products
        inner = jax.jit(lambda A, x: A.T @ (A @ x))
        return jnp.sum(jnp.linalg.solve(A @ A.T + 3 * jnp.eye(3), inner(A, x)) * x)

    g = products.with_dots_as_products(f)
    loss = lambda fn: lambda A: jnp.sum(jax.vmap(fn)(A, x))
    np.testing.assert_allclose(jax.jit(loss(g))(A), loss(f)(A), rtol=1e-12)
    np.testing.assert_allclose(jax.grad(loss(g))(A), jax.grad(loss(f))(A), rtol=1e-10, atol=1e-12)
    assert primitive_count(jax.make_jaxpr(f)(A[0], x[0]).jaxpr, "dot_general") > 3  # the nested jit's two among them
    # none left but those of the solve (a higher-order primitive, bound as it is)
    assert primitive_count(jax.make_jaxpr(g)(A[0], x[0]).jaxpr, "dot_general") == primitive_count(jax.make_jaxpr(
        lambda A, x: jnp.linalg.solve(A @ A.T + 3 * jnp.eye(3), x))(A[0], x[0]).jaxpr, "dot_general") - 1
    # closing over a traced value (a batched model field in the library's use)
    closed = jax.vmap(lambda A, x: products.with_dots_as_products(lambda x: A @ x)(x))(A, x)
    np.testing.assert_allclose(closed, jnp.einsum("bij,bj->bi", A, x), rtol=1e-12)


def spd_with_garbage_above(rng, shape):
    """Symmetric positive definite matrices (..., n, n) whose strict upper triangle is overwritten with noise:
    a Cholesky that reads only the lower triangle (as lax's does) must not see it."""
    n = shape[-1]
    G = rng.normal(size=shape)
    A = G @ np.swapaxes(G, -1, -2) + n * np.eye(n)
    return np.where(np.triu(np.ones((n, n)), 1) > 0, rng.normal(size=shape), A), A


@pytest.mark.parametrize("shape", [(1, 1), (6, 6), (13, 13), (2, 3, 7, 7)])
def test_elementwise_cholesky_is_lax_cholesky(shape):
    rng = np.random.default_rng(shape[-1])
    A_stored, A = spd_with_garbage_above(rng, shape)
    expected = jax.lax.linalg.cholesky(jnp.asarray(A_stored), symmetrize_input=False)
    got = products.cholesky_elementwise(jnp.asarray(A_stored))
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(got @ np.swapaxes(got, -1, -2), A, rtol=1e-12, atol=1e-12)
    assert np.all(np.triu(np.asarray(got), 1) == 0)
    indefinite = A.copy()
    indefinite[..., -1, -1] = -1.0
    assert not np.all(np.isfinite(products.cholesky_elementwise(jnp.asarray(indefinite))))  # as lax: NaN, no error


@pytest.mark.parametrize("left_side", [True, False])
@pytest.mark.parametrize("lower", [True, False])
@pytest.mark.parametrize("transpose_a", [True, False])
@pytest.mark.parametrize("unit_diagonal", [True, False])
def test_elementwise_triangular_solve_is_lax_triangular_solve(left_side, lower, transpose_a, unit_diagonal):
    rng = np.random.default_rng(7)
    n, k = 7, 3
    a = rng.normal(size=(2, n, n)) + 4 * np.eye(n)  # both triangles filled: only `lower`'s may be read
    b = rng.normal(size=(2, n, k) if left_side else (2, k, n))
    options = dict(left_side=left_side, lower=lower, transpose_a=transpose_a, unit_diagonal=unit_diagonal)
    expected = jax.lax.linalg.triangular_solve(jnp.asarray(a), jnp.asarray(b), **options)
    got = products.triangular_solve_elementwise(jnp.asarray(a), jnp.asarray(b), **options)
    np.testing.assert_allclose(got, expected, rtol=1e-11, atol=1e-12)


@pytest.mark.parametrize("rhs_shape", [(6,), (6, 3)])
def test_elementwise_spd_solve_is_a_solve_with_its_gradient_and_no_factorisation_call(rhs_shape):
    rng = np.random.default_rng(13)
    _, A = spd_with_garbage_above(rng, (4, 6, 6))
    A, b = jnp.asarray(A), jnp.asarray(rng.normal(size=(4, *rhs_shape)))
    reference = jax.vmap(jnp.linalg.solve)  # one system an instance, b a vector or a matrix
    np.testing.assert_allclose(products.spd_solve_elementwise(A, b), reference(A, b), rtol=1e-12, atol=1e-13)
    assert not {"lu", "cholesky", "triangular_solve"} & names(jax.make_jaxpr(products.spd_solve_elementwise)(A, b).jaxpr)
    dA = rng.normal(size=A.shape)
    dA, db = jnp.asarray(dA + np.swapaxes(dA, -1, -2)), jnp.asarray(rng.normal(size=b.shape))  # A stays symmetric
    _, got = jax.jvp(products.spd_solve_elementwise, (A, b), (dA, db))
    _, expected = jax.jvp(reference, (A, b), (dA, db))
    np.testing.assert_allclose(got, expected, rtol=1e-10, atol=1e-12)
    loss = lambda solve: lambda b: jnp.sum(jnp.sin(solve(A, b)))
    np.testing.assert_allclose(jax.grad(loss(products.spd_solve_elementwise))(b), jax.grad(loss(reference))(b),
                               rtol=1e-10, atol=1e-12)


def test_linalg_rewrite_leaves_no_factorisation_and_keeps_values_and_gradients():
    rng = np.random.default_rng(5)
    A, x = jnp.asarray(rng.normal(size=(4, 5, 5))), jnp.asarray(rng.normal(size=(4, 5, 2)))

    def f(A, x):  # cho_factor / cho_solve (a cholesky and two triangular solves inside nested jits) and products
        factor = jax.scipy.linalg.cho_factor(A @ A.T + 5 * jnp.eye(5))
        return jnp.sum(jax.scipy.linalg.cho_solve(factor, x) * x) + jnp.sum(jnp.diagonal(factor[0]))

    g = products.with_elementwise_linalg(f)
    assert {"cholesky", "triangular_solve"} <= names(jax.make_jaxpr(f)(A[0], x[0]).jaxpr)
    assert not {"cholesky", "triangular_solve", "dot_general"} & names(jax.make_jaxpr(g)(A[0], x[0]).jaxpr)
    loss = lambda fn: lambda A: jnp.sum(jax.vmap(fn)(A, x))
    value_and_grad = lambda fn: jax.jit(jax.value_and_grad(loss(fn)))(A)  # jitted: eager, the unrolled graph is slow
    (value, grad), (value_ref, grad_ref) = value_and_grad(g), value_and_grad(f)
    np.testing.assert_allclose(value, value_ref, rtol=1e-12)
    np.testing.assert_allclose(grad, grad_ref, rtol=1e-10, atol=1e-12)


def test_cholesky_rule_symmetrizes_where_the_primitive_asks():
    """A cholesky primitive that symmetrizes its input itself (as lax's can) gets the same from the rule."""
    rng = np.random.default_rng(11)
    _, A = spd_with_garbage_above(rng, (6, 6))
    skewed = jnp.asarray(A + 0.1 * rng.normal(size=(6, 6)))
    (got,) = products._cholesky_rule([skewed], {"symmetrize_input": True})
    np.testing.assert_allclose(got, jax.lax.linalg.cholesky(skewed, symmetrize_input=True), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("linalg", [False, True])
def test_the_platform_switch_rewrites_only_the_non_cpu_branch(linalg):
    """``dots_as_products_off_cpu``: one branch (the CPU's) as written, the other with the dots rewritten, and
    with ``linalg`` the factorisations and triangular solves too."""
    def f(A, x):
        return jax.scipy.linalg.cho_solve(jax.scipy.linalg.cho_factor(A @ A.T + 5 * jnp.eye(5)), x)

    A, x = jnp.eye(5), jnp.ones(5)
    switched = jax.make_jaxpr(products.dots_as_products_off_cpu(f, linalg=linalg))(A, x).jaxpr
    (cond,) = [e for e in switched.eqns if e.primitive.name == "cond"]
    branches = sorted((names(b.jaxpr) for b in cond.params["branches"]), key=lambda n: "dot_general" in n)
    rewritten, as_written = branches
    assert {"dot_general", "cholesky", "triangular_solve"} <= as_written
    assert "dot_general" not in rewritten
    assert bool({"cholesky", "triangular_solve"} & rewritten) is not linalg


@pytest.mark.parametrize("n", [1, 2, 6, 13])
@pytest.mark.parametrize("rhs", ["vector", "matrix"])
def test_elementwise_lu_solve_pivots_as_lapack_and_solves(n, rhs):
    """``lu_solve_elementwise``: the solution of a general system, where the leading entry is 0 (no solve without a
    row exchange) or far smaller than one below it, with no factorisation call."""
    rng = np.random.default_rng(n)
    a = rng.normal(size=(8, n, n))
    if n > 1:
        a[:4, 0, 0] = 0.0  # a row exchange needed
        a[4:, 0, 0] = 1e-9  # pivoting needed for accuracy: without it the error is ~1e-7
        a[4:, 1:, 1:] += 2 * np.eye(n - 1)
    b = rng.normal(size=(8, n) if rhs == "vector" else (8, n, 3))
    got = jax.vmap(products.lu_solve_elementwise)(jnp.asarray(a), jnp.asarray(b))
    expected = jax.vmap(jnp.linalg.solve)(jnp.asarray(a), jnp.asarray(b))
    np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-11)
    assert not {"lu", "cholesky", "triangular_solve"} & names(jax.make_jaxpr(products.lu_solve_elementwise)(a[0], b[0]).jaxpr)


def test_elementwise_lu_solve_has_the_solves_derivatives():
    rng = np.random.default_rng(3)
    a, b = jnp.asarray(rng.normal(size=(5, 5)) + 3 * np.eye(5)), jnp.asarray(rng.normal(size=5))
    da, db = jnp.asarray(rng.normal(size=(5, 5))), jnp.asarray(rng.normal(size=5))
    _, got = jax.jvp(products.lu_solve_elementwise, (a, b), (da, db))
    _, expected = jax.jvp(jnp.linalg.solve, (a, b), (da, db))
    np.testing.assert_allclose(got, expected, rtol=1e-10, atol=1e-12)
    loss = lambda solve: lambda a: jnp.sum(jnp.sin(solve(a, b)))
    np.testing.assert_allclose(jax.grad(loss(products.lu_solve_elementwise))(a), jax.grad(loss(jnp.linalg.solve))(a),
                               rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("positive_definite", [False, True])
def test_solve_off_cpu_keeps_lapack_on_the_cpu_and_solves_elementwise_elsewhere(positive_definite):
    """``solve_off_cpu``: the CPU branch is ``jnp.linalg.solve`` as it was (the same bits), the other branch an
    elementwise solve (no factorisation primitive) with the same solution."""
    rng = np.random.default_rng(17)
    _, A = spd_with_garbage_above(rng, (6, 6))
    A, b = jnp.asarray(A), jnp.asarray(rng.normal(size=6))
    np.testing.assert_array_equal(products.solve_off_cpu(A, b, positive_definite), jnp.linalg.solve(A, b))
    switched = jax.make_jaxpr(lambda A, b: products.solve_off_cpu(A, b, positive_definite))(A, b).jaxpr
    (cond,) = [e for e in switched.eqns if e.primitive.name == "cond"]
    branches = sorted((names(br.jaxpr) for br in cond.params["branches"]), key=lambda n: "lu" in n)
    elementwise_branch, cpu_branch = branches
    assert "lu" in cpu_branch and not {"lu", "cholesky", "triangular_solve"} & elementwise_branch
    elementwise = products.spd_solve_elementwise if positive_definite else products.lu_solve_elementwise
    np.testing.assert_allclose(elementwise(A, b), jnp.linalg.solve(A, b), rtol=1e-12, atol=1e-13)

"""``core.products``: a dot_general as multiply + sum gives lax.dot_general's values for every layout of
batch, free and contracting dimensions, and composes with vmap, jvp and grad."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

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


def dot_generals(jaxpr) -> int:
    """dot_generals in ``jaxpr`` and every jaxpr nested in it (jit calls, solves, custom rules)."""
    from jax.extend.core import jaxprs_in_params

    return sum((e.primitive.name == "dot_general") + sum(dot_generals(j) for j in jaxprs_in_params(e.params))
               for e in jaxpr.eqns)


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
    assert dot_generals(jax.make_jaxpr(f)(A[0], x[0]).jaxpr) > 3  # the nested jit's two among them
    # none left but those of the solve (a higher-order primitive, bound as it is)
    assert dot_generals(jax.make_jaxpr(g)(A[0], x[0]).jaxpr) == dot_generals(jax.make_jaxpr(
        lambda A, x: jnp.linalg.solve(A @ A.T + 3 * jnp.eye(3), x))(A[0], x[0]).jaxpr) - 1
    # closing over a traced value (a batched model field in the library's use)
    closed = jax.vmap(lambda A, x: products.with_dots_as_products(lambda x: A @ x)(x))(A, x)
    np.testing.assert_allclose(closed, jnp.einsum("bij,bj->bi", A, x), rtol=1e-12)

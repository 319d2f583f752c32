"""Lie-group identities over random inputs, near identity and near pi, on batch shapes; finite gradients."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tdpa_jax.core import lie

rng = np.random.default_rng(0)


def _rotvecs(n):
    """Random rotation vectors: generic, tiny (Taylor branch), and angles within 1e-7 of pi."""
    axes = rng.normal(size=(3 * n, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate([rng.uniform(0, np.pi, n), 10.0 ** rng.uniform(-12, -2, n), np.pi - 10.0 ** rng.uniform(-7, -2, n)])
    return jnp.asarray(axes * angles[:, None])


def _poses(n):
    phi = _rotvecs(n)
    return lie.SE3(lie.so3_exp(phi), jnp.asarray(rng.normal(size=(phi.shape[0], 3))))


def test_hat_vee_cross():
    a, b = rng.normal(size=(2, 5, 3))
    np.testing.assert_allclose(lie.hat(a) @ b[..., None], np.cross(a, b)[..., None], atol=1e-14)
    np.testing.assert_allclose(lie.vee(lie.hat(a)), a)
    V = rng.normal(size=(4, 6))
    np.testing.assert_allclose(lie.se3_vee(lie.se3_hat(V)), V)


@pytest.mark.slow
def test_exp_is_rotation_and_matches_expm():
    phi = _rotvecs(20)
    R = lie.so3_exp(phi)
    np.testing.assert_allclose(R @ jnp.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-13)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-13)
    ref = jax.vmap(jax.scipy.linalg.expm)(lie.hat(phi))
    np.testing.assert_allclose(R, ref, atol=1e-12)
    V = jnp.asarray(rng.normal(size=(10, 6)))
    g = lie.se3_exp(V)
    ref = jax.vmap(jax.scipy.linalg.expm)(lie.se3_hat(V))
    np.testing.assert_allclose(lie.to_matrix(g), ref, atol=1e-11)


@pytest.mark.slow
def test_exp_log_roundtrip_so3_and_se3():
    phi = _rotvecs(30)
    R = lie.so3_exp(phi)
    np.testing.assert_allclose(lie.so3_exp(lie.so3_log(R)), R, atol=1e-9)
    # away from pi the log is the unique inverse
    generic = jnp.linalg.norm(phi, axis=-1) < 3.0
    np.testing.assert_allclose(lie.so3_log(R)[generic], phi[generic], atol=1e-10)
    g = _poses(30)
    back = lie.se3_exp(lie.se3_log(g))
    np.testing.assert_allclose(back.R, g.R, atol=1e-9)
    np.testing.assert_allclose(back.p, g.p, atol=1e-6)


def test_left_jacobian_identities():
    phi = _rotvecs(30)
    A, A_inv, A_inv_T = lie.left_jacobian(phi), lie.left_jacobian_inv(phi), lie.left_jacobian_inv_T(phi)
    eye = np.broadcast_to(np.eye(3), A.shape)
    np.testing.assert_allclose(A_inv @ A, eye, atol=1e-9)  # (2.11)
    np.testing.assert_allclose(A_inv_T, jnp.swapaxes(A_inv, -1, -2), atol=1e-12)  # (2.14)
    np.testing.assert_allclose(A_inv_T, A_inv @ lie.so3_exp(phi), atol=1e-9)  # (2.13)
    np.testing.assert_allclose(lie.left_jacobian(jnp.zeros(3)), np.eye(3))  # (2.10)


def test_adjoint_consistency():
    g = _poses(10)
    V = jnp.asarray(rng.normal(size=(g.p.shape[0], 6)))
    G = lie.to_matrix(g)
    lhs = lie.se3_hat(jnp.einsum("...ij,...j->...i", lie.adjoint(g), V))
    rhs = G @ lie.se3_hat(V) @ jnp.linalg.inv(G)
    np.testing.assert_allclose(lhs, rhs, atol=1e-11)
    # body and spatial integration agree through Ad (2.21)-(2.23)
    dt = 0.01
    Vs = jnp.einsum("...ij,...j->...i", lie.adjoint(g), V)
    a, b = lie.integrate_body(g, V, dt), lie.integrate_spatial(g, Vs, dt)
    np.testing.assert_allclose(a.R, b.R, atol=1e-12)
    np.testing.assert_allclose(a.p, b.p, atol=1e-12)


@pytest.mark.slow
def test_compose_inverse_and_batch_shapes():
    g = _poses(4)
    g2 = jax.tree_util.tree_map(lambda x: x.reshape((3, 4) + x.shape[1:]), g)  # batch shape (3, 4)
    e = lie.compose(g2, lie.inverse(g2))
    np.testing.assert_allclose(e.R, np.broadcast_to(np.eye(3), (3, 4, 3, 3)), atol=1e-12)
    np.testing.assert_allclose(e.p, 0.0, atol=1e-12)
    assert lie.se3_log(g2).shape == (3, 4, 6)
    assert lie.so3_distance(g2.R).shape == (3, 4)


@pytest.mark.slow
@pytest.mark.parametrize("angle", [0.0, 1e-9, 1e-4, 0.5, np.pi - 1e-6, np.pi])
def test_gradients_finite_at_singular_points(angle):
    axis = jnp.array([0.3, -0.5, 0.81])
    axis = axis / jnp.linalg.norm(axis)
    phi = angle * axis
    for f in (lie.so3_exp, lie.left_jacobian, lie.left_jacobian_inv, lie.left_jacobian_inv_T):
        jac = jax.jacfwd(f)(phi)
        assert np.all(np.isfinite(jac)), f.__name__
        jac_r = jax.jacrev(f)(phi)
        np.testing.assert_allclose(jac, jac_r, atol=1e-10)
    R = lie.so3_exp(phi)
    for f in (lie.so3_log, lie.so3_distance):
        assert np.all(np.isfinite(jax.jacrev(f)(R))), f.__name__
        assert np.all(np.isfinite(jax.jacfwd(f)(R))), f.__name__


@pytest.mark.slow
def test_log_gradient_matches_finite_differences():
    phi = jnp.array([0.4, -1.1, 0.7])
    f = lambda x: lie.so3_log(lie.so3_exp(x))
    jac = jax.jacfwd(f)(phi)
    eps = 1e-6
    num = np.stack([(f(phi + eps * e) - f(phi - eps * e)) / (2 * eps) for e in np.eye(3)], axis=-1)
    np.testing.assert_allclose(jac, num, atol=1e-8)
    np.testing.assert_allclose(jac, np.eye(3), atol=1e-8)  # log o exp = id away from pi
    # near identity the Taylor branch has the right derivative too
    jac0 = jax.jacfwd(f)(jnp.array([1e-9, -2e-9, 3e-9]))
    np.testing.assert_allclose(jac0, np.eye(3), atol=1e-8)

"""Drift compensators: the SE(3) law contracts exactly as (3.46) and (3.48); identity gains remove the
drift in one step; the Euclidean law is its translational special case."""
import jax.numpy as jnp
import numpy as np

from tdpa_jax.core import drift, lie

rng = np.random.default_rng(2)


def _random_drift():
    axis = rng.normal(size=3)
    phi = axis / np.linalg.norm(axis) * rng.uniform(0.05, 3.0)
    return lie.SE3(lie.so3_exp(jnp.asarray(phi)), jnp.asarray(rng.normal(size=3)))


def _random_gains():
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    K_T = Q @ np.diag(rng.uniform(0.01, 1.99, 3)) @ Q.T
    return rng.uniform(0.01, 1.99), jnp.asarray(K_T)


def test_se3_contraction_346_348():
    dt = 1e-3
    for _ in range(20):
        g_prev = _random_drift()
        k_R, K_T = _random_gains()
        V_ad = drift.se3_velocity(g_prev, k_R, K_T, dt)
        g_next = lie.integrate_spatial(g_prev, V_ad, dt)  # (3.44): the PC lets V_ad through
        phi_prev, phi_next = lie.so3_log(g_prev.R), lie.so3_log(g_next.R)
        np.testing.assert_allclose(phi_next, (1 - k_R) * phi_prev, atol=1e-9)  # (3.46)
        expect_p = lie.so3_exp(V_ad[:3] * dt) @ ((np.eye(3) - K_T) @ g_prev.p)
        np.testing.assert_allclose(g_next.p, expect_p, atol=1e-9)  # (3.48)
        assert np.linalg.norm(g_next.p) < np.linalg.norm(g_prev.p)  # (3.51) when K_T is in (3.49)
        assert np.linalg.norm(phi_next) < np.linalg.norm(phi_prev)  # (3.50)


def test_identity_gains_remove_drift_in_one_step():
    g_prev = _random_drift()
    V_ad = drift.se3_velocity(g_prev, 1.0, jnp.eye(3), 1e-3)
    g_next = lie.integrate_spatial(g_prev, V_ad, 1e-3)
    np.testing.assert_allclose(g_next.R, np.eye(3), atol=1e-9)
    np.testing.assert_allclose(g_next.p, 0.0, atol=1e-9)
    x_err = jnp.asarray(rng.normal(size=3))
    v = drift.euclidean_velocity(x_err, jnp.eye(3), 1e-3)
    np.testing.assert_allclose(drift.update_drift(x_err, 0.0, v, 1e-3), 0.0, atol=1e-15)


def test_euclidean_law_is_the_translational_se3_law():
    """With no rotational drift, (3.39)-(3.40) reduce to V_ad = K_T x_err / dT (p_E = -x_err)."""
    x_err = jnp.asarray(rng.normal(size=3))
    _, K_T = _random_gains()
    g = lie.SE3(jnp.eye(3), -x_err)
    V_ad = drift.se3_velocity(g, 0.5, K_T, 1e-3)
    np.testing.assert_allclose(V_ad[:3], 0.0, atol=1e-12)
    np.testing.assert_allclose(V_ad[3:], drift.euclidean_velocity(x_err, K_T, 1e-3), rtol=1e-12)


def test_se3_drift_is_g_delayed_inverse_times_g_ref_and_the_identity_for_equal_poses():
    """g_E (3.36) from the poses' difference: g_D~^-1 g_D to 1e-12 for rotations (float64), and exactly the
    identity for equal poses in float32 too, where g_D~^-1 g_D = R^T R is I only to its rounding."""
    product_inexact = 0
    for _ in range(20):
        g_delayed, g_ref = _random_drift(), _random_drift()
        g_E = drift.se3_drift(g_delayed, g_ref)
        expect = lie.compose(lie.inverse(g_delayed), g_ref)
        np.testing.assert_allclose(g_E.R, expect.R, atol=1e-12)
        np.testing.assert_allclose(g_E.p, expect.p, atol=1e-12)
        g32 = lie.SE3(g_delayed.R.astype(jnp.float32), g_delayed.p.astype(jnp.float32))
        same = drift.se3_drift(g32, g32)
        assert same.R.dtype == jnp.float32
        np.testing.assert_array_equal(same.R, np.eye(3))
        np.testing.assert_array_equal(same.p, np.zeros(3))
        product_inexact += bool(np.any(np.asarray(lie.compose(lie.inverse(g32), g32).R) != np.eye(3)))
    assert product_inexact > 10  # the product form is not exact (why the difference form)

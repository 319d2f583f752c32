"""PO/PC laws: the observed energy after the PC is never negative; coupled == concatenated in 1-DoF;
finite gradients at zero velocity and zero force."""
import jax
import jax.numpy as jnp
import numpy as np

from tdpa_jax.core import passivity

rng = np.random.default_rng(1)


def test_pc_restores_passivity_exactly():
    dt = 1e-3
    for coupled, edim in ((True, 1), (False, 3)):
        for _ in range(50):
            W = jnp.asarray(rng.normal(size=edim))
            x = jnp.asarray(rng.normal(size=3))
            L = rng.normal(size=(3, 3))
            metric = jnp.asarray(L @ L.T + 0.1 * np.eye(3))
            res = passivity.pc_correction(W, x, metric, dt, coupled)
            np.testing.assert_allclose(W + res.dissipated, np.maximum(W, 0.0), atol=1e-12)
            assert np.all(np.asarray(res.dissipated) >= 0)
            # the correction does exactly the dissipated work: dT x . correction
            work = dt * (jnp.dot(x, res.correction) if coupled else x * res.correction)
            if not coupled:  # alpha_i of (3.13): the per-DoF damping is -W_i / (dT x_i^2)
                alpha = np.where(np.asarray(W) < 0, -np.asarray(W) / (dt * np.asarray(x) ** 2), 0.0)
                np.testing.assert_allclose(res.correction, alpha * np.asarray(x), rtol=1e-10)
            np.testing.assert_allclose(work, res.dissipated, atol=1e-12)


def test_coupled_equals_concatenated_in_one_dof():
    for _ in range(20):
        W, x, m = jnp.asarray(rng.normal(size=1)), jnp.asarray(rng.normal(size=1)), jnp.asarray([[abs(rng.normal()) + 0.1]])
        a = passivity.pc_correction(W, x, m, 1e-3, True)
        b = passivity.pc_correction(W, x, m, 1e-3, False)
        # the coupled correction is d m x with d = -W/(dT m x^2), i.e. -W/(dT x): the same as alpha x
        np.testing.assert_array_equal(a.correction, b.correction)
        np.testing.assert_array_equal(a.dissipated, b.dissipated)


def test_energy_split_and_observer():
    p = jnp.array([2.0, -3.0, 0.0])
    e_in, e_out = passivity.split_energy(p, 0.5)
    np.testing.assert_array_equal(e_in, [1.0, 0.0, 0.0])
    np.testing.assert_array_equal(e_out, [0.0, 1.5, 0.0])
    port = passivity.update_port(passivity.init_port(3), p, 0.5)
    np.testing.assert_array_equal(passivity.observe(port, jnp.array([0.0, 2.0, 0.0])), [0.0, 0.5, 0.0])


def test_gradients_finite_at_zero_flow_and_effort():
    metric = jnp.eye(2)

    def f(x, W, coupled):
        return jnp.sum(passivity.pc_correction(W, x, metric, 1e-3, coupled).correction)

    for coupled in (True, False):
        W = -jnp.ones(1 if coupled else 2)
        for x in (jnp.zeros(2), jnp.array([0.0, 1e-300])):
            g = jax.grad(f, argnums=(0, 1))(x, W, coupled)
            assert all(np.all(np.isfinite(v)) for v in g)

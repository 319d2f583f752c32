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


def test_the_observer_is_the_cumulative_formula_and_a_pc_action_cuts_its_tangent():
    """observe/after_pc (recursive) give (3.11)/(3.12)'s E_in^remote - E_out + E_PC over a random
    sequence of port powers and received energies; and after the PC acts the residual W + dissipated
    and its tangent are zero to the rounding of that step's W, at any force (1e-9 N included)."""
    dt, port = 1e-3, passivity.init_port(1)
    received = 0.0
    for _ in range(200):
        port = passivity.update_port(port, jnp.asarray(rng.normal(size=1)), dt)
        received = received + dt * abs(rng.normal()) * (rng.random() < 0.5)
        observed = passivity.observe(port, jnp.asarray([received]))
        np.testing.assert_allclose(observed, received - port.energy_out + port.energy_pc, rtol=1e-12, atol=1e-15)
        pc = passivity.pc_correction(observed, jnp.asarray(rng.normal(size=1)), jnp.eye(1), dt, True)
        port = passivity.after_pc(port, observed, pc.dissipated, jnp.asarray([received]))
        assert float(port.residual[0]) >= -1e-15  # W + dissipated = max(W, 0) to rounding

    def residual_after(force, remote):  # one step of the slave port, the PC acting on a deficit
        p = passivity.update_port(passivity.init_port(1), -force * 0.3, dt)
        w = passivity.observe(p, remote)
        pc = passivity.pc_correction(w, force, jnp.eye(1), dt, True)
        return passivity.after_pc(p, w, pc.dissipated, remote).residual, w

    for force in (1e-9, 0.37, 3.1):
        (value, w), (tangent, w_tangent) = jax.jvp(residual_after, (jnp.array([force]), jnp.array([0.0])),
                                                   (jnp.array([1.0]), jnp.array([1.0])))
        assert abs(float(value[0])) <= 1e-12 * abs(float(w[0])) and float(w[0]) < 0
        assert abs(float(tangent[0])) <= 1e-12 * abs(float(w_tangent[0])) and float(w_tangent[0]) != 0

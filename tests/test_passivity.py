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


def test_a_float32_port_carries_e_in_as_hi_plus_lo():
    """Float32 ports carry E_in as hi + lo (passivity's docstring): over 10^4 steps of ~1 W (E_in -> ~10 J)
    the increment the receiver takes from two consecutive payloads is this step's d_in to 2 ulp of d_in
    (with hi alone it is off by up to ulp(E_in) / 2 ~ 5e-7 J, 4000x that), and hi + lo is the exact sum of
    the float32 increments to 1e-6 of one increment; float64 ports carry E_in alone."""
    dt = jnp.float32(1e-3)
    powers = jnp.asarray(rng.exponential(1.0, 10_000), jnp.float32)

    def step(carry, power):
        port, received = carry
        port = passivity.update_port(port, power[None], dt)
        receiver = passivity.init_port(1, jnp.float32)._replace(received=received)
        sent = passivity.payload(port)
        return (port, sent), passivity.received_increment(receiver, sent)[0]

    start = passivity.init_port(1, jnp.float32)
    assert passivity.payload(start).shape == (2,) and passivity.payload(passivity.init_port(1)).shape == (1,)
    (port, _), increments = jax.lax.scan(step, (start, passivity.payload(start)), powers)
    d_in = np.asarray(dt * powers)  # split_energy's float32 increments
    ulp = np.spacing(d_in)
    assert np.all(np.abs(np.asarray(increments, np.float64) - d_in) <= 2 * ulp)
    exact = np.sum(d_in.astype(np.float64))
    assert exact > 5.0
    assert abs(float(port.energy_in[0]) + float(port.energy_in_low[0]) - exact) <= 1e-6 * d_in.mean()


def test_the_pc_allowance_covers_float32_rounding_of_this_steps_energies():
    """The SE(3) ports compute one power in two frames, (Ad^-T F) . V and F . (Ad^-1 V): equal in exact
    arithmetic, not in float32. Over 2000 random 6-D steps at ~15 W (15 mJ a step), the slave PO's W from
    a zero start is that rounding; the allowance (16 ulp of ``rounding_scale``) lets 99 % of them pass,
    where the 2.5e-10 J floor alone would let the PC act on a quarter."""
    from tdpa_jax.core import lie, verdicts

    n, dt = 2000, jnp.float32(1e-3)
    draw = lambda scale: jnp.asarray(rng.normal(0, scale, (n, 6)), jnp.float32)
    ad_inv = jax.vmap(lambda V: lie.adjoint(lie.inverse(lie.se3_exp(V))))(draw(0.3))
    wrench, twist = draw(10.0), draw(1.0)

    def one_step(A, F, V):
        start = passivity.init_port(1, jnp.float32)
        master = passivity.update_port(start, passivity.port_power(A.T @ F, V, True), dt)
        slave = passivity.update_port(start, -passivity.port_power(F, A @ V, True), dt)
        observed = passivity.observe(slave, passivity.payload(master))[0]
        return observed, verdicts.pc_allowance(passivity.rounding_scale(slave), jnp.float32)[0], slave.out_step[0]

    observed, allowance, output = map(np.asarray, jax.vmap(one_step)(ad_inv, wrench, twist))
    flowing = output > 0  # the slave port's output: where the PC could act
    deficit = -observed[flowing]
    assert np.median(output[flowing]) > 0.01
    assert np.mean(deficit > allowance[flowing]) < 0.01
    assert np.mean(deficit > 0.25e-9) > 0.2

"""The whole-body controller of the SAM against an independent construction from MuJoCo's C API
and NumPy (float64): null-space basis, Lambda (4.5), mu (4.4) products, decoupling (4.10), the skew
property (2.31), thrust allocation (4.11), the integrator, and derivatives of a closed-loop rollout."""
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from conftest import primitive_count

from tdpa_jax.core import trajectory
from tdpa_jax.slaves.sam import physics, plant, simulate, thrust, wbc

TABLE_4_1 = dict(k_v=500.0, k_w=300.0, K_D=np.diag([100.0, 100, 300, 230, 230, 230]))


def gains(projection=1.0, decoupling=1.0, K_Pb=100.0, K_Db=200.0, K_m=0.2, K_d10=2.0):
    return wbc.WbcGains(K_Pb=K_Pb * np.eye(6), K_Db=K_Db * np.eye(6), K_m=K_m, K_d10=K_d10,
                        null_space_projection=projection, coriolis_decoupling=decoupling, **TABLE_4_1)


@pytest.fixture(scope="module")
def sam():
    model = plant.load_model()
    mx, sites = plant.put(model)
    whole_body = jax.jit(lambda q, qd: wbc.whole_body(mx, sites, q, qd))
    return model, mx, sites, whole_body


# ---------------------------------------------------------------- reference: MuJoCo C + NumPy
def c_api(model, q, qd):
    return plant.c_api_dynamics(model, q, qd)


def reference_Jbar(model, q, S):
    M, _, J = c_api(model, q, np.zeros(model.nv))
    Z = S @ (np.eye(model.nv) - np.linalg.pinv(J) @ J)
    N = np.linalg.solve(Z @ M @ Z.T, Z @ M)
    return np.vstack([J, N]), M, J, Z


def reference_C(model, q, qd):
    """C(q, qd) column by column by polarisation: c is quadratic in qd, so C e_j = (c(qd+e_j) - c(qd-e_j))/4 exactly."""
    n = model.nv
    return np.stack([(c_api(model, q, qd + e)[1] - c_api(model, q, qd - e)[1]) / 4.0 for e in np.eye(n)], axis=1)


def reference_terms(model, q, qd, h=1e-6):
    S = wbc.basis_selection()
    Jbar, M, J, Z = reference_Jbar(model, q, S)
    Jbar_dot = (reference_Jbar(model, q + h * qd, S)[0] - reference_Jbar(model, q - h * qd, S)[0]) / (2 * h)
    C = reference_C(model, q, qd)
    Lam = np.linalg.inv(Jbar @ np.linalg.solve(M, Jbar.T))
    mu = Lam @ (Jbar @ np.linalg.solve(M, C) - Jbar_dot) @ np.linalg.inv(Jbar)
    M_dot = (c_api(model, q + h * qd, qd)[0] - c_api(model, q - h * qd, qd)[0]) / (2 * h)
    return dict(Jbar=Jbar, Jbar_dot=Jbar_dot, C=C, Lambda=Lam, mu=mu, M=M, M_dot=M_dot, J=J, Z=Z)


def manipulability(model, q):
    J = c_api(model, q, np.zeros(model.nv))[2]
    return np.sqrt(np.linalg.det(J @ J.T))


def random_state(model, rng):
    return np.asarray(model.key_qpos[0]) + rng.normal(scale=0.3, size=13), rng.normal(size=13)


# ---------------------------------------------------------------- null space and Lambda
@pytest.mark.slow
def test_nullspace_basis_and_block_diagonal_inertia(sam):
    model, _, _, whole_body = sam
    rng = np.random.default_rng(4)
    for _ in range(4):
        q, qd = random_state(model, rng)
        wb = jax.tree.map(np.asarray, whole_body(q, qd))
        np.testing.assert_allclose(wb.J_tool @ wb.Z.T, 0.0, atol=1e-10)
        assert np.linalg.matrix_rank(wb.Z, tol=1e-8) == 7
        Lam = np.linalg.inv(np.vstack([wb.J_tool, wb.N]) @ np.linalg.solve(wb.M, np.vstack([wb.J_tool, wb.N]).T))
        scale = np.abs(Lam).max()
        np.testing.assert_allclose(Lam[:6, 6:], 0.0, atol=1e-9 * scale)  # (4.5)
        np.testing.assert_allclose(Lam[:6, :6], wb.Lambda_x, atol=1e-9 * scale)
        np.testing.assert_allclose(Lam[6:, 6:], wb.Lambda_n, atol=1e-9 * scale)


def test_nullspace_basis_is_continuous_along_a_trajectory(sam):
    model, _, _, whole_body = sam
    direction = np.random.default_rng(5).normal(size=13)
    direction /= np.linalg.norm(direction)
    home = np.asarray(model.key_qpos[0])
    Zs = [np.asarray(whole_body(home + s * direction, np.zeros(13)).Z) for s in np.linspace(0.0, 0.5, 51)]
    jumps = [np.abs(b - a).max() for a, b in zip(Zs, Zs[1:])]
    assert max(jumps) < 20 * np.median(jumps) and max(jumps) < 0.05  # no SVD-like jumps
    assert min(np.linalg.svd(Z, compute_uv=False)[-1] for Z in Zs) > 1e-2


def test_basis_selection_keeps_full_rank_where_other_choices_fail(sam):
    """J_2 of (4.18) spans 6 null directions only; base + q_9 loses rank at the wrist singularity
    q_12 = 0; the arm joints keep rank 7 (they need only the base block of J invertible)."""
    model = sam[0]
    q = np.asarray(model.key_qpos[0]) + np.random.default_rng(6).normal(scale=0.3, size=13)
    q[11] = 0.0  # LWR joint 6 straight: axes 5 and 7 aligned
    J = c_api(model, q, np.zeros(13))[2]
    P = np.eye(13) - np.linalg.pinv(J) @ J
    smallest = {name: np.linalg.svd(S @ P, compute_uv=False)[[0, -1]] for name, S in
                [("J2", wbc.secondary_selection()), ("base+q9", wbc.secondary_selection(arm_joint=8)), ("arm", wbc.basis_selection())]}
    assert smallest["J2"][1] < 1e-9 * smallest["J2"][0]
    assert smallest["base+q9"][1] < 1e-9 * smallest["base+q9"][0]
    assert smallest["arm"][1] > 1e-2 * smallest["arm"][0]


# ---------------------------------------------------------------- mu, C, J-dot, manipulability
def test_whole_body_terms_match_the_c_api_construction(sam):
    model, _, _, whole_body = sam
    rng = np.random.default_rng(7)
    for _ in range(2):
        q, qd = random_state(model, rng)
        wb = jax.tree.map(np.asarray, whole_body(q, qd))
        ref = reference_terms(model, q, qd)
        V, V_n = ref["Jbar"][:6] @ qd, ref["Jbar"][6:] @ qd
        np.testing.assert_allclose(wb.J_tool_dot, ref["Jbar_dot"][:6], atol=1e-7)
        np.testing.assert_allclose(wb.bias, c_api(model, q, qd)[1], atol=1e-9)
        np.testing.assert_allclose(wb.gravity, c_api(model, q, np.zeros(13))[1], atol=1e-9)  # G = bias - C qd
        np.testing.assert_allclose(wb.N, ref["Jbar"][6:], atol=1e-8 * np.abs(ref["Jbar"][6:]).max())
        mu_xn_Vn = (ref["mu"] @ np.r_[np.zeros(6), V_n])[:6]
        mu_nx_V = (ref["mu"] @ np.r_[V, np.zeros(7)])[6:]
        np.testing.assert_allclose(wb.mu_xn_Vn, mu_xn_Vn, atol=1e-6 * (1 + np.abs(mu_xn_Vn).max()))
        np.testing.assert_allclose(wb.mu_nx_V, mu_nx_V, atol=1e-6 * (1 + np.abs(mu_nx_V).max()))
        h = 1e-6
        e = np.zeros(13)
        e[wbc.MANIPULABILITY_JOINT] = h
        fd = (manipulability(model, q + e) - manipulability(model, q - e)) / (2 * h)
        np.testing.assert_allclose(wb.manipulability, manipulability(model, q), rtol=1e-10)
        np.testing.assert_allclose(wb.manipulability_gradient, fd, rtol=1e-6, atol=1e-8)


@pytest.fixture(scope="module")
def cpu_whole_body_terms(sam):
    """(q, qd, whole_body as written, its value and tangent along (qd, q) from the CPU's program), shared."""
    model, mx, sites, _ = sam
    q, qd = random_state(model, np.random.default_rng(3))
    plain = lambda q, qd: wbc._whole_body(mx, sites, q, qd, None, wbc.MANIPULABILITY_JOINT)
    return q, qd, plain, jax.jvp(jax.jit(plain), (q, qd), (qd, q))


def assert_same_terms(got, ref):
    for r, g in zip(jax.tree.leaves(ref), jax.tree.leaves(got)):
        np.testing.assert_allclose(g, r, rtol=1e-11, atol=1e-11 * (1 + np.abs(r).max()))


def test_the_gpu_programs_products_give_the_same_whole_body_terms(sam, cpu_whole_body_terms):
    """What a GPU lowers (every dot_general as multiply + sum, ``core.products``), evaluated here: the same
    terms and the same tangents as the CPU's program, to float64 rounding."""
    from tdpa_jax.core import products

    whole_body = sam[3]
    q, qd, plain, reference = cpu_whole_body_terms
    rewritten = products.with_dots_as_products(plain)
    assert not any(e.primitive.name == "dot_general" for e in jax.make_jaxpr(rewritten)(q, qd).jaxpr.eqns)
    assert_same_terms(jax.jvp(jax.jit(rewritten), (q, qd), (qd, q)), reference)
    cpu = jax.tree.map(np.asarray, whole_body(q, qd))  # the platform switch lowers the CPU's program here
    for ref, got in zip(jax.tree.leaves(jax.jit(plain)(q, qd)), jax.tree.leaves(cpu)):
        np.testing.assert_array_equal(got, ref)


def test_unrolled_factorisations_give_the_same_whole_body_terms(cpu_whole_body_terms):
    """Session 28's GPU candidate (``products.with_elementwise_linalg``: the products as above, and the four
    Cholesky factorisations and ten triangular solves unrolled), evaluated here: the same terms as the CPU's
    program, to float64 rounding (values only: their derivatives are jax's of the same jnp code, checked in
    test_products)."""
    from tdpa_jax.core import products

    q, qd, plain, (value, _) = cpu_whole_body_terms
    rewritten = products.with_elementwise_linalg(plain)
    left = {e.primitive.name for e in jax.make_jaxpr(rewritten)(q, qd).jaxpr.eqns}
    assert not left & {"dot_general", "cholesky", "triangular_solve"}
    assert_same_terms(jax.jit(rewritten)(q, qd), value)


def test_nullspace_basis_dot_is_the_basis_derivative():
    """Z-dot u of ``nullspace_basis_dot`` (the product rule through J^+) against a central difference of Z
    along J + h J-dot, for random full-rank J (no MJX: the algebra alone)."""
    rng = np.random.default_rng(12)
    S = jnp.asarray(wbc.basis_selection())
    for _ in range(3):
        J, J_dot, u = rng.normal(size=(6, 13)), rng.normal(size=(6, 13)), rng.normal(size=13)
        h = 1e-6
        fd = (wbc.nullspace_basis(J + h * J_dot, S) - wbc.nullspace_basis(J - h * J_dot, S)) @ u / (2 * h)
        np.testing.assert_allclose(wbc.nullspace_basis_dot(J, J_dot, S, u), fd, atol=1e-7 * (1 + np.abs(fd).max()))


def test_skew_symmetry_joint_and_cartesian(sam):
    """(2.31): M-dot - 2C is skew with C = 1/2 dc/dqd, and so is Lambda-dot - 2 mu of (4.3)-(4.4)."""
    model = sam[0]
    q, qd = random_state(model, np.random.default_rng(8))
    ref = reference_terms(model, q, qd)
    S = ref["M_dot"] - 2 * ref["C"]
    np.testing.assert_allclose(S + S.T, 0.0, atol=1e-7 * np.abs(S).max())
    h = 1e-6
    S_bar = wbc.basis_selection()

    def Lam(q):
        Jbar, M, _, _ = reference_Jbar(model, q, S_bar)
        return np.linalg.inv(Jbar @ np.linalg.solve(M, Jbar.T))

    S_x = (Lam(q + h * qd) - Lam(q - h * qd)) / (2 * h) - 2 * ref["mu"]
    np.testing.assert_allclose(S_x + S_x.T, 0.0, atol=1e-6 * np.abs(S_x).max())


def test_decoupling_of_the_cartesian_dynamics(sam):
    """With tau_mu, Lambda_x V-dot + mu_x V = F_x (4.10) whatever the null-space velocity V_n and
    force F_n; without it the residual is -mu_xn V_n. F_n never acts on V-dot instantaneously (the
    projection N^T ... has a zero task-space image); it disturbs the task only through V_n. The plant's
    joint damping D qd (the model's nominal 0.2 N m s/rad) is in the dynamics, and the torques compensate it."""
    model, _, _, whole_body = sam
    rng = np.random.default_rng(9)
    q, qd0 = random_state(model, rng)
    ref = reference_terms(model, q, qd0)
    V = ref["Jbar"][:6] @ qd0
    F_x = rng.normal(size=6) * 20
    for _ in range(3):
        V_n = rng.normal(size=7)
        qd = np.linalg.solve(ref["Jbar"], np.r_[V, V_n])
        ref_v = reference_terms(model, q, qd)
        mu_x_V = (ref_v["mu"] @ np.r_[V, np.zeros(7)])[:6]
        mu_xn_Vn = (ref_v["mu"] @ np.r_[np.zeros(6), V_n])[:6]
        wb = jax.tree.map(np.asarray, whole_body(q, qd))
        for decoupling in (1.0, 0.0):
            accelerations = []
            for F_n in (np.zeros(7), rng.normal(size=7) * 50):
                tau = np.asarray(wbc.torques(wb, F_x, F_n, gains(decoupling=decoupling)).tau)
                qdd = np.linalg.solve(wb.M, tau - wb.bias - model.dof_damping * qd)
                accelerations.append(np.asarray(wbc.tool_acceleration(wb, qd, qdd)))
            np.testing.assert_allclose(accelerations[1], accelerations[0], atol=1e-9)
            residual = wb.Lambda_x @ accelerations[0] + mu_x_V - F_x
            expected = np.zeros(6) if decoupling else -mu_xn_Vn
            np.testing.assert_allclose(residual, expected, atol=1e-6 * (1 + np.abs(F_x).max()))
        assert np.abs(mu_xn_Vn).max() > 1e-3  # the coupling the decoupling removes is really there


def test_decoupling_of_the_nullspace_dynamics(sam):
    """The null-space row of (4.10): with tau_mu, Lambda_n V_n-dot + mu_n V_n = Z J_2^T F_n whatever the
    task velocity V; without it the residual is -mu_nx V (the term N^T mu_nx V of tau_mu removes)."""
    model, _, _, whole_body = sam
    rng = np.random.default_rng(11)
    q, qd = random_state(model, rng)
    ref = reference_terms(model, q, qd)
    wb = jax.tree.map(np.asarray, whole_body(q, qd))
    V_bar = ref["Jbar"] @ qd
    V, V_n = V_bar[:6], V_bar[6:]
    mu = ref["mu"]
    J2 = wbc.secondary_selection(13)
    F_x, F_n = rng.normal(size=6) * 20, rng.normal(size=7) * 50
    for decoupling in (1.0, 0.0):
        tau = np.asarray(wbc.torques(wb, F_x, F_n, gains(decoupling=decoupling)).tau)
        qdd = np.linalg.solve(wb.M, tau - wb.bias - model.dof_damping * qd)
        V_n_dot = ref["Jbar"][6:] @ qdd + ref["Jbar_dot"][6:] @ qd
        residual = wb.Lambda_n @ V_n_dot + mu[6:, 6:] @ V_n - wb.Z @ J2.T @ F_n
        expected = np.zeros(7) if decoupling else -mu[6:, :6] @ V
        np.testing.assert_allclose(residual, expected, atol=1e-6 * (1 + np.abs(F_n).max()))
    assert np.abs(mu[6:, :6] @ V).max() > 1e-3  # the coupling is really there


# ---------------------------------------------------------------- integrator and thrusts
def test_semi_implicit_euler_matches_mujoco_step(sam):
    model, _, _, whole_body = sam
    rng = np.random.default_rng(10)
    q, qd = random_state(model, rng)
    tau = rng.normal(size=13) * 10
    wb = whole_body(q, qd)
    q1, qd1, _ = plant.semi_implicit_euler(wb.M, wb.bias, model.dof_damping, q, qd, tau, model.opt.timestep)
    d = mujoco.MjData(model)
    d.qpos[:], d.qvel[:], d.qfrc_applied[:] = q, qd, tau
    mujoco.mj_step(model, d)
    np.testing.assert_allclose(qd1, d.qvel, atol=1e-10)
    np.testing.assert_allclose(q1, d.qpos, atol=1e-12)


def test_thrust_allocation_reproduces_the_base_forces(sam):
    model, _, _, whole_body = sam
    B = thrust.allocation_matrix()
    assert np.linalg.matrix_rank(B) == 6
    rng = np.random.default_rng(11)
    q, qd = random_state(model, rng)
    wb = whole_body(q, qd)
    tau = np.asarray(wb.gravity) + rng.normal(size=13)
    F_b = np.asarray(thrust.base_wrench(wb.J_platform, tau))
    u = np.asarray(thrust.thrusts(np.linalg.pinv(B), F_b))
    np.testing.assert_allclose(B @ u, F_b, atol=1e-9)
    # the platform wrench [torque; force] (platform frame) applied by MuJoCo gives the base forces
    d = mujoco.MjData(model)
    d.qpos[:] = q
    mujoco.mj_forward(model, d)
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "platform")
    R = d.site_xmat[site].reshape(3, 3)
    qfrc = np.zeros(13)
    mujoco.mj_applyFT(model, d, R @ F_b[3:], R @ F_b[:3], d.site_xpos[site], model.site_bodyid[site], qfrc)
    np.testing.assert_allclose(qfrc[:6], tau[:6], atol=1e-8)
    np.testing.assert_allclose(qfrc[6:], 0.0, atol=1e-12)
    hover = np.linalg.pinv(B) @ np.r_[0, 0, 0, 0, 0, 9.81 * model.body_mass.sum()]
    assert np.all(hover > 0) and np.ptp(hover) < 1e-9  # symmetric design: equal positive hover thrusts


def test_degenerate_octarotor_is_rejected():
    with pytest.raises(thrust.AllocationError, match="rank"):
        thrust.allocation_matrix(thrust.OctarotorGeometry(tilt=0.0, drag_ratio=0.0))
    with pytest.raises(thrust.AllocationError, match="tilt"):
        thrust.allocation_matrix(thrust.OctarotorGeometry(tilt=2.0))


# ---------------------------------------------------------------- closed-loop rollout derivatives
@pytest.fixture(scope="module")
def rollout_jvp(sam):
    """Tracking cost of a 150-step rollout (controller 3) as a function of
    theta = (K_D scale, K_Pb, K_Db, K_m, K_d10), with its directional derivative (forward mode)."""
    model, mx, sites, _ = sam
    B = thrust.allocation_matrix()
    ref = trajectory.PoseWaypoints(np.array([0.0, 0.3]), np.array([[0, 0, 0], [0.05, 0.02, -0.04]]),
                                   np.array([[0, 0, 0], [0.0, 0.05, 0.05]]))
    config = simulate.TrackingConfig(steps=150, dt=0.001, record_every=0)

    def cost(theta):
        g = gains(K_Pb=theta[1], K_Db=theta[2], K_m=theta[3], K_d10=theta[4])._replace(K_D=theta[0] * TABLE_4_1["K_D"])
        params = simulate.TrackingParams(g, ref, plant.nominal_params(model), physics.nominal_physics(model, 150.0),
                                         np.asarray(model.key_qpos[0]), np.zeros(13), np.linalg.pinv(B), 150.0,
                                         np.full(13, np.inf))
        s = simulate.rollout(physics.OnDevice(mx, sites, None, None), config, params)[1]  # the controller-model plant
        return jnp.sum(s.mean_abs_position_error) + jnp.sum(s.mean_abs_rpy_error) + 1e-3 * s.mean_base_sq

    return jax.jit(lambda theta, direction: jax.jvp(cost, (theta,), (direction,)))


@pytest.mark.slow
def test_rollout_derivatives_match_finite_differences(rollout_jvp):
    theta = np.array([1.0, 100.0, 200.0, 0.2, 2.0])
    scale = np.array([0.2, 20.0, 40.0, 0.05, 0.5])
    for seed in range(2):
        direction = scale * np.random.default_rng(seed).normal(size=5)
        value, derivative = map(float, rollout_jvp(theta, direction))
        h = 1e-4
        plus = float(rollout_jvp(theta + h * direction, direction)[0])
        minus = float(rollout_jvp(theta - h * direction, direction)[0])
        fd = (plus - minus) / (2 * h)
        assert np.isfinite(value) and np.isfinite(derivative) and abs(derivative) > 0
        np.testing.assert_allclose(derivative, fd, rtol=1e-4, atol=1e-9)


def test_sim_factorisations_reaches_the_tracking_loops_whole_body():
    """sam-wbc's ``sim.factorisations = "unrolled"``: the tracking step's whole_body keeps cuSOLVER/cuBLAS
    factorisations in the CPU's branch only (sam-teleop's slave: tests/test_sam_teleop.py). Traced, not compiled."""
    from tdpa_jax import kinds
    from tdpa_jax.kinds import sam_wbc_study

    found = {}
    for factorisations in ("library", "unrolled"):
        study = kinds.resolve_study("ch4-wbc", {"sim": {"plant": "controller-model", "factorisations": factorisations}})
        models, _, params, in_axes, _ = sam_wbc_study.build(study)
        params = jax.tree.map(lambda x, a: np.asarray(x)[0] if a == 0 else x, params, in_axes)  # one case
        cfg = simulate.TrackingConfig(steps=2, dt=study.sim.dt, record_every=0)
        on_device = physics.put(models)
        state = simulate.init(on_device, params)
        jaxpr = jax.make_jaxpr(lambda p, s: simulate.step(on_device, cfg, p, s))(params, state).jaxpr
        found[factorisations] = primitive_count(jaxpr, "cholesky")
    assert found["library"] == 2 * found["unrolled"] > 0  # both branches / the CPU's only

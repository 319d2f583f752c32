"""The SAM on the MuJoCo plant (``slaves.sam.physics``): plant and controller apart.

One compiled whole-body-control batch on the MuJoCo plant (five scenarios of the ch4-wbc controller no. 3
holding its pose for 0.1 s: nominal, a 5 kg payload, rotors too weak to hover, arm motors limited to 5 N m,
and cable-suspended), one on the controller-model plant (the nominal scenario), and a single MJX forward
pass for the contact force."""
import copy
import tomllib
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from tdpa_jax.io.config import StudyError
from tdpa_jax.kinds import sam_wbc_study
from tdpa_jax.kinds.scenario import stack
from tdpa_jax.slaves.sam import physics, plant, simulate

ROOT = Path(__file__).resolve().parents[1]
RAW = tomllib.loads((ROOT / "tdpa_jax" / "studies" / "ch4-wbc.toml").read_text())
STEPS = 100


def wbc_study(plant_kind: str, cases: list[dict], **sim):
    raw = copy.deepcopy(RAW)
    raw["sim"].update(duration=STEPS * 0.001, record_every=1, plant=plant_kind, **sim)
    controller_3 = {k: v for k, v in raw["cases"][2].items() if k != "name"}
    raw["cases"] = [{**controller_3, **case} for case in cases]
    return sam_wbc_study.parse_wbc_study(raw, file_names=False)


CASES = [{"name": "nominal"}, {"name": "payload", "payload_kg": 5.0}, {"name": "weak-rotors"},
         {"name": "weak-joints"}, {"name": "cables", "suspension": "cables"}]
WEAK_ROTOR_THRUST = 50.0  # N: hover needs about 77 N a rotor
WEAK_JOINT_TORQUE = 5.0  # N m


@pytest.fixture(scope="module")
def wbc_runs():
    """{plant: (study, params, summary, records)}: every leaf batched, so scenarios can differ anywhere."""
    out = {}
    for kind, cases in (("mujoco", CASES), ("controller-model", CASES[:1])):
        study = wbc_study(kind, cases)
        per_case, models = sam_wbc_study.case_builder(study)
        params = stack([per_case(c) for c in study.cases])
        if kind == "mujoco":
            u_max = np.array(params.u_max, float)
            u_max[2] = WEAK_ROTOR_THRUST
            limits = np.array(params.physics.torque_limits, float)
            limits[3] = WEAK_JOINT_TORQUE
            params = params._replace(u_max=u_max, physics=params.physics._replace(u_max=u_max, torque_limits=limits))
        in_axes = jax.tree.map(lambda _: 0, params)
        config = sam_wbc_study.tracking_config(study)
        summary, records = simulate.batched_rollout(physics.put(models), config, in_axes)(params)
        out[kind] = (study, params, jax.tree.map(np.asarray, summary), jax.tree.map(np.asarray, records))
    return out


def test_mujoco_and_controller_model_plants_agree_without_mismatch(wbc_runs):
    """Both plants integrate the same semi-implicit Euler map (MuJoCo's Euler, damping implicit), with the
    same M, bias and armature, and the rotors realise the base torques exactly while unsaturated
    (J_platform^T B B^+ F_b = tau_1-6, B B^+ = I for a rank-6 B): the only difference is rounding. In float64,
    relative rounding 1e-16 on torques of ~500 N m and on B^+ (condition ~10) perturbs the accelerations by
    ~1e-13 a step; over 100 steps of dt = 1 ms the position drifts by at most ~N^2 dt^2 1e-13 = 1e-15 m
    (closed-loop amplification < 10 at these gains): tolerance 1e-12 m and 1e-12 rad."""
    _, _, s_mj, r_mj = wbc_runs["mujoco"]
    _, _, s_cm, r_cm = wbc_runs["controller-model"]
    assert s_mj.thrust_saturated_fraction[0] == 0.0 and s_mj.torque_saturated_fraction[0] == 0.0
    np.testing.assert_allclose(r_mj.p_tool[0], r_cm.p_tool[0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(r_mj.rpy_tool[0], r_cm.rpy_tool[0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(r_mj.thrusts_applied[0], r_cm.thrusts[0], rtol=1e-9)
    assert np.abs(r_mj.p_tool[0] - r_mj.p_tool[0, :1]).max() < 1e-4  # and it holds its pose


def test_a_payload_raises_the_tracking_error(wbc_runs):
    _, _, s, r = wbc_runs["mujoco"]
    nominal, payload = s.max_position_error[0], s.max_position_error[1]
    assert payload > 1e-3 and payload > 20 * nominal
    assert r.p_tool[1, -1, 2] < r.p_tool[1, 0, 2] - 1e-3  # it sags under the unmodelled weight


def test_no_actuator_is_ever_driven_beyond_its_limit(wbc_runs):
    """Every step (record_every = 1): applied thrusts in [0, u_max] and arm torques within their limits,
    while the commands leave them; the controller-model plant applies whatever is commanded."""
    _, params, s, r = wbc_runs["mujoco"]
    assert s.thrust_saturated_fraction[2] == 1.0 and s.torque_saturated_fraction[3] > 0.0
    assert np.all(s.actuator_limit_excess == 0.0)
    u_max = np.asarray(params.u_max)[:, None, None]
    assert np.all(r.thrusts_applied >= 0.0) and np.all(r.thrusts_applied <= u_max)
    assert r.thrusts[2].max() > WEAK_ROTOR_THRUST + 10.0  # the allocation asked for more
    assert r.thrusts_applied[2].max() == pytest.approx(WEAK_ROTOR_THRUST)
    assert r.p_tool[2, -1, 2] < r.p_tool[2, 0, 2] - 2e-3  # and the platform falls: the controller sees it


def test_cables_carry_the_weight_at_rest(wbc_runs):
    """Suspended at its initial pose, the cables hold the 56 kg: the rotors give almost nothing (hover
    free-flying takes ~77 N each) and the tool stays put."""
    _, _, s, r = wbc_runs["mujoco"]
    cables, free = 4, 0
    assert r.thrusts_applied[free].min() > 50.0
    assert r.thrusts_applied[cables].max() < 5.0  # < 7 % of hover: the secondary task still moves the base a little
    assert s.max_position_error[cables] < 1e-4


def test_plant_errors_need_the_mujoco_plant():
    with pytest.raises(StudyError, match="payload_kg.*mujoco"):
        wbc_study("controller-model", [{"name": "x", "payload_kg": 1.0}])
    with pytest.raises(StudyError, match="suspension.*mujoco"):
        wbc_study("controller-model", [{"name": "x", "suspension": "cables"}])
    with pytest.raises(StudyError, match="payload_com"):
        wbc_study("mujoco", [{"name": "x", "payload_com": [0.0, 0.0]}])
    with pytest.raises(StudyError, match="ls_iterations.*mujoco"):
        wbc_study("controller-model", [{"name": "x"}], ls_iterations=4)
    with pytest.raises(StudyError, match="ls_iterations.*greater than or equal to 1"):
        wbc_study("mujoco", [{"name": "x"}], ls_iterations=0)
    assert sam_wbc_study.plant_options(wbc_study("mujoco", [{"name": "x"}], ls_iterations=4)).ls_iterations == 4


def test_cable_rest_lengths_balance_the_weight():
    """With MuJoCo's C API: at q0 the cables' generalized force equals the gravity force on the base."""
    study = wbc_study("mujoco", [{"name": "x", "suspension": "cables"}])
    models = sam_wbc_study.sam_models(study)
    model = models.physics
    data = mujoco.MjData(model)
    data.qpos[:] = sam_wbc_study.initial_q(models.controller, study.cases[0])
    mujoco.mj_forward(model, data)
    np.testing.assert_allclose(data.qfrc_passive[:6], data.qfrc_bias[:6], atol=1e-6)
    assert np.all(data.ten_length > model.tendon_lengthspring[:, 1])  # all three taut


@pytest.mark.slow
def test_the_initial_state_gives_mj_forwards_suspension_force_and_the_same_first_step():
    """init_state evaluates only INIT_STAGES of the forward pass: its suspension measurement (qfrc_passive
    without the joint damping) is MuJoCo C's after mj_forward, and mjx.step from it is bit for bit the
    step from a fully forwarded state (on the cable-suspended model with the wall, moving)."""
    study = wbc_study("mujoco", [{"name": "x", "suspension": "cables"}])
    models = sam_wbc_study.sam_models(study)
    q0 = sam_wbc_study.initial_q(models.controller, study.cases[0])
    model = physics.build_model(plant.DEFAULT_MODEL, physics.PlantOptions(suspension="cables", wall=True), q0, 0.001)
    rng = np.random.default_rng(3)
    qd0 = 0.05 * rng.standard_normal(model.nv)
    data = mujoco.MjData(model)
    data.qpos[:], data.qvel[:] = q0, qd0
    mujoco.mj_forward(model, data)
    mx = mjx.put_model(model)
    state = jax.jit(lambda q, qd: physics.init_state(mx, q, qd))(q0, qd0)
    np.testing.assert_allclose(state.suspension_force, data.qfrc_passive + model.dof_damping * qd0,
                               rtol=1e-12, atol=1e-12 * np.abs(data.qfrc_passive).max())
    assert np.abs(state.suspension_force[:6]).max() > 100.0  # the cables hold the platform

    full = jax.jit(lambda q, qd: mjx.forward(mx, mjx.make_data(mx).replace(qpos=q, qvel=qd)))(q0, qd0)
    step = jax.jit(lambda d: mjx.step(mx, d.replace(ctrl=d.ctrl + 1.0)))
    for a, b in zip(jax.tree.leaves(step(state.data)), jax.tree.leaves(step(full))):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.slow
def test_static_press_contact_force_matches_mujoco_c():
    """The tool pressed 5 mm into a wall: the tool wrench from MJX's contact force against MuJoCo's C
    mj_contactForce on the same state and model."""
    controller = plant.load_model()
    q0 = controller.key_qpos[0]
    model = physics.build_model(plant.DEFAULT_MODEL, physics.PlantOptions(wall=True), q0, 0.001)
    h = physics.handles(model)
    tool = plant.c_api_tool_pose(controller, q0)[1]
    normal = np.array([0.3, 0.0, 0.95])
    normal /= np.linalg.norm(normal)
    radius = physics.ContactOptions().tool_radius
    p = physics.nominal_physics(model, 150.0)._replace(wall_point=tool - (radius - 0.005) * normal, wall_normal=normal)
    qd = np.zeros(model.nv)
    qd[8] = 0.05  # sliding a little: the friction rows take part

    # MJX: the model with the wall far away, placed by the scenario's parameters (one program: run op by op, the
    # forward pass compiled each of its operations apart, ~2 min on CI)
    far_wall = mjx.put_model(model)

    @jax.jit
    def mjx_wrench(p, q, qd):
        mx = physics.apply_physics(far_wall, h, p)
        d = mjx.forward(mx, mjx.make_data(mx).replace(qpos=q, qvel=qd))
        return physics.tool_contact_wrench(mx, d, h)

    wrench = np.asarray(mjx_wrench(p, q0, qd))

    model = physics.build_model(plant.DEFAULT_MODEL, physics.PlantOptions(wall=True), q0, 0.001,
                                wall_pose=(p.wall_point, normal))  # the C API keeps a world geom where compiled
    data = mujoco.MjData(model)
    data.qpos[:], data.qvel[:] = q0, qd
    mujoco.mj_forward(model, data)
    assert data.ncon == 1
    f6 = np.zeros(6)
    mujoco.mj_contactForce(model, data, 0, f6)
    frame = data.contact[0].frame.reshape(3, 3)
    force_world = frame.T @ f6[:3]
    R, p_tool = data.site_xmat[h.tool_site].reshape(3, 3), data.site_xpos[h.tool_site]
    torque_world = np.cross(data.contact[0].pos - p_tool, force_world)
    expected = np.concatenate([R.T @ torque_world, R.T @ force_world])
    assert np.dot(force_world, normal) > 1.0  # the wall pushes the tool out
    np.testing.assert_allclose(wrench, expected, rtol=1e-4, atol=1e-6)


@pytest.mark.slow
def test_a_shorter_line_search_steps_as_mujoco_c_does():
    """``sim.ls_iterations`` caps MJX's line search, which runs every one of its iterations on a batch: the Newton
    solver still converges, so the plant's step (``physics.mjx_step``) at 4 line-search iterations gives MuJoCo C's mj_step at the MJCF's 50, in
    states where the arm's joint limits are active and (most of them) the wall and its friction too (float64)."""
    controller = plant.load_model()
    q0 = controller.key_qpos[0]
    tool = plant.c_api_tool_pose(controller, q0)[1]
    normal = np.array([0.3, 0.0, 0.95]) / np.linalg.norm([0.3, 0.0, 0.95])
    wall = (tool - (physics.ContactOptions().tool_radius - 0.005) * normal, normal)
    reference = physics.build_model(plant.DEFAULT_MODEL, physics.PlantOptions(wall=True), q0, 0.001, wall_pose=wall)
    short = physics.build_model(plant.DEFAULT_MODEL, physics.PlantOptions(wall=True, ls_iterations=4), q0, 0.001,
                                wall_pose=wall)
    assert (short.opt.ls_iterations, reference.opt.ls_iterations) == (4, controller.opt.ls_iterations)
    rng = np.random.default_rng(5)
    n = 6
    q = np.tile(q0, (n, 1)) + 0.002 * rng.standard_normal((n, reference.nq))
    qd = 0.05 * rng.standard_normal((n, reference.nv))
    ctrl = rng.uniform(*reference.actuator_ctrlrange.T, size=(n, reference.nu))
    for i, joint in enumerate(rng.choice(np.arange(6, reference.njnt), n, replace=False)):  # one arm joint past an end
        low, high = reference.jnt_range[joint]
        q[i, joint] = high + 0.03 if i % 2 else low - 0.03
    expected, rows = [], []
    data = mujoco.MjData(reference)
    for qi, qdi, ci in zip(q, qd, ctrl):
        mujoco.mj_resetData(reference, data)
        data.qpos[:], data.qvel[:], data.ctrl[:] = qi, qdi, ci
        mujoco.mj_step(reference, data)
        expected.append(np.concatenate([data.qpos, data.qvel]))
        rows.append((data.ncon, int(np.sum(data.efc_type == mujoco.mjtConstraint.mjCNSTR_LIMIT_JOINT))))
    assert all(limits >= 1 for _, limits in rows) and sum(contacts for contacts, _ in rows) >= n - 2  # most touch
    mx = mjx.put_model(short)

    def step(qi, qdi, ci):  # the plant's step (each batch here has active rows: MJX's solver runs)
        d = physics.mjx_step(mx, mjx.make_data(mx).replace(qpos=qi, qvel=qdi, ctrl=ci))
        return jnp.concatenate([d.qpos, d.qvel])

    got = np.asarray(jax.jit(jax.vmap(step))(q, qd, ctrl))
    np.testing.assert_allclose(got, np.array(expected), rtol=0, atol=1e-10)
    assert np.abs(got[:, reference.nq:] - qd).max() > 1e-3  # the constraints changed the velocities


def test_a_batch_without_an_active_constraint_row_skips_the_solver_and_steps_as_mjx_step(monkeypatch):
    """``physics.mjx_step`` on a batch (the wall far, the arm inside its ranges): the same Data as ``mjx.step``
    bit for bit, with MJX's solver replaced by one that returns NaN (so it never ran); one instance past a joint
    limit and the batch runs it (every instance: one decision for the batch)."""
    controller = plant.load_model()
    q0 = controller.key_qpos[0]
    model = physics.build_model(plant.DEFAULT_MODEL, physics.PlantOptions(wall=True), q0, 0.001)
    mx = mjx.put_model(model)
    nan_solve = lambda m, d: d.replace(qacc=jnp.full_like(d.qacc, jnp.nan))
    monkeypatch.setattr(mjx, "solve", nan_solve)  # mjx.step calls the solver module, not this name
    rng = np.random.default_rng(3)
    n = 3
    q = np.tile(q0, (n, 1)) + 0.01 * rng.standard_normal((n, model.nq))
    qd = 0.05 * rng.standard_normal((n, model.nv))
    ctrl = rng.uniform(*model.actuator_ctrlrange.T, size=(n, model.nu))
    start = lambda qi, qdi, ci: mjx.make_data(mx).replace(qpos=qi, qvel=qdi, ctrl=ci)
    plant_step = jax.jit(jax.vmap(lambda *x: physics.mjx_step(mx, start(*x))))
    reference = jax.jit(jax.vmap(lambda *x: mjx.step(mx, start(*x))))

    got, expected = plant_step(q, qd, ctrl), reference(q, qd, ctrl)
    assert not np.any(np.asarray(expected._impl.efc_J))  # every row inactive
    for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(expected)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert np.all(np.isfinite(np.asarray(got.qacc)))

    joint = 8
    q[1, joint] = model.jnt_range[joint, 1] + 0.03  # instance 1 past its upper end
    got = plant_step(q, qd, ctrl)
    assert np.all(np.isfinite(np.asarray(reference(q, qd, ctrl).qacc)))
    assert np.all(np.isnan(np.asarray(got.qacc)))


def test_a_model_without_the_arms_torque_limits_is_refused(tmp_path):
    text = plant.DEFAULT_MODEL.read_text().replace('<motor name="lwr_a7" joint="lwr_a7" ctrlrange="-38 38"/>',
                                                   '<motor name="lwr_a7" joint="lwr_a7"/>')
    (tmp_path / "sam.xml").write_text(text)
    with pytest.raises(plant.ModelError, match="'lwr_a7' has no ctrlrange"):
        physics.build_model(tmp_path / "sam.xml", physics.PlantOptions(), plant.load_model().key_qpos[0], 0.001)

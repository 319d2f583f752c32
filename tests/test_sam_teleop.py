"""The SE(3) P-F loop with the SAM as slave through the ch5-sam-teleop study (shortened): one compiled batch
of five cases on the controller-model plant (the thesis's free-flying runs, the loop's plane wall), zero
delay (compensator on), 700 ms RTT without and with the SE(3) compensator, a jittery lossy channel, and a
wall contact (float64); and on the MuJoCo plant, forward-mode derivatives of the drift in k_R, K_T with
a payload pressing a MuJoCo contact wall and a cable-suspended case in the same batch."""
import copy
import json
import tomllib
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import primitive_count

from tdpa_jax.io import config
from tdpa_jax import kinds
from tdpa_jax.core import lie
from tdpa_jax.loops import se3_teleop
from tdpa_jax.slaves.sam import physics, teleop
from tdpa_jax.kinds import sam_teleop_study

ROOT = Path(__file__).resolve().parents[1]
RAW = tomllib.loads((ROOT / "tdpa_jax" / "studies" / "ch5-sam-teleop.toml").read_text())
K_COMP = 0.02


def study_with(**sim):
    """ch5-sam-teleop shortened to 5 s (the operator's motion compressed), plus a jittery lossy case and a wall."""
    raw = copy.deepcopy(RAW)
    raw["sim"].update(plant="controller-model", **sim)
    raw["defaults"]["operator"] = {"reference": {
        "times": [0.0, 0.3, 2.0, 2.5, 3.5],
        "translations": [[0, 0, 0], [0, 0, 0], [0.3, 0.1, -0.2], [0.3, 0.1, -0.2], [0.1, 0.0, -0.1]],
        "rotations": [[0, 0, 0], [0, 0, 0], [0.0, 0.3, 0.3], [0.0, 0.3, 0.3], [0.1, 0.1, 0.0]]}}
    assert raw["cases"][0]["rtt_ms"] == 0.0  # the study's zero-delay reference comes first
    raw["cases"] = raw["cases"] + [
        {"name": "jitter-loss", "rtt_ms": 300.0, "compensator": "se3", "loss": 0.2, "seed": 3,
         "channel": {"forward": {"jitter_ms": 30.0}, "backward": {"jitter_ms": 30.0}}},
        {"name": "wall", "compensator": "se3", "wall": {"point": [0.0, 0.0, -0.08], "stiffness": 5000.0, "damping": 50.0}}]
    return kinds.parse_any_study(raw)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    out = tmp_path_factory.mktemp("ch5")
    result, summary, records = sam_teleop_study.run_teleop_study(
        study_with(duration=5.0, record_every=5), out, figures=True, progress=lambda *_: None, return_arrays=True)
    return summary, records, result, out


@pytest.mark.slow
def test_study_outputs(runs):
    _, _, result, out = runs
    summary = json.loads((out / "summary.json").read_text())
    assert [c["name"] for c in summary["cases"]] == ["no-delay", "tdpa-no-compensator", "tdpa-se3-compensator",
                                                     "jitter-loss", "wall"]
    required = {"name", "rtt_ms", "compensator", "pos_drift_final", "rot_drift_final", "pos_drift_max", "rot_drift_max",
                "peak_force_master", "peak_torque_master", "peak_force_slave", "peak_torque_slave",
                "min_passivity_margin", "passive", "thrust_feasible_fraction", "plant", "suspension", "payload_kg",
                "thrust_saturated_fraction", "torque_saturated_fraction"}
    for case in summary["cases"]:
        assert required <= set(case) and case["passive"] and case["finite"]
        assert (out / f"case-{case['name']}.png").stat().st_size > 10_000


@pytest.mark.parametrize("changes, message", [
    ({"k_R": 2.5}, "k_R.*0, 2"),
    ({"K_T": [0.1, 0.2, 2.1]}, "K_T"),
    ({"master": {"inertia": [0.01, 0.01, 0.01, 10, 10, 10]}}, "master.inertia.*< 1"),
    ({"wall": {"normal": [0.0, 0.0, 2.0]}}, "wall.normal"),
    ({"loss": 1.5}, "loss"),
])
def test_bad_teleop_input_is_named_before_compiling(changes, message):
    raw = copy.deepcopy(RAW)
    raw["defaults"].update(changes)
    with pytest.raises(config.StudyError, match=message):
        sam_teleop_study.build(kinds.parse_any_study(raw))


def test_every_case_is_passive_and_finite(runs):
    summary = runs[0]
    assert np.all(summary.finite)
    assert np.all(summary.min_passivity_margin >= -1e-9), summary.min_passivity_margin


def test_zero_delay_synchronises_and_the_pcs_stay_inactive(runs):
    summary, rec = runs[:2]
    assert summary.pc_fraction_master[0] == 0.0 and summary.pc_fraction_slave[0] == 0.0
    assert summary.pos_drift_max[0] < 1e-9 and summary.rot_drift_max[0] < 1e-9
    # the slave reference is the master pose one step earlier: within dT x the master speed
    speed = np.abs(np.diff(rec.p_master[0], axis=0)).max() / 5
    assert np.abs(rec.p_ref[0] - rec.p_master[0]).max() <= 1.5 * speed + 1e-12
    # the tool follows it with the lag of a PD without twist feedforward: time constant K_D / k_v (4.16)
    lag = 230.0 / 500.0
    ref_speed = np.linalg.norm(np.diff(rec.p_ref[0], axis=0), axis=1).max() / (5 * 0.001)
    error = np.linalg.norm(rec.p_slave[0] - rec.p_ref[0], axis=1)
    assert error.max() < lag * ref_speed
    assert error[-1] < 0.1 * error.max()  # and converges once the operator holds


def test_delay_causes_drift_and_the_compensator_reduces_it(runs):
    summary = runs[0]
    none, comp = 1, 2
    assert summary.pos_drift_max[none] > 1e-3 and summary.rot_drift_max[none] > 1e-2
    assert summary.pos_drift_final[comp] < 0.5 * summary.pos_drift_final[none]
    assert summary.rot_drift_final[comp] < 0.5 * summary.rot_drift_final[none]


@pytest.mark.slow
def test_se3_drift_contraction_where_the_compensator_acts_unhindered(runs):
    """Where the admittance PC is inactive, g_E(k) = exp(-V~ dT) exp((V~ + V_ad) dT) g_E(k-1): with
    V~ = 0 this is (3.46)/(3.48) exactly (phi_E scaled by 1 - k_R, p_E by exp(omega_ad dT)(I - K_T))."""
    rec = runs[1]
    case, dt = 2, 0.001
    free = ~rec.pc_active_slave[case]
    assert free.sum() > 100
    for k in np.flatnonzero(free)[::7]:
        prev = lie.SE3(rec.drift_prev.R[case, k], rec.drift_prev.p[case, k])
        v_tilde, v_ad = rec.v_delayed[case, k], rec.v_drift_comp[case, k]
        predicted = lie.compose(lie.compose(lie.se3_exp(-v_tilde * dt), lie.se3_exp((v_tilde + v_ad) * dt)), prev)
        np.testing.assert_allclose(predicted.R, rec.drift_now.R[case, k], atol=1e-12)
        np.testing.assert_allclose(predicted.p, rec.drift_now.p[case, k], atol=1e-12)
    # the thesis's form, at V~ = 0: the rotation angle contracts by (1 - k_R)
    prev_angle = np.asarray(jax.vmap(lie.so3_distance)(rec.drift_prev.R[case]))
    R_ad = np.asarray(jax.vmap(lie.so3_exp)(rec.v_drift_comp[case][:, :3] * dt))
    contracted = np.asarray(jax.vmap(lie.so3_distance)(jnp.einsum("kij,kjl->kil", R_ad, rec.drift_prev.R[case])))
    np.testing.assert_allclose(contracted[prev_angle > 1e-6], (1 - K_COMP) * prev_angle[prev_angle > 1e-6], rtol=1e-9)


def test_jittery_lossy_channel_stays_passive_and_the_compensator_still_acts(runs):
    summary, rec = runs[:2]
    case = 3
    assert summary.pc_fraction_slave[case] > 0.01 and summary.pc_fraction_master[case] > 0.01
    assert summary.min_passivity_margin[case] >= -1e-9
    # the compensator contracts whatever drift the PC and the lost packets left: final below the peak
    assert summary.pos_drift_final[case] < 0.5 * summary.pos_drift_max[case]
    assert np.abs(rec.v_drift_comp[case]).max() > 0


def test_wall_contact_is_felt_on_the_master_and_stops_the_tool(runs):
    """The operator pushes the slave 0.12 m into a 5000 N/m wall (world -z): the wall pushes back, holds the
    tool within millimetres, and the master feels far more force than in the same case without the wall."""
    summary, rec, result = runs[:3]
    case, free = 4, 2
    z_wall = rec.p_slave[case, 0, 2] - 0.08
    push = np.linalg.norm(rec.wrench_env[case][:, 3:], axis=1)  # the wall's normal force (body frame)
    assert push.max() > 20.0 and np.all(np.abs(rec.wrench_env[case][:, :3]) == 0.0)
    assert rec.p_slave[case][:, 2].min() > z_wall - 0.02
    assert np.all(push[rec.p_slave[case][:, 2] > z_wall + 1e-6] == 0.0)  # only in contact
    assert summary.peak_force_master[case] > 2.0 * summary.peak_force_master[free]
    assert result["cases"][case]["passive"]


@pytest.fixture(scope="module")
def drift_jvp():
    """On the MuJoCo plant, final position + rotation drift of 0.3 s rollouts (100 ms RTT, the operator moving
    from t = 0) as a function of theta = (k_R, K_T scale), with its directional derivative (forward mode, exact
    PC law), and every case's Summary: 0 free-flying, 1 with a 3 kg payload pressing a MuJoCo contact wall
    (the tool reaches it after ~1 cm), 2 cable-suspended. One batch, one compilation."""
    raw = copy.deepcopy(RAW)
    raw["sim"].update(duration=0.3, plant="mujoco")  # the operator's 0.5 s motion, cut at 0.3 s (CI time)
    raw["defaults"].update(rtt_ms=100.0, operator={"reference": {
        "times": [0.0, 0.5], "translations": [[0, 0, 0], [0.1, 0.05, -0.05]], "rotations": [[0, 0, 0], [0.0, 0.1, 0.1]]}})
    raw["cases"] = [{"name": "gradient", "compensator": "se3"},
                    {"name": "contact", "compensator": "se3", "slave": {"payload_kg": 3.0},
                     "wall": {"point": [0.0, 0.0, -0.04], "normal": [0.0, 0.0, 1.0], "stiffness": 1.0}},
                    {"name": "cables", "compensator": "se3", "slave": {"suspension": "cables"}}]
    study = kinds.parse_any_study(raw)
    batches, models = sam_teleop_study.build(study)
    (_, params, in_axes, cfg), = batches.values()
    cfg = cfg._replace(record_every=0)
    slave_of = teleop.make_slave(physics.put(models))
    axes = in_axes._replace(k_rot=0, K_trans=0)
    n = len(study.cases)

    def cost(theta):
        p = params._replace(k_rot=jnp.full(n, theta[0]), K_trans=theta[1] * jnp.broadcast_to(jnp.eye(3), (n, 3, 3)))
        summary = jax.vmap(lambda q: se3_teleop.rollout(slave_of(q), cfg, q)[1], in_axes=(axes,))(p)
        return summary.pos_drift_final + summary.rot_drift_final, summary

    return jax.jit(lambda theta, direction: jax.jvp(cost, (theta,), (direction,)))


@pytest.mark.slow
def test_mujoco_plant_drift_derivatives_in_k_R_and_K_T_match_finite_differences(drift_jvp):
    """Case 0 (no contact): the jvp against central differences; the contact and cable cases: finite."""
    theta = np.array([0.02, 0.02])
    # one direction through both gains (each call ~25 s on CI); the primal summary does not depend on it
    direction = np.array([0.6, -0.8])
    (value, summary), (derivative, _) = drift_jvp(theta, direction)
    assert summary.pc_fraction_slave[0] > 0.01  # the PC switches inside the horizon: the exact law is differentiated
    assert summary.peak_force_env[0] == 0.0 and summary.peak_force_env[1] > 5.0  # case 1 touches the wall
    h = 1e-6
    plus = float(drift_jvp(theta + h * direction, direction)[0][0][0])
    minus = float(drift_jvp(theta - h * direction, direction)[0][0][0])
    fd = (plus - minus) / (2 * h)
    assert np.all(np.isfinite(np.asarray(value))) and np.all(np.isfinite(np.asarray(derivative)))
    assert abs(float(derivative[0])) > 0
    np.testing.assert_allclose(float(derivative[0]), fd, rtol=1e-3, atol=1e-9)


@pytest.mark.slow
def test_mujoco_plant_stays_passive_with_payload_contact_and_cables(drift_jvp):
    """Mismatch (payload), MuJoCo contact and the cables: the PCs keep every case passive, nothing is applied
    beyond an actuator's range, and the cables leave the rotors saturating at zero thrust (they only stabilise)."""
    _, summary = drift_jvp(np.array([0.02, 0.02]), np.array([1.0, 0.0]))[0]
    assert np.all(np.asarray(summary.finite))
    assert np.all(np.asarray(summary.min_passivity_margin) >= -1e-9)
    assert np.all(np.asarray(summary.actuator_limit_excess) == 0.0)
    assert summary.slave_feasible_fraction[0] == 1.0  # free-flying: the allocation stays in [0, u_max]
    assert summary.thrust_saturated_fraction[2] > 0.0  # suspended: small stabilising demands dip below zero


def test_sim_factorisations_reaches_the_whole_body_controller_and_the_programs_identity():
    """``sim.factorisations = "unrolled"`` (the SAM kinds): the slave's whole_body lowers its GPU branch without
    cuSOLVER/cuBLAS factorisations (the CPU's branch keeps them), the trace cache's identity tells the two
    programs apart, and another value is refused by name before anything is built. Traced, not compiled."""
    from tdpa_jax.io import trace_cache

    found = {}
    for factorisations in ("library", "unrolled"):
        raw = copy.deepcopy(RAW)
        raw["sim"].update(plant="controller-model", factorisations=factorisations)
        batches, models = sam_teleop_study.build(kinds.parse_any_study(raw))
        _, params, in_axes, _ = next(iter(batches.values()))
        params = jax.tree.map(lambda x, a: np.asarray(x)[0] if a == 0 else x, params, in_axes)  # one case
        slave = teleop.make_slave(physics.put(models))(params)
        state = slave.init(params.slave)
        jaxpr = jax.make_jaxpr(lambda p, s: slave.sense(p, s).cache)(params.slave, state).jaxpr
        found[factorisations] = (primitive_count(jaxpr, "cholesky"), primitive_count(jaxpr, "triangular_solve"),
                                 trace_cache.models_identity(models)["unrolled_factorisations"])
    assert found["library"][:2] == tuple(2 * n for n in found["unrolled"][:2])  # both branches / the CPU's only
    assert found["unrolled"][0] > 0 and (found["library"][2], found["unrolled"][2]) == (False, True)
    raw = copy.deepcopy(RAW)
    raw["sim"]["factorisations"] = "fast"
    with pytest.raises(config.StudyError, match="sim: field 'factorisations'.*'library' or 'unrolled'"):
        kinds.parse_any_study(raw)

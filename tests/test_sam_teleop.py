"""The SE(3) P-F loop with the SAM as slave through the ch5-sam-teleop study (shortened): one compiled batch
of three cases, zero delay (compensator on), 700 ms RTT without and with the SE(3) compensator (float64)."""
import copy
import json
import tomllib
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tdpa_jax import config, lie
from tdpa_jax.sam import teleop_study

ROOT = Path(__file__).resolve().parents[1]
RAW = tomllib.loads((ROOT / "tdpa_jax" / "studies" / "ch5-sam-teleop.toml").read_text())
K_COMP = 0.02


def study_with(**sim):
    """ch5-sam-teleop shortened to 4 s (the operator's motion compressed) plus a zero-delay case."""
    raw = copy.deepcopy(RAW)
    raw["sim"].update(sim)
    raw["defaults"]["operator"] = {"reference": {
        "times": [0.0, 0.3, 2.0, 2.5, 3.5],
        "translations": [[0, 0, 0], [0, 0, 0], [0.3, 0.1, -0.2], [0.3, 0.1, -0.2], [0.1, 0.0, -0.1]],
        "rotations": [[0, 0, 0], [0, 0, 0], [0.0, 0.3, 0.3], [0.0, 0.3, 0.3], [0.1, 0.1, 0.0]]}}
    raw["cases"] = [{"name": "zero-delay", "rtt_ms": 0.0, "compensator": "se3"}] + raw["cases"]
    return config.parse_any_study(raw)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    out = tmp_path_factory.mktemp("ch5")
    result, summary, records = teleop_study.run_teleop_study(
        study_with(duration=4.0, record_every=5), out, figures=True, progress=lambda *_: None, return_arrays=True)
    return summary, records, result, out


def test_study_outputs(runs):
    _, _, result, out = runs
    summary = json.loads((out / "summary.json").read_text())
    assert [c["name"] for c in summary["cases"]] == ["zero-delay", "tdpa-no-compensator", "tdpa-se3-compensator"]
    required = {"name", "rtt_ms", "compensator", "pos_drift_final", "rot_drift_final", "pos_drift_max", "rot_drift_max",
                "peak_force_master", "peak_torque_master", "peak_force_slave", "peak_torque_slave",
                "min_passivity_margin", "passive", "thrust_feasible_fraction"}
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
        teleop_study.build(config.parse_any_study(raw))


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
    # the WBC follows it with the lag of a PD without feedforward (section 4.4.2): centimetres here
    assert np.abs(rec.p_slave[0] - rec.p_ref[0]).max() < 0.05


def test_delay_causes_drift_and_the_compensator_reduces_it(runs):
    summary = runs[0]
    none, comp = 1, 2
    assert summary.pos_drift_max[none] > 1e-3 and summary.rot_drift_max[none] > 1e-2
    assert summary.pos_drift_final[comp] < 0.5 * summary.pos_drift_final[none]
    assert summary.rot_drift_final[comp] < 0.5 * summary.rot_drift_final[none]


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

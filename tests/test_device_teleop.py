"""Section 3.6.3 in simulation: the ch3-6dof-hug study as shipped (two Cartesian devices on SE(3), RTT 800 ms,
two wall contacts, 42 s), float64: three compiled batches (coupled, concatenated, coupled with the master
filter), about a minute on a CPU (records every 10th step)."""
import copy
import json
import tomllib
from pathlib import Path

import numpy as np
import pytest

from tdpa_jax import config, device_study

ROOT = Path(__file__).resolve().parents[1]
RAW = tomllib.loads((ROOT / "tdpa_jax" / "studies" / "ch3-6dof-hug.toml").read_text())
NAMES = ["no-delay", "coupled-no-compensator", "coupled-se3-compensator", "concatenated-no-compensator",
         "concatenated-se3-compensator", "coupled-se3-compensator-master-filter"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    out = tmp_path_factory.mktemp("hug")
    raw = copy.deepcopy(RAW)
    raw["sim"]["record_every"] = 10  # the metrics are on the fly at 1 kHz; fewer samples to plot
    study = config.parse_any_study(raw)
    result, summary, records = device_study.run_device_study(study, out, progress=lambda *_: None, return_arrays=True)
    rows = {r["name"]: r for r in result["cases"]}
    return rows, summary, records, out


def test_outputs_have_the_ch5_keys_and_the_comparison(runs):
    rows, _, _, out = runs
    summary = json.loads((out / "summary.json").read_text())
    assert [c["name"] for c in summary["cases"]] == NAMES
    required = {"name", "rtt_ms", "compensator", "pos_drift_final", "rot_drift_final", "pos_drift_max", "rot_drift_max",
                "peak_force_master", "peak_torque_master", "peak_force_slave", "peak_torque_slave",
                "min_passivity_margin", "passive", "thrust_feasible_fraction", "pc", "energy_pc_master", "energy_pc_slave"}
    for case in summary["cases"]:
        assert required <= set(case) and case["thrust_feasible_fraction"] is None
        assert (out / f"case-{case['name']}.png").stat().st_size > 10_000
    table = (out / "comparison.md").read_text()
    assert all(name in table for name in NAMES) and "concatenated" in table
    assert (out / "master_spectrum.png").stat().st_size > 10_000


def test_every_case_is_passive_and_finite(runs):
    rows, summary = runs[:2]
    assert np.all(summary.finite)
    assert np.all(summary.min_passivity_margin >= -1e-9), summary.min_passivity_margin
    assert all(r["passive"] for r in rows.values())


def test_without_compensator_the_slave_barely_follows_and_the_compensator_removes_it(runs):
    rows = runs[0]
    for pc in ("coupled", "concatenated"):
        none, comp = rows[f"{pc}-no-compensator"], rows[f"{pc}-se3-compensator"]
        assert none["pos_drift_final"] > 0.02  # centimetres after the wall contact
        assert comp["pos_drift_final"] < 0.1 * none["pos_drift_final"]
        assert comp["rot_drift_final"] < 0.5 * none["rot_drift_final"]


def test_the_compensator_creates_no_force_spike_beyond_the_task_range(runs):
    """Peak slave and master forces with the compensator stay within the zero-delay task's range."""
    rows = runs[0]
    normal = rows["no-delay"]
    for name in ("coupled-se3-compensator", "concatenated-se3-compensator", "coupled-se3-compensator-master-filter"):
        assert rows[name]["peak_force_slave"] <= normal["peak_force_slave"]
        assert rows[name]["peak_force_master"] <= normal["peak_force_master"]


def test_zero_delay_keeps_the_pcs_idle(runs):
    rows = runs[0]
    assert rows["no-delay"]["pc_fraction_master"] == 0.0 and rows["no-delay"]["pc_fraction_slave"] == 0.0
    assert rows["no-delay"]["pos_drift_max"] < 1e-9


def test_the_slave_stops_at_the_wall(runs):
    _, _, rec = runs[:3]
    case = NAMES.index("no-delay")
    x_wall = rec.p_slave[case, 0, 0] + 0.1
    push = np.linalg.norm(rec.wrench_env[case][:, 3:], axis=1)
    assert push.max() > 20.0  # without delay the operator pushes hard
    assert rec.p_slave[case][:, 0].max() < x_wall + 0.02
    assert np.all(push[rec.p_slave[case][:, 0] < x_wall - 1e-6] == 0.0)


def test_master_filter_smooths_the_impedance_pc_chatter(runs):
    """The impedance PC's step-to-step force chatter on the master (the thesis's high-frequency oscillation)
    is present without the filter and strongly reduced with it, at the same drift."""
    rows = runs[0]
    plain, filtered = rows["coupled-se3-compensator"], rows["coupled-se3-compensator-master-filter"]
    assert plain["pc_onset_rate_master"] > 1.0  # the PC switches on several times a second
    assert filtered["master_wrench_rate_rms"] < 0.2 * plain["master_wrench_rate_rms"]
    assert filtered["pos_drift_final"] < 2 * plain["pos_drift_final"] + 1e-4


@pytest.mark.parametrize("changes, message", [
    ({"slave": {"inertia": [1, 1, 1, 0, 10, 10]}}, "slave.inertia"),
    ({"slave": {"K_D": [1e4, 10, 10, 150, 150, 150]}}, "slave.K_D"),
    ({"master_filter": {"enabled": True, "inertia": [0.3, 0.3, 0.3, 3.0, 3.0, -1.0]}}, "master_filter.inertia"),
    ({"pc": "cascaded"}, "pc"),
    ({"k_R": 2.0}, "k_R"),
])
def test_bad_input_is_named_before_compiling(changes, message):
    raw = copy.deepcopy(RAW)
    raw["defaults"].update(changes)
    with pytest.raises(config.StudyError, match=message):
        device_study.build(config.parse_any_study(raw))

"""The ch4-wbc study end to end (CLI, short horizon) and its input checks (before any compilation)."""
import copy
import json
import tomllib
from pathlib import Path

import numpy as np
import pytest

from conftest import run_cli
from tdpa_jax.io import config
from tdpa_jax import kinds
from tdpa_jax.kinds import sam_wbc_study

ROOT = Path(__file__).resolve().parents[1]
RAW = tomllib.loads((ROOT / "tdpa_jax" / "studies" / "ch4-wbc.toml").read_text())


def parsed(**changes):
    raw = copy.deepcopy(RAW)
    for dotted, value in changes.items():
        node = raw
        *path, last = dotted.split(".")
        for key in path:
            node = node[int(key)] if key.isdigit() else node.setdefault(key, {})
        node[last] = value
    return kinds.parse_any_study(raw)


@pytest.mark.slow
def test_ch4_wbc_study_runs_from_the_cli(tmp_path):
    out = tmp_path / "wbc"
    res = run_cli("run", "ch4-wbc", "--duration", "0.6", "--out", out, cwd=tmp_path)
    assert res.returncode == 0, res.stdout + res.stderr
    summary = json.loads((out / "summary.json").read_text())
    names = [c["name"] for c in summary["cases"]]
    assert names == ["1-conflicting", "2-decoupled", "3-decoupled-secondary"]
    for case in summary["cases"]:
        assert case["finite"] and 0 <= case["thrust_feasible_fraction"] <= 1
        assert set(sam_wbc_study.TABLE_COLUMNS) <= set(case) and case["damping_step_ratio"] < 2
    by_name = {c["name"]: c for c in summary["cases"]}
    assert by_name["2-decoupled"]["tau_n"] == 0.0 and by_name["1-conflicting"]["tau_mu"] == 0.0
    assert "| 3-decoupled-secondary |" in (out / "table.md").read_text()
    for name in names:
        assert (out / f"case-{name}.png").stat().st_size > 10_000


@pytest.mark.parametrize("changes, message", [
    ({"defaults.K_D": [100.0, -1.0, 300.0, 230.0, 230.0, 230.0]}, "'K_D'.*positive definite"),
    ({"defaults.K_D": [[1.0, 2.0], [0.0, 1.0]]}, "'K_D'"),
    ({"cases.0.K_Pb": -5.0}, "K_Pb"),
    ({"defaults.reference.times": [0.0, 2.0, 1.0, 4.0, 5.0]}, "reference.times.*increasing"),
    ({"defaults.q0": [0.0] * 12}, "'q0'.*13"),
    ({"sim.octarotor.tilt": 2.0}, "sim.*tilt"),
    ({"kind": "sam-flight"}, "'kind'"),
    ({"defaults.k_v": 0.0}, "k_v"),
])
def test_bad_wbc_input_names_the_field(changes, message):
    with pytest.raises(config.StudyError, match=message):
        parsed(**changes)


@pytest.mark.parametrize("changes, message", [
    ({"sim.octarotor.tilt": 0.0, "sim.octarotor.drag_ratio": 0.0}, "octarotor.*rank"),
    ({"sim.model": "/nonexistent/sam.xml"}, "sim.model.*not found"),
    ({"defaults.K_D": [1000.0, 1000.0, 1000.0, 230.0, 230.0, 230.0]}, r"K_D.*< 2"),
])
def test_model_level_checks_fail_before_compiling(changes, message):
    with pytest.raises(config.StudyError, match=message):
        sam_wbc_study.build(parsed(**changes))


def test_out_path_that_is_a_file_is_refused_and_left_alone(tmp_path):
    target = tmp_path / "taken"
    target.write_text("keep me")
    with pytest.raises(config.StudyError, match="not a directory"):
        sam_wbc_study.run_wbc_study(parsed(), target)
    assert target.read_text() == "keep me"


def test_torque_limits_come_from_the_model():
    from tdpa_jax.slaves.sam import plant

    limits = sam_wbc_study.torque_limits(plant.load_model())
    assert np.all(np.isinf(limits[:6])) and limits[6:].tolist() == [176, 176, 100, 100, 100, 38, 38]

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


def test_table_4_3_comparison_reads_the_controllers_by_structure():
    """The thesis comparison finds controllers 1, 2, 3 by their structure (not their names), forms the
    ratios the thesis argues with from the rows, and holds the printed Table 4.3 beside them."""
    study = parsed()
    columns = sam_wbc_study.TABLE_COLUMNS
    values = {1: dict(zip(columns, [0.05] * 6 + [0.12, 12.0, 36.0, 38.0, 0.0])),
              2: dict(zip(columns, [0.01] * 6 + [0.33, 11.0, 12.0, 0.0, 3.2])),
              3: dict(zip(columns, [0.01] * 6 + [0.18, 12.5, 8.0, 5.0, 2.0]))}
    assert [sam_wbc_study.controller_number(c) for c in study.cases] == [1, 2, 3]
    rows = [values[n] for n in (1, 2, 3)]
    c = sam_wbc_study.thesis_comparison(study, rows)
    assert c["tau_x_1_over_3"]["ours"] == pytest.approx(36.0 / 8.0)
    assert c["tau_n_1_over_3"]["ours"] == pytest.approx(38.0 / 5.0)
    assert c["tau_x_1_over_3"]["thesis"] == pytest.approx(67.20 / 3.292) and c["tau_x_1_over_3"]["thesis"] > 20
    assert c["tau_mu_2_below_3"] == {"ours": False, "thesis": True}
    assert c["q_1-6"]["thesis"] == [0.141, 0.568, 0.218]
    table = sam_wbc_study.markdown_table([dict(r, name=f"c{i}", thrust_feasible_fraction=1.0) for i, r in enumerate(rows)], c)
    assert "thesis no. 3" in table and "| tau_x: no. 1 / no. 3 | 4.5 | 20.4 |" in table
    # a study without controller 2 has nothing to compare
    assert sam_wbc_study.thesis_comparison(study.model_copy(update={"cases": [study.cases[0], study.cases[2]]}),
                                           [rows[0], rows[2]]) is None

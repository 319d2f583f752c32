"""studies/gain_tuning.ipynb runs end to end in a small configuration (issue 6): its parameter cell is
replaced, the notebook executed in a fresh kernel, and what it wrote is checked for consistency."""
import json
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

ROOT = Path(__file__).resolve().parents[1]
SMALL = """TRAIN_SCENARIOS = 4
HOLDOUT_SCENARIOS = 4
ITERATIONS_1DOF = 3
SLAVE = "device"
SE3_TRAIN_SCENARIOS = 2
SE3_HOLDOUT_SCENARIOS = 2
SE3_TRAIN_SECONDS = 3.0
SE3_EVAL_SECONDS = 6.0
ITERATIONS_SE3 = 2
LEARNING_RATE_SE3 = 0.5
SCHEDULE_TRAIN_SCENARIOS = 4
SCHEDULE_HOLDOUT_SCENARIOS = 4
SCHEDULE_HOLDOUT_SECONDS = 2.0
ITERATIONS_SCHEDULE = 2
OUT = {out!r}
"""


@pytest.mark.slow
def test_gain_tuning_notebook_runs_in_a_small_configuration(tmp_path):
    nb = nbformat.read(ROOT / "studies" / "gain_tuning.ipynb", as_version=4)
    params = [c for c in nb.cells if "parameters" in c.get("metadata", {}).get("tags", [])]
    assert len(params) == 1, "the notebook needs exactly one cell tagged 'parameters'"
    params[0].source = SMALL.format(out=str(tmp_path / "out"))
    nbclient.NotebookClient(nb, timeout=900, kernel_name="python3",
                            resources={"metadata": {"path": str(ROOT)}}).execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    assert not [o for o in outputs if o.output_type == "error"]
    images = [o for o in outputs if "image/png" in o.get("data", {})]
    assert len(images) >= 4  # the tuning and before/after figures of both tunings are shown inline
    one = json.loads((tmp_path / "out" / "1dof" / "summary.json").read_text())
    assert one["iterations"] == 3 and 0.0 < one["tuned_gains"]["K"] < 2.0
    se3 = json.loads((tmp_path / "out" / "se3" / "summary.json").read_text())
    assert se3["name"] == "tune-6dof-hug" and se3["iterations"] == 2
    history = (tmp_path / "out" / "se3" / "history.csv").read_text().splitlines()
    assert len(history) == 3  # the header and two iterations
    for g in se3["tuned_gains"].values():
        assert 0.0 < g < 2.0  # (3.49) by construction
    assert se3["tuned_gains"] != se3["initial_gains"]  # the gradient moved them
    for row in se3["evaluation"].values():
        assert row["min_passivity_margin"] >= -1e-9  # the exact law, training windows and held-out
    # part 3: the schedule compared with the thesis's constant and the constant part 1 tuned
    learned = json.loads((tmp_path / "out" / "schedule" / "summary.json").read_text())
    assert learned["iterations"] == 2 and list(learned["comparison"]) == ["thesis", "tuned_constant", "initial", "tuned"]
    assert learned["config"]["tune"]["compare"]["tuned_constant"]["K_schedule"] == one["tuned_gains"]["K"]
    assert len(images) >= 7  # and the comparison, schedule and its before/after figures

"""The project's own batch regression check and the quick Monte Carlo study, as a user's CI runs them."""
import json
from pathlib import Path

import pytest

from conftest import run_cli

ROOT = Path(__file__).resolve().parents[1]


def test_project_regression_check_against_committed_baseline():
    res = run_cli("check", "studies/ci-check.toml", "--baseline", "studies/ci-baseline.json", cwd=ROOT)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "all metrics within tolerance" in res.stdout


@pytest.mark.slow
def test_mc_1dof_stability_quick_is_passive(tmp_path):
    res = run_cli("sweep", "mc-1dof-stability", "--quick", "--out", str(tmp_path / "mc"), "--no-progress", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    summary = json.loads((tmp_path / "mc" / "summary.json").read_text())
    assert summary["scenarios"] == 128
    assert summary["fraction_passive"] == 1.0 and summary["fraction_finite"] == 1.0

"""SE(3) gain tuning: input checks before any compilation (the end-to-end run is in test_notebook.py,
the loop's gradients against finite differences in test_sam_teleop.py)."""
import pytest

from tdpa_jax import kinds
from tdpa_jax.engines import tune_se3


def test_start_values_outside_the_convergent_range_are_rejected_before_compiling():
    for bad in ({"k_R": 0.0}, {"K_T": 2.0}, {"k_R": -0.1, "K_T": 0.02}):
        with pytest.raises(ValueError, match=r"allowed range \(0, 2\)"):
            tune_se3.tune_gains(None, None, None, None, 1, bad)
    with pytest.raises(ValueError, match="tunable SE\\(3\\) gains"):
        tune_se3.tune_gains(None, None, None, None, 1, {"K": 0.1})


def test_only_se3_study_kinds_are_tunable_here():
    with pytest.raises(ValueError, match="cartesian-teleop"):
        tune_se3.study_problem(kinds.resolve_study("ch3-1dof-wall"))


def test_constrained_gains_round_trip_and_stay_inside_3_49():
    import numpy as np

    start = {"k_R": 0.02, "K_T": 1.5}
    back = tune_se3.constrain({k: np.float64(v) for k, v in tune_se3.to_unconstrained(start).items()})
    assert all(abs(float(back[k]) - start[k]) < 1e-12 for k in start)
    for theta in (-1e3, -30.0, 0.0, 30.0, 1e3):
        g = tune_se3.constrain({"k_R": np.float64(theta), "K_T": np.float64(theta)})
        assert all(0.0 < float(v) < 2.0 for v in g.values())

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


def test_a_bad_unroll_is_rejected_before_compiling():
    for bad in (0, 65, 2.5, True):
        with pytest.raises(ValueError, match=r"unroll = .*allowed an integer in \[1, 64\]"):
            tune_se3.tune_gains(None, None, None, None, 1, {"k_R": 0.02}, unroll=bad)


@pytest.mark.parametrize("gradient, expected", [("reverse", {"segment": 0, "unroll": 8}),
                                                ("forward", {"segment": 0, "unroll": 1})])
def test_reverse_mode_alone_gets_the_callers_segment_and_unroll(monkeypatch, gradient, expected):
    """``tune_gains(..., segment, unroll)`` reaches the loss's scan in reverse mode; forward mode carries its
    tangents through the plain scan (segment 0, unroll 1) whatever the caller asked."""
    seen = {}

    class Built(Exception):
        pass

    def loss_built(make_slave, config, in_axes, batch, weights, segment, unroll):
        seen.update(segment=segment, unroll=unroll)
        raise Built  # stop before anything compiles

    monkeypatch.setattr(tune_se3, "batch_loss_fn", loss_built)
    with pytest.raises(Built):
        tune_se3.tune_gains(None, None, None, None, 1, {"k_R": 0.02}, gradient=gradient,
                            segment=0 if gradient == "reverse" else 7, unroll=8)
    assert seen == expected


def test_the_batch_loss_unrolls_its_scan_as_asked():
    """``batch_loss_fn(..., unroll=4)`` traces the SE(3) loop's scan with unroll 4 (traced, not compiled)."""
    import jax
    from conftest import scan_unrolls

    groups, make_slave = tune_se3.study_problem(kinds.resolve_study("ch3-6dof-hug"))
    indices, params, in_axes, config = next(iter(groups.values()))
    config, batch = config._replace(steps=4), len(indices)
    theta = tune_se3.to_unconstrained({"k_R": 0.02, "K_T": 0.02})
    unrolls = {u: set(scan_unrolls(jax.make_jaxpr(tune_se3.batch_loss_fn(make_slave, config, in_axes, batch,
                                                                            segment=0, unroll=u))(theta, params).jaxpr))
               for u in (1, 4)}
    assert 4 in unrolls[4] and 4 not in unrolls[1], unrolls

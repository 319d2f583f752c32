"""The human-like operator (devices.human): draws from the scenario's key alone, the scripted operator when
off, and its parameters validated before compiling."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tdpa_jax import kinds
from tdpa_jax.devices import human
from tdpa_jax.io.config import StudyError, parse_overrides
from tdpa_jax.kinds import scenario
from tdpa_jax.loops import teleop

ON = ["defaults.operator.human.enabled=true", 'grid.compensator=["gain"]', "grid.rtt_ms=[200]", "sim.duration=3.0",
      "sim.record_every=0"]


def _run(seeds, extra=(), rtt_ms=200):
    on = [o for o in ON if not o.startswith("grid.rtt_ms")] + [f"grid.rtt_ms=[{rtt_ms}]"]
    study = kinds.resolve_study("ch3-1dof-wall", parse_overrides(on + list(extra)))
    case = study.cases[0]
    study = study.model_copy(update={"cases": [case.model_copy(update={"seed": s, "name": f"s{i}"}) for i, s in enumerate(seeds)]})
    params, axes = scenario.study_params(study)
    summary = teleop.batched_rollout(scenario.loop_config(study), params, axes)[0]
    return {k: np.asarray(v) for k, v in summary._asdict().items()}, params


@pytest.mark.slow  # over 10 s on the 2-core CPU: the full tier
def test_draws_depend_on_the_scenario_key_only():
    a, pa = _run([3, 5])
    b, pb = _run([5, 7, 3, 3])
    for key in ("drift_rms", "peak_slave_force", "pc_fraction_slave", "energy_budget"):
        np.testing.assert_array_equal(a[key][0], b[key][2], err_msg=key)  # seed 3 alone and among others
        np.testing.assert_array_equal(b[key][2], b[key][3], err_msg=key)
        np.testing.assert_array_equal(a[key][1], b[key][0], err_msg=key)
    assert a["energy_budget"][0] != a["energy_budget"][1]  # another seed, another person
    dtype = jnp.float64
    one = lambda p, i: jax.tree.map(lambda x: np.asarray(x)[i] if np.ndim(x) and np.shape(x)[0] == len(p.human.key) else x, p.human)  # noqa: E731
    d1 = human.draw(one(pa, 0), 1, 3.0, dtype)
    d2 = human.draw(one(pb, 2), 1, 3.0, dtype)
    for x, y in zip(d1, d2):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_draws_stay_in_their_ranges():
    base = _run([0])[1]
    p = jax.tree.map(lambda x: np.asarray(x)[0] if np.ndim(x) and np.shape(x)[0] == 1 else x, base.human)
    for seed in range(20):
        key = jax.random.key_data(jax.random.key(seed))
        d = human.draw(p._replace(key=key), 1, 3.0, jnp.float64)
        assert 0.5 <= float(d.stiffness_scale) <= 2.0 and 0.5 <= float(d.damping_scale) <= 2.0
        assert np.all(np.abs(np.asarray(d.amplitude_scale) - 1) <= 0.15) and abs(float(d.time_scale) - 1) <= 0.15
        assert np.all((np.asarray(d.wobble_frequency) >= 1.0) & (np.asarray(d.wobble_frequency) <= 4.0))
        starts = np.asarray(d.pause_start)
        assert np.all(np.isinf(starts) | ((starts >= 0) & (starts <= 3.0)))


def test_off_is_the_scripted_operator_exactly():
    off, _ = _run([3], ["defaults.operator.human.enabled=false"])
    plain = kinds.resolve_study("ch3-1dof-wall", parse_overrides(ON[1:]))
    params, axes = scenario.study_params(plain.model_copy(update={"cases": [plain.cases[0].model_copy(update={"seed": 3})]}))
    ref = teleop.batched_rollout(scenario.loop_config(plain), params, axes)[0]
    for key in ("drift_rms", "peak_master_force", "energy_budget"):
        np.testing.assert_array_equal(off[key], np.asarray(getattr(ref, key)), err_msg=key)


def test_the_push_raises_the_operator_force_against_the_wall():
    """Pushing harder when the slave stops short: a hand holding a target beyond the wall (felt at zero
    delay) pushes with more force in the contact when it integrates its shortfall than when it does not
    (same person otherwise). Under delay TDPA's PCs let the master move on while the slave stalls, so the
    hand falls short much less: the push is there for what it feels."""
    hold = ["defaults.operator.offset=0.0", "defaults.operator.amplitude=0.0", "defaults.operator.human.wobble=0.0",
            "defaults.operator.waypoints=[[0.0, 0.0], [1.0, 2.0], [3.0, 2.0]]"]  # a ramp to 2 rad, held
    pushing, _ = _run([4], hold + ["defaults.operator.human.push_gain=2.0", "defaults.operator.human.push_max=0.5"], rtt_ms=0)
    still, _ = _run([4], hold + ["defaults.operator.human.push_gain=0.0"], rtt_ms=0)
    assert pushing["contact_count"][0] >= 1
    assert pushing["contact_peak_force_operator"].max() > 1.1 * still["contact_peak_force_operator"].max()


@pytest.mark.parametrize("override, message", [
    ("defaults.operator.human.scale_low=3.0", "scale_low"),
    ("defaults.operator.human.amplitude_jitter=1.5", "amplitude_jitter"),
    ("defaults.operator.human.wobble_low_hz=0.0", "wobble_low_hz"),
])
def test_bad_human_parameters_are_named(override, message):
    with pytest.raises(StudyError, match=message):
        kinds.resolve_study("ch3-1dof-wall", parse_overrides(["defaults.operator.human.enabled=true", override]))

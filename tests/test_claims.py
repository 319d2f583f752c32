"""Section 3.6.1's quantities (core.contacts), the chapter-3 claims (core.claims) and their sensitivity map
(engines.sensitivity, `tdpa-jax claims`)."""
import json

import jax.numpy as jnp
import numpy as np
import pytest

from tdpa_jax.core import claims, contacts
from tdpa_jax.io.config import StudyError, parse_overrides


def _log(penetration, dt=0.01, master=None):
    """Run the contact log over a penetration sequence (True = in the wall), master position = step index."""
    log = contacts.init(jnp.float64)
    for k, pen in enumerate(penetration):
        m = float(k) if master is None else master[k]
        log = contacts.update(log, jnp.array(pen), dt, m, 0.1 * k, 2.0 * pen + k * 1e-3, 1.0 + k * 1e-3)
    return log


def test_contacts_debounce_onsets_and_peaks():
    dt = 0.01  # RELEASE_S = 0.2 s = 20 steps
    seq = [False] * 5 + [True] * 3 + [False] * 5 + [True] * 2 + [False] * 30 + [True] * 4 + [False] * 25
    log = _log(seq, dt)
    # the 5-step gap (< 0.2 s) is a bounce inside the first contact; the 30-step gap ends it
    assert int(log.count) == 2
    np.testing.assert_allclose(np.asarray(log.onset_master[:2]), [5.0, 45.0])
    np.testing.assert_allclose(np.asarray(log.onset_drift[:2]), [0.5, 4.5])
    # the first contact's peak environment force includes its bounce (step 14: 2 + 0.014)
    np.testing.assert_allclose(float(log.peak_force_env[0]), 2.014)
    np.testing.assert_allclose(float(log.peak_force_env[1]), 2.048)
    assert np.all(np.asarray(log.onset_master[2:]) == 0.0)


def test_contacts_beyond_the_record_are_counted_not_written():
    seq = ([True] + [False] * 25) * (contacts.MAX_CONTACTS + 3)
    log = _log(seq, 0.01)
    assert int(log.count) == contacts.MAX_CONTACTS + 3
    np.testing.assert_allclose(np.asarray(log.onset_master), 26.0 * np.arange(contacts.MAX_CONTACTS))


def test_trend_is_the_least_squares_slope_of_the_recorded_contacts():
    values = jnp.array([2.0, 1.7, 1.5, 1.1, 0.0, 0.0, 0.0, 0.0])
    slope = np.polyfit(np.arange(4), np.asarray(values[:4]), 1)[0]
    np.testing.assert_allclose(float(contacts.trend(values, jnp.array(4))), slope, rtol=1e-12)
    assert float(contacts.trend(values, jnp.array(1))) == 0.0
    # counts beyond the record use the recorded entries only
    full = jnp.arange(8.0)
    np.testing.assert_allclose(float(contacts.trend(full, jnp.array(12))), 1.0)


def _wall_metrics(**changes):
    """Synthetic metrics of the nine ch3-1dof-wall cases where every claim holds; ``changes``: {case: {key: value}}."""
    m = {}
    for r in claims.RTTS:
        m[f"rtt{r}-none"] = dict(passive=True, contact_count=5, contact_onset_trend=-0.05,
                                 contact_operator_force_trend=0.2, contact_peak_force_operator=np.array([1.0, 1.2, 1.4, 1.6, 1.8, 0, 0, 0]),
                                 drift_rms=0.3, drift_max=0.5, contact_onset_drift=np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0, 0, 0]),
                                 peak_slave_force=1.0, energy_injected=0.0, slave_vibration_rms=10.0,
                                 pc_fraction_slave=0.2 if r == 100 else 0.4)
        later = dict(contact_count=5, drift_max=0.3, contact_onset_drift=np.array([0.3, 0.05, 0.02, 0.01, 0.01, 0, 0, 0]))
        m[f"rtt{r}-accumulator"] = dict(passive=True, drift_rms=0.05, peak_slave_force=5.0, energy_injected=500.0,
                                        slave_vibration_rms=50.0, **later)
        m[f"rtt{r}-gain"] = dict(passive=True, drift_rms=0.1, peak_slave_force=1.1, energy_injected=2.0, slave_vibration_rms=11.0,
                                 **later)
    for case, values in changes.items():
        m[case] = {**m[case], **values}
    return m


def test_claims_hold_on_a_case_made_to_hold_them_and_each_fails_where_its_quantity_does():
    held = {c["claim"]: c["holds"] for c in claims.evaluate(_wall_metrics())}
    assert all(v for k, v in held.items() if k != "pc_almost_always@500")
    assert held["pc_almost_always@500"] is False
    flips = {
        "contacts_earlier@200": {"rtt200-none": {"contact_onset_trend": 0.02}},
        "operator_pushes_harder@500": {"rtt500-none": {"contact_operator_force_trend": -0.1}},
        "compensators_remove_drift@100": {"rtt100-gain": {"contact_onset_drift": np.array([0.3, 0.3, 0.3, 0.3, 0.3, 0, 0, 0])}},
        "compensators_remove_drift@500": {"rtt500-accumulator": {"contact_count": 1, "drift_max": 0.4}},
        "accumulator_spikes@500": {"rtt500-accumulator": {"peak_slave_force": 3.0}},
        "accumulator_injects_more@200": {"rtt200-accumulator": {"energy_injected": 15.0}},
        "gain_forces_normal@100": {"rtt100-gain": {"peak_slave_force": 1.6}},
        "accumulator_vibrates@100": {"rtt100-accumulator": {"slave_vibration_rms": 20.0}},
        "pc_busier_at_500": {"rtt500-none": {"pc_fraction_slave": 0.1}},
        "passive": {"rtt200-gain": {"passive": False}},
    }
    for claim, change in flips.items():
        result = {c["claim"]: c for c in claims.evaluate(_wall_metrics(**change))}
        assert result[claim]["holds"] is False and result[claim]["margin"] < 0, claim
        others = [k for k, c in result.items() if not c["holds"] and k not in (claim, "pc_almost_always@500")]
        assert not others, (claim, others)
    # too few contacts: the trend claims fail whatever the trend
    few = {c["claim"]: c["holds"] for c in claims.evaluate(_wall_metrics(**{"rtt100-none": {"contact_count": 2}}))}
    assert few["contacts_earlier@100"] is False and few["operator_pushes_harder@100"] is False


def test_no_claim_set_for_other_case_names():
    assert claims.evaluate({"a": {}, "b": {}}) == []


@pytest.mark.slow  # over 10 s on the 2-core CPU: the full tier
def test_sensitivity_quick_variant_writes_one_row_per_claim(tmp_path):
    """The built-in map's quick variant, run through the CLI's engine (CI): one table row a claim."""
    from tdpa_jax.engines import sensitivity

    spec = sensitivity.load("claims-ch3-1dof-wall", quick=True)
    result = sensitivity.run(spec, tmp_path, figures=True, progress=lambda *_: None)
    ids = [c.id for c in claims.CLAIM_SETS["1-DoF wall (section 3.6.1)"]]
    assert [row["claim"] for row in result["table"]] == ids
    table = (tmp_path / "claims.md").read_text().splitlines()
    assert sum(line.startswith("| ") and not line.startswith("| claim") for line in table) == len(ids)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["points"] == spec.scenarios == 4
    for row in summary["table"]:
        assert 0.0 <= row["fraction"] <= 1.0
        assert set(row["by_parameter"]) == {"master.mass", "master.damping", "operator.stiffness", "operator.damping",
                                            "slave_pd.stiffness", "slave_pd.damping", "slave_pd.feedforward", "operator.amplitude"}
    points = (tmp_path / "points.csv").read_text().splitlines()
    assert len(points) == 1 + spec.scenarios
    assert (tmp_path / "claims_map.png").stat().st_size > 1000
    from tdpa_jax.engines.replot import replot  # `tdpa-jax plot DIR` redraws it from summary.json alone

    replot(tmp_path, "png", tmp_path / "again")
    assert (tmp_path / "again" / "claims_map.png").read_bytes() == (tmp_path / "claims_map.png").read_bytes()
    # the same parameter point gives the same claims (draws depend on (seed, point) only, not on the batch)
    sensitivity.run(spec.model_copy(update={"scenarios": 2}), tmp_path / "two", figures=False, progress=lambda *_: None)
    assert (tmp_path / "two" / "points.csv").read_text().splitlines() == points[:3]


@pytest.mark.parametrize("override, message", [
    ('params.rtt_ms={dist="uniform", low=0.0, high=100.0}', "params.rtt_ms: defines the base study's cases"),
    ('params."slave.mass"={dist="uniform", low=-1.0, high=0.1}', "slave.mass"),
    ('base="ch3-6dof-hug"', "unknown parameter 'master.mass' for a 'cartesian-teleop' study"),
])
def test_bad_sensitivity_configs_are_named_before_compiling(override, message):
    from tdpa_jax.engines import sensitivity

    with pytest.raises(StudyError, match=message):
        sensitivity.load("claims-ch3-1dof-wall", quick=True, overrides=parse_overrides([override]))

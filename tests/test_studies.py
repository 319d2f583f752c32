"""The chapter 3 studies, run short, show the thesis's qualitative claims (section 3.6)."""
import numpy as np
import pytest

from tdpa_jax import kinds
from tdpa_jax.kinds import scenario
from tdpa_jax.loops import teleop
from tdpa_jax.core import verdicts
from tdpa_jax.core.scanning import trajectory_arrays

from conftest import as_float32


def _short(name, duration):
    return kinds.with_duration(kinds.resolve_study(name), duration)


@pytest.fixture(scope="module")
def wall_1dof():
    study = _short("ch3-1dof-wall", 10.0)  # two and a half sinusoid periods: two wall contacts
    params, axes = scenario.study_params(study)
    summary, traj = teleop.batched_rollout(scenario.loop_config(study, record_envelope=True), params, axes)
    by_name = {c.name: i for i, c in enumerate(study.cases)}
    return study, {k: np.asarray(v) for k, v in summary._asdict().items()}, trajectory_arrays(traj), by_name


def test_nine_cases_all_passive(wall_1dof):
    study, s, _, _ = wall_1dof
    assert len(study.cases) == 9
    assert np.all(s["min_passivity_margin"] >= -1e-9)
    assert np.all(s["finite"])


@pytest.mark.parametrize("rtt", [200, 500])
def test_uncompensated_drift_grows_over_wall_contacts(wall_1dof, rtt):
    """Figs. 3.10/3.13: the drift accumulates from one wall contact to the next (mean |x_err| over the
    first and the second sinusoid period, 0-4 s and 4-8 s, each with one contact)."""
    _, _, tr, idx = wall_1dof
    i = idx[f"rtt{rtt}-none"]
    t, d = tr["t"][i], np.abs(tr["drift"][i][:, 0])
    first, second = d[t <= 4.0].mean(), d[(t > 4.0) & (t <= 8.0)].mean()
    assert first > 0.05
    assert second > 1.2 * first


@pytest.mark.parametrize("rtt", [200, 500])
def test_both_compensators_remove_most_of_the_drift(wall_1dof, rtt):
    _, s, _, idx = wall_1dof
    none = s["drift_rms"][idx[f"rtt{rtt}-none"]]
    for comp in ("accumulator", "gain"):
        assert s["drift_rms"][idx[f"rtt{rtt}-{comp}"]] < 0.5 * none


@pytest.mark.parametrize("rtt", [100, 200, 500])
def test_accumulator_force_spikes_exceed_gain_k(wall_1dof, rtt):
    """Figs. 3.8/3.11/3.14 vs 3.9/3.12/3.15: torque spikes and injected energy of the accumulator."""
    _, s, _, idx = wall_1dof
    acc, gain = idx[f"rtt{rtt}-accumulator"], idx[f"rtt{rtt}-gain"]
    assert s["peak_slave_force"][acc] > 3 * s["peak_slave_force"][gain]
    assert s["energy_injected"][acc] > 10 * s["energy_injected"][gain]


def test_3dof_translational_compensator_reduces_drift():
    study = _short("ch3-3dof", 10.0)
    params, axes = scenario.study_params(study)
    s = teleop.batched_rollout(scenario.loop_config(study, record_every=0), params, axes)[0]
    none, gain = [c.name for c in study.cases].index("none"), [c.name for c in study.cases].index("gain")
    assert np.all(np.asarray(s.min_passivity_margin) >= -1e-9)
    assert np.asarray(s.drift_rms)[gain] < 0.7 * np.asarray(s.drift_rms)[none]
    # smooth compensation: no force spike beyond the task's normal range
    assert np.asarray(s.peak_slave_force)[gain] < 1.5 * np.asarray(s.peak_slave_force)[none]


def test_float32_gives_the_same_verdicts_and_drift(wall_1dof):
    """GPU sweeps may run float32: the passivity verdicts match float64 and, for the smooth cases
    (none, gain-K), the drift RMS agrees to 15 %. The accumulator's impulse-like spikes make its
    trajectory sensitive to rounding, so only its verdict is compared."""
    study, s64, _, idx = wall_1dof
    params, axes = scenario.study_params(study)
    params32 = as_float32(params)
    s32 = teleop.batched_rollout(scenario.loop_config(study, record_every=0), params32, axes)[0]
    floats = {f: str(np.asarray(v).dtype) for f, v in s32._asdict().items() if np.issubdtype(np.asarray(v).dtype, np.floating)}
    assert set(floats.values()) == {"float32"}, floats  # the step fractions too (an int count / a Python float is float64 under x64)
    v32 = {k: np.asarray(v) for k, v in verdicts.verdicts(s32).items()}
    v64 = {k: np.asarray(v) for k, v in verdicts.verdicts(teleop.Summary(**s64)).items()}
    for name in ("passive", "stable", "slave_termination_active", "finite"):
        np.testing.assert_array_equal(v32[name], v64[name], err_msg=name)
    assert np.all(v64["passive"]) and np.all(v64["stable"])
    # Fig. 3.5's PD (feedforward 1, as the study ships): the audit flags the slave termination in the
    # delayed cases (200 and 500 ms), in both precisions alike
    assert v64["slave_termination_active"].sum() == 6
    smooth = [i for name, i in idx.items() if not name.endswith("accumulator")]
    np.testing.assert_allclose(np.asarray(s32.drift_rms)[smooth], s64["drift_rms"][smooth], rtol=0.15)


def test_device_torque_limits_are_never_exceeded_and_the_accumulator_saturates(wall_1dof):
    """ch3-1dof-wall's motor-gear units stop at 5 N m: no applied torque beyond it on any step (the in-scan
    peaks cover every step, the recorded traces every fifth), the accumulator's spikes saturate there and
    nothing else does, and every case stays passive with the POs counting the applied torques."""
    study, s, tr, idx = wall_1dof
    limit = study.cases[0].slave.force_limit
    assert limit == study.cases[0].master.force_limit == 5.0
    assert np.all(s["peak_slave_force"] <= limit) and np.all(s["peak_master_force"] <= limit)
    assert np.abs(tr["force_slave"]).max() <= limit and np.abs(tr["force_master"]).max() <= limit
    for name, i in idx.items():
        saturates = s["saturation_fraction_slave"][i] > 0
        assert saturates == name.endswith("accumulator"), name
        if saturates:
            assert s["peak_slave_force"][i] == limit
    assert np.all(s["min_passivity_margin"] >= -1e-9)


def test_contact_log_matches_the_recorded_penetrations(wall_1dof):
    """The in-scan contact log (core.contacts) against the recorded slave trajectory: the number of
    contacts, and at each onset the master's position (to the recording's 5-step resolution)."""
    from tdpa_jax.core import contacts

    study, s, tr, idx = wall_1dof
    wall = study.cases[0].wall.position
    every = study.sim.record_every * study.sim.dt
    for name in ("rtt100-none", "rtt200-gain"):
        i = idx[name]
        inside = tr["x_slave"][i][:, 0] > wall
        onsets, out_since = [], np.inf
        for k, pen in enumerate(inside):
            if pen and out_since >= contacts.RELEASE_S - 1e-9:
                onsets.append(k)
            out_since = 0.0 if pen else out_since + every
        assert int(s["contact_count"][i]) == len(onsets) >= 2, name
        np.testing.assert_allclose(s["contact_onset_master"][i][:len(onsets)], tr["x_master"][i][onsets, 0], atol=0.05)


def test_the_recorded_envelope_reaches_the_peaks_the_metrics_report(wall_1dof):
    """The figures draw the traces through each window's min and max (scanning.Envelope): their peak is
    the in-scan metric's exactly, where every fifth step alone misses the accumulator's spikes; and the
    contact bands (plots.contact_mask) cover every recorded penetration of the wall."""
    from tdpa_jax.io import plots

    study, s, tr, idx = wall_1dof
    for key, metric in (("force_slave", "peak_slave_force"), ("force_master", "peak_master_force")):
        envelope_peak = np.maximum(np.abs(tr[key + "_min"]), np.abs(tr[key + "_max"])).max(axis=(1, 2))
        np.testing.assert_array_equal(envelope_peak, s[metric])
        assert np.all(tr[key + "_min"] <= tr[key]) and np.all(tr[key] <= tr[key + "_max"])
    for name in ("rtt100-accumulator", "rtt500-none"):
        i = idx[name]
        case = {k: v[i] for k, v in tr.items()}
        inside = case["x_slave"][:, 0] > study.cases[i].wall.position  # after a window's last step
        in_contact = plots.contact_mask(case, "force_env")
        # the wall pushes in the window after a penetration (unless the slave bounced out within it)
        assert inside.sum() > 10 and np.mean(in_contact[1:][inside[:-1]]) > 0.9, name
        assert np.mean(in_contact[1:] == inside[:-1]) > 0.95, name

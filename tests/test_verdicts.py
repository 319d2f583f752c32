"""Verdicts that a blow-up cannot pass, an energy audit independent of the POs, and the components'
numerics tested directly (issue 17).

The network audit recomputes the energy the channel absorbed from the applied (post-PC) port
variables the loop records every step, dT sum[(-F_m) . V_m - F_s . V_sd], without the POs' own
bookkeeping: TDPA makes it >= 0 at every step (W_M + W_S >= 0 and E_in grows), so an error in what
the POs observe (a port power without V_ad, a PC of the wrong sign or metric, an energy read one step
late) shows up here while ``min_passivity_margin`` (W + dissipated, >= 0 by construction) stays fine.
"""
import copy
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_teleop import WALL_CASE, _random_case, _run, _study

from tdpa_jax.core import channel, lie, passivity, verdicts
from tdpa_jax.io import config
from tdpa_jax.devices import euclidean
from tdpa_jax.kinds import scenario
from tdpa_jax.loops import teleop
from tdpa_jax.kinds.euclidean_study import run_study

AUDIT_TOL = 1e-9  # J


def _traj(study, **overrides):
    params, axes, cfg, summary, traj = _run(study, **overrides)
    return params, {k: np.asarray(v) for k, v in summary._asdict().items()}, {k: np.asarray(v) for k, v in traj._asdict().items()}


def network_energy(traj, dt):
    """Cumulative energy absorbed by the channel, from the applied port variables (batch, steps)."""
    power = (-traj["force_master"] * traj["v_port_master"]).sum(-1) - (traj["force_slave"] * traj["v_ref"]).sum(-1)
    return np.cumsum(dt * power, axis=1)


def termination_audit(traj, params, dt):
    """The slave termination's net received energy with the sampled spring's injection credited, over
    time (batch, steps), from the recorded applied variables and the PD stiffness alone."""
    kp = np.asarray(params.slave_pd.stiffness)
    kp = kp[:, None, :] if kp.ndim == 2 else kp[None, None, :]
    power = (traj["force_slave"] * traj["v_ref"]).sum(-1)
    sampling = 0.5 * dt * dt * (kp * traj["v_ref"] ** 2).sum(-1)
    return np.cumsum(dt * power + sampling, axis=1)


def _seeded_cases(n, dof, seed=7):
    draws = np.random.default_rng(seed)
    return [_random_case(i, dof, draws) for i in range(n)]


@pytest.fixture(scope="module")
def audited():
    """Random scenarios recorded every step: 1-DoF coupled, 3-DoF coupled and concatenated."""
    runs = {}
    for dof, pc, n in ((1, "coupled", 16), (3, "coupled", 6), (3, "concatenated", 6)):
        study = _study(_seeded_cases(n, dof), dof=dof, pc=pc, duration=2.0, record_every=1)
        runs[(dof, pc)] = (study, *_traj(study))
    return runs


@pytest.mark.slow
@pytest.mark.parametrize("key", [(1, "coupled"), (3, "coupled"), (3, "concatenated")])
def test_network_absorbs_energy_at_every_step(audited, key):
    study, params, summary, traj = audited[key]
    energy = network_energy(traj, study.sim.dt)
    assert energy.min() >= -AUDIT_TOL, energy.min(axis=1)
    # the scenarios exercise the PCs (else the audit would test nothing)
    assert np.mean(summary["pc_fraction_slave"] > 0.01) > 0.5


@pytest.mark.parametrize("key", [(1, "coupled"), (3, "coupled"), (3, "concatenated")])
def test_slave_termination_audit_from_the_recorded_variables(audited, key):
    """The passive default (damping on the measured velocity) never emits more than it received, the
    sampled spring's injection credited; the loop's own audit agrees with the recomputed one."""
    study, params, summary, traj = audited[key]
    audit = termination_audit(traj, params, study.sim.dt)
    margin = np.minimum(audit.min(axis=1), 0.0) + stored_initial(params, study)  # the loop's minimum starts at 0
    np.testing.assert_allclose(summary["slave_termination_margin"], margin, rtol=1e-9, atol=1e-12)
    assert np.all(margin >= -(AUDIT_TOL + 1e-3 * summary["slave_termination_received"]))
    assert not verdicts.verdicts(teleop.Summary(**summary))["slave_termination_active"].any()


def stored_initial(params, study):
    """The wall's spring energy at x0 (the only storage of a system that starts at rest)."""
    x0 = np.broadcast_to(np.asarray(params.x0), (len(study.cases), study.sim.dof))
    normal = np.broadcast_to(np.asarray(params.wall.normal), x0.shape)
    pen = np.maximum((normal * x0).sum(-1) - np.asarray(params.wall.position), 0.0)
    return 0.5 * np.asarray(params.wall.stiffness) * pen * pen


def test_the_loops_admittance_correction_is_along_the_slaves_inverse_inertia(audited):
    """In the 3-DoF coupled loop (unequal masses per axis), wherever the slave PC acts,
    V_pc = V~_sd + V_ad - V_sd is parallel to Lambda_s^-1 F_s (3.21)-(3.24), not to F_s."""
    study, params, summary, traj = audited[(3, "coupled")]
    v_pc = traj["v_delayed"] + traj["v_drift_comp"] - traj["v_ref"]
    direction = traj["force_slave"] / np.asarray(params.slave.mass)[:, None, :]
    acting = np.abs(v_pc).max(-1) > 1e-9
    assert acting.sum() > 100
    a, b = v_pc[acting], direction[acting]
    cosine = (a * b).sum(-1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))
    np.testing.assert_allclose(cosine, 1.0, atol=1e-9)
    masses = np.asarray(params.slave.mass)
    assert np.all(masses.max(-1) > 1.2 * masses.min(-1))  # unequal: a correction along F_s would differ


def test_one_step_late_reference_damping_is_flagged_active():
    """A 3-DoF concatenated case with K = 1.89 I, jitter and Gilbert-Elliott loss: with the damper on
    the one-step-old V_sd (feedforward 1) the slave port emits more than it received; the default
    damps the measured velocity and passes. The PO margins look fine in both."""
    ch = {"jitter_ms": 30.0, "loss": 0.05, "loss_model": "gilbert_elliott", "p_good_to_bad": 0.05,
          "p_bad_to_good": 0.3, "loss_bad": 0.9}
    base = dict(copy.deepcopy(WALL_CASE), rtt_ms=400.0, compensator="gain", K=1.89, seed=3,
                channel={"forward": ch, "backward": ch},
                operator=dict(WALL_CASE["operator"], offset=[0.95, 0.1, 0.0], amplitude=[0.95, 0.3, 0.2]))
    cases = [dict(base, name=f"ff{c}", slave_pd=dict(WALL_CASE["slave_pd"], feedforward=c)) for c in (0.0, 1.0)]
    study = _study(cases, dof=3, pc="concatenated", duration=4.0)
    summary = _run(study)[3]
    v = {k: np.asarray(x) for k, x in verdicts.verdicts(summary).items()}
    np.testing.assert_array_equal(v["slave_termination_active"], [False, True])
    assert np.all(v["passive"])
    margin = np.asarray(summary.slave_termination_margin)
    assert margin[1] < -np.asarray(summary.slave_termination_received)[1]  # emitted more than twice what it received


def _diverging_wall(stability_check):
    sim = {"dt": 0.001, "duration": 5.0, "dof": 1, "record_every": 0, "max_delay_ms": 250}
    if stability_check is not None:
        sim["stability_check"] = stability_check
    raw = {"name": "diverging", "sim": sim,
           "defaults": dict(copy.deepcopy(WALL_CASE), rtt_ms=100.0, wall={"position": 1.5, "stiffness": 1e6, "damping": 1.0}),
           "grid": {"compensator": ["none", "gain"]}}
    return config.parse_study(raw)


def test_a_diverging_wall_is_refused_before_compiling_with_the_field_named():
    with pytest.raises(config.StudyError, match=r"wall\.stiffness.*spectral radius.*allowed range \[0, "):
        _diverging_wall("error")
    with pytest.raises(config.StudyError, match="explicit-stability"):  # the default is "error"
        _diverging_wall(None)


@pytest.mark.parametrize("mass,implicit,explicit", [(0.02, 0.0, 0.0), (0.02, 0.05, 1.0), (0.3, 2.0, 6.0), (0.005, 2.0, 0.0)])
def test_the_stability_bound_is_the_integrators(mass, implicit, explicit):
    """The pre-check's largest stable stiffness is where ``euclidean.device_step`` under an explicit
    spring-damper turns from bounded to growing (simulated, 20000 steps), and 4 m / dT^2 without damping."""
    dt = 1e-3
    k_max = config._largest_stable_stiffness(mass, implicit, explicit, dt)
    if implicit == 0.0 and explicit == 0.0:
        np.testing.assert_allclose(k_max, 4 * mass / dt**2, rtol=1e-9)
    params = euclidean.DeviceParams(jnp.array([mass]), jnp.array([implicit]), jnp.array([jnp.inf]))

    def amplitude(k):
        def step(state, _):
            force = -k * state.position - explicit * state.velocity
            return euclidean.device_step(state, force, params, dt), None
        state = jax.lax.scan(step, euclidean.DeviceState(jnp.array([1e-3]), jnp.array([0.0])), None, length=20000)[0]
        size = float(jnp.abs(state.position[0]) + dt * jnp.abs(state.velocity[0]))
        return size if np.isfinite(size) else np.inf

    assert amplitude(0.98 * k_max) < 1e-1  # started at 1e-3: bounded
    assert amplitude(1.02 * k_max) > 1e3  # grew by more than 1e6


def test_a_diverging_wall_is_not_stable_and_cannot_widen_its_tolerance():
    """Run anyway ("warn"): the slave blows up (energies of 1e10 J). Every case is stable = false,
    the tolerance stays at 1e-9 J however large the throughput (a margin below it would not pass), and
    the network stays passive: the blow-up is the explicit wall's, not the channel's."""
    with pytest.warns(UserWarning, match="explicit-stability"):
        study = _diverging_wall("warn")
    params, axes = scenario.study_params(study)
    summary = teleop.batched_rollout(scenario.loop_config(study, record_every=0), params, axes)[0]
    v = {k: np.asarray(x) for k, x in verdicts.verdicts(summary).items()}
    assert not v["stable"].any()
    np.testing.assert_array_equal(v["passivity_tolerance"], 1e-9)
    margin = np.asarray(summary.min_passivity_margin)
    np.testing.assert_array_equal(v["passive"], margin >= -1e-9)
    # 1e12 J and more with the cumulative observer, whose rounding at such energies (~1e-4 J a step)
    # switched the PC on spuriously; 1e10 J with the recursive one (passivity.observe): still 19 decades
    # above the tolerance, which must not grow with it
    assert np.asarray(summary.energy_throughput).max() > 1e9
    # the network itself stays passive: with the recursive observer (passivity.observe) W + dissipated
    # is exactly 0 after every action even at 1e10 J, where the cumulative sums' rounding (~1e-4 J a
    # step) gave margins below the tolerance and so a "not passive" verdict that the PCs had not
    # earned; what is left is the deficit the loop lets pass as rounding (a quarter of the verdict's
    # floor while the received energies are small). The divergence is the termination's, and "stable"
    # is the verdict that says so
    assert np.all(margin >= -0.25 * verdicts.ENERGY_FLOOR) and v["passive"].all()


def _summary(dtype, **values):
    base = dict(drift_final=0.1, drift_max=0.2, drift_rms=0.1, tracking_rms=0.1, peak_slave_force=1.0,
                peak_master_force=1.0, energy_injected=0.0, min_passivity_margin=0.0, pc_fraction_master=0.1,
                pc_fraction_slave=0.1, energy_throughput=100.0, energy_budget=1.0, peak_stored_energy=0.5,
                slave_termination_margin=0.0, slave_termination_received=1.0, spring_sampling_energy=0.0, finite=True,
                contact_count=0, contact_onset_master=[0.0] * 8, contact_onset_drift=[0.0] * 8,
                contact_peak_force_env=[0.0] * 8, contact_peak_force_operator=[0.0] * 8, contact_onset_trend=0.0,
                contact_operator_force_trend=0.0, slave_vibration_rms=0.0, saturation_fraction_master=0.0,
                saturation_fraction_slave=0.0)
    base.update(values)
    return teleop.Summary(**{k: jnp.asarray(v, dtype if isinstance(v, float) else None) for k, v in base.items()})


@pytest.mark.parametrize("dtype", [jnp.float64, jnp.float32])
def test_verdict_rules_on_synthetic_summaries(dtype):
    eps = float(jnp.finfo(dtype).eps)
    rounding = 64 * eps * 100.0  # the tolerance of a stable run handling 100 J
    tol = max(1e-9, rounding)
    v = lambda **kw: {k: bool(x) for k, x in verdicts.verdicts(_summary(dtype, **kw)).items()}
    assert v(min_passivity_margin=-0.5 * tol)["passive"]
    assert not v(min_passivity_margin=-2.0 * tol)["passive"]
    assert v(peak_stored_energy=9.9)["stable"] and not v(peak_stored_energy=10.1)["stable"]
    assert not v(drift_rms=float("nan"))["finite"] and not v(drift_rms=float("nan"))["passive"]
    assert not v(peak_slave_force=float("inf"))["stable"]
    assert v(slave_termination_margin=-0.9e-3)["slave_termination_active"] is False
    assert v(slave_termination_margin=-1.1e-3)["slave_termination_active"] is True
    assert v(slave_termination_margin=float("nan"))["slave_termination_active"] is True


def test_float32_tolerance_scales_with_throughput_only_when_stable():
    big = dict(energy_throughput=1e6, min_passivity_margin=-1e-3)  # 64 eps32 1e6 = 7.6e-3
    stable = verdicts.verdicts(_summary(jnp.float32, **big))
    unstable = verdicts.verdicts(_summary(jnp.float32, peak_stored_energy=1e3, **big))
    assert bool(stable["passive"]) and not bool(unstable["passive"])
    np.testing.assert_allclose(float(stable["passivity_tolerance"]), 64 * np.finfo(np.float32).eps * 1e6, rtol=1e-6)
    assert float(unstable["passivity_tolerance"]) == pytest.approx(1e-9)


# ------------------------------------------------------------------ small studies that used to crash
def test_a_one_case_study_runs_and_writes_strict_json(tmp_path):
    raw = {"name": "one", "sim": {"duration": 0.5, "record_every": 10}, "defaults": copy.deepcopy(WALL_CASE)}
    result = run_study(config.parse_study(raw), tmp_path / "out", progress=lambda _: None)
    assert len(result["cases"]) == 1 and result["cases"][0]["stable"]
    text = (tmp_path / "out" / "summary.json").read_text()
    json.loads(text, parse_constant=lambda c: pytest.fail(f"non-strict JSON constant {c}"))
    assert (tmp_path / "out" / "case-case0.png").exists()


@pytest.mark.parametrize("grid", [{"compensator": ["gain", "gain"]}, {"rtt_ms": [100.0, 100.4]}])
def test_identical_cases_and_delays_on_the_same_step_run(grid):
    raw = {"name": "same", "sim": {"duration": 0.3, "record_every": 0}, "defaults": copy.deepcopy(WALL_CASE),
           "grid": grid}
    result = run_study(config.parse_study(raw), None, progress=lambda _: None)
    first, second = result["cases"]
    assert first["drift_rms"] == second["drift_rms"]


def test_zero_steps_and_int32_step_counts_are_refused():
    for sim, needle in (({"dt": 10.0, "duration": 1.0}, "rounds to 0 steps"),
                        ({"dt": 1e-3, "duration": 1e7}, "allowed range")):
        with pytest.raises(config.StudyError, match=needle):
            config.parse_study({"name": "x", "sim": sim})


# ------------------------------------------------------------------ components, directly
def test_coupled_admittance_correction_is_along_the_inverse_inertia():
    """V_pc = d_f Lambda^-1 F_s (3.21)-(3.24): with unequal masses it is parallel to Lambda^-1 F_s,
    not to F_s, and removes exactly the deficit."""
    masses = jnp.array([0.5, 2.0, 8.0])
    metric_inv = jnp.diag(1.0 / masses)
    force = jnp.array([1.0, -2.0, 0.5])
    result = passivity.pc_correction(jnp.array([-0.3]), force, metric_inv, 1e-3, True)
    direction = metric_inv @ force
    cross = result.correction / direction
    np.testing.assert_allclose(cross, cross[0], rtol=1e-12)
    assert float(cross[0]) > 0
    np.testing.assert_allclose(1e-3 * jnp.dot(result.correction, force), 0.3, rtol=1e-12)  # dissipated = -W
    np.testing.assert_allclose(result.dissipated, [0.3], rtol=1e-12)


def test_impedance_correction_opposes_the_velocity_and_dissipates_the_deficit():
    velocity = jnp.array([0.2, -0.1, 0.4])
    metric = jnp.diag(jnp.array([0.5, 2.0, 8.0]))
    result = passivity.pc_correction(jnp.array([-0.05]), velocity, metric, 1e-3, True)
    # F_m = -F_hat - F_pc: the PC force F_pc is along +Lambda V_m, so it brakes the master
    np.testing.assert_allclose(result.correction / (metric @ velocity), result.gain[0], rtol=1e-12)
    assert float(result.gain[0]) > 0
    np.testing.assert_allclose(1e-3 * jnp.dot(result.correction, velocity), 0.05, rtol=1e-12)


def test_relaxed_pc_has_the_documented_shape():
    """temperature tau: zero for W >= 0, exactly -W beyond -tau, monotone and C^1 in between."""
    tau, dt = 0.01, 1e-3
    W = jnp.linspace(-3 * tau, tau, 4001)
    gain = jax.vmap(lambda w: passivity.pc_gain(w[None], jnp.array([1.0]), dt, 0.0, tau)[0][0])(W)
    removed = np.asarray(gain) * dt  # |x|^2 = 1: the energy removed this step
    W = np.asarray(W)
    np.testing.assert_array_equal(removed[W >= 0], 0.0)
    np.testing.assert_allclose(removed[W <= -tau], -W[W <= -tau], rtol=1e-12)
    band = (W > -tau) & (W < 0)
    assert np.all(removed[band] > 0) and np.all(removed[band] < -W[band])
    assert np.all(np.diff(removed) <= 1e-15)  # non-increasing in W
    slope = np.gradient(removed, W)
    assert np.max(np.abs(np.diff(slope))) < 0.01  # no kink: C^1
    exact = np.asarray(jax.vmap(lambda w: passivity.pc_gain(w[None], jnp.array([1.0]), dt)[0][0])(jnp.asarray(W))) * dt
    np.testing.assert_allclose(exact, np.maximum(-W, 0.0), rtol=1e-12, atol=1e-18)


def _channel_params(delay=0, jitter=0, trace=(0,), loss=0.0, key=0):
    return channel.ChannelParams(
        delay_steps=jnp.array(delay, jnp.int32), jitter_steps=jnp.array(jitter, jnp.int32),
        delay_trace=jnp.asarray(trace, jnp.int32), p_good_to_bad=jnp.array(0.0), p_bad_to_good=jnp.array(1.0),
        loss_good=jnp.array(loss), loss_bad=jnp.array(loss),
        key=jax.random.key_data(jax.random.key(key)))


def test_delay_trace_switches_at_the_exact_step():
    """A trace [0, 0, 0, 5, 5, 2] (steps) changes the delay of the packet sent at step 3 and at step 5,
    not one step later; the last value holds."""
    params = _channel_params(delay=4, trace=[0, 0, 0, 5, 5, 2])
    delays = [int(channel.deterministic_delay(jnp.array(k), params, 64)) for k in range(8)]
    assert delays == [4, 4, 4, 9, 9, 6, 6, 6]
    random_path = [int(channel.packet_delay_and_loss(jnp.array(False), jnp.array(k), params, 64)[0]) for k in range(8)]
    assert random_path == delays


def test_jitter_covers_its_whole_range_uniformly():
    """U{0..J}: every value 0..J occurs, J included, with frequency 1/(J+1) (chi-square, 20000 packets)."""
    J, n = 7, 20000
    params = _channel_params(delay=3, jitter=J)
    draw = jax.jit(jax.vmap(lambda k: channel.packet_delay_and_loss(jnp.array(False), k, params, 64)[0]))
    delays = np.asarray(draw(jnp.arange(n))) - 3
    counts = np.bincount(delays, minlength=J + 1)
    assert delays.min() == 0 and delays.max() == J and len(counts) == J + 1
    expected = n / (J + 1)
    chi2 = float(((counts - expected) ** 2 / expected).sum())
    assert chi2 < 24.3  # 99.9 % quantile of chi-square with 7 degrees of freedom


def test_delayed_master_position_is_the_master_position_shifted_exactly():
    """x~_sd integrates the delayed V_m with the master's own operations: with a constant delay of d
    steps and no loss, x~_sd(k) == x_m(k - d) bit for bit."""
    case = dict(copy.deepcopy(WALL_CASE), name="shift", rtt_ms=60.0, compensator="gain")
    study = _study([case, dict(case, name="shift2", rtt_ms=0.0)], duration=1.0, record_every=1)
    _, _, traj = _traj(study)
    for i, d in enumerate((30, 0)):
        x_master, x_delayed = traj["x_master"][i][:, 0], traj["x_delayed"][i][:, 0]
        # the delayed position after step k integrates V_m of steps <= k - d: the master after step k - d - 1
        np.testing.assert_array_equal(x_delayed[d + 1:], x_master[:len(x_master) - d - 1] if d else x_master[:-1])


@pytest.mark.parametrize("phi_sq_over_threshold", [0.5, 0.999, 1.001, 2.0, 30.0])
def test_left_jacobian_inverse_on_both_sides_of_the_taylor_switch(phi_sq_over_threshold):
    """A^-1 (2.11)-(2.12) against its closed form in extended precision (numpy longdouble), at
    rtol 1e-13, just below and above the series switch of float64."""
    from tdpa_jax.core.numerics import series_threshold

    theta = np.sqrt(phi_sq_over_threshold * series_threshold(jnp.float64))
    axis = np.array([0.36, -0.48, 0.8])
    phi = theta * axis
    got = np.asarray(lie.left_jacobian_inv(jnp.asarray(phi)))
    p = phi.astype(np.longdouble)
    t = np.sqrt((p * p).sum())
    Phi = np.array([[0, -p[2], p[1]], [p[2], 0, -p[0]], [-p[1], p[0], 0]], dtype=np.longdouble)
    half = t / 2
    coefficient = (1 - half * np.cos(half) / np.sin(half)) / (t * t)
    reference = np.eye(3, dtype=np.longdouble) - Phi / 2 + coefficient * (Phi @ Phi)
    np.testing.assert_allclose(got, reference.astype(np.float64), rtol=0, atol=1e-13 * np.abs(reference).max())
    # and it is the inverse of A
    np.testing.assert_allclose(got @ np.asarray(lie.left_jacobian(jnp.asarray(phi))), np.eye(3), atol=1e-14)

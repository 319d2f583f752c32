"""Section 3.6.3 in simulation: the ch3-6dof-hug study as shipped (two Cartesian devices on SE(3), RTT 800 ms,
two wall contacts, 42 s), float64: three compiled batches (coupled, concatenated, coupled with the master
filter), about a minute on a CPU (records every 10th step)."""
import copy
import json
import tomllib
from pathlib import Path

import numpy as np
import pytest

from tdpa_jax.io import config
from tdpa_jax.kinds import device_study
from tdpa_jax import kinds

from conftest import run_cli

ROOT = Path(__file__).resolve().parents[1]
RAW = tomllib.loads((ROOT / "tdpa_jax" / "studies" / "ch3-6dof-hug.toml").read_text())
NAMES = ["no-delay", "coupled-no-compensator", "coupled-se3-compensator", "concatenated-no-compensator",
         "concatenated-se3-compensator", "coupled-se3-compensator-master-filter", "coupled-se3-compensator-thesis-pd"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    out = tmp_path_factory.mktemp("hug")
    raw = copy.deepcopy(RAW)
    raw["sim"]["record_every"] = 10  # the metrics are on the fly at 1 kHz; fewer samples to plot
    study = kinds.parse_any_study(raw)
    result, summary, records = device_study.run_device_study(study, out, progress=lambda *_: None, return_arrays=True)
    rows = {r["name"]: r for r in result["cases"]}
    return rows, summary, records, out


@pytest.mark.slow
def test_outputs_have_the_ch5_keys_and_the_comparison(runs):
    rows, _, _, out = runs
    summary = json.loads((out / "summary.json").read_text())
    assert [c["name"] for c in summary["cases"]] == NAMES
    required = {"name", "rtt_ms", "compensator", "pos_drift_final", "rot_drift_final", "pos_drift_max", "rot_drift_max",
                "peak_force_master", "peak_torque_master", "peak_force_slave", "peak_torque_slave",
                "min_passivity_margin", "passive", "thrust_feasible_fraction", "pc", "energy_pc_master", "energy_pc_slave"}
    for case in summary["cases"]:
        assert required <= set(case) and case["thrust_feasible_fraction"] is None
        assert (out / f"case-{case['name']}.png").stat().st_size > 10_000
    table = (out / "comparison.md").read_text()
    assert all(name in table for name in NAMES) and "concatenated" in table
    assert "high-frequency oscillation" in table and "coupled-se3-compensator-thesis-pd" in table.split("## The master")[1]
    assert (out / "master_spectrum.png").stat().st_size > 10_000


def test_every_case_is_passive_and_finite(runs):
    rows, summary = runs[:2]
    assert np.all(summary.finite)
    assert np.all(summary.min_passivity_margin >= -1e-9), summary.min_passivity_margin
    assert all(r["passive"] for r in rows.values())


def test_without_compensator_the_slave_barely_follows_and_the_compensator_removes_it(runs):
    rows = runs[0]
    for pc in ("coupled", "concatenated"):
        none, comp = rows[f"{pc}-no-compensator"], rows[f"{pc}-se3-compensator"]
        assert none["pos_drift_final"] > 0.02  # centimetres after the wall contact
        assert comp["pos_drift_final"] < 0.1 * none["pos_drift_final"]
        assert comp["rot_drift_final"] < 0.5 * none["rot_drift_final"]


def test_the_compensator_creates_no_force_spike_beyond_the_task_range(runs):
    """Peak slave and master forces with the compensator stay within the zero-delay task's range."""
    rows = runs[0]
    normal = rows["no-delay"]
    for name in ("coupled-se3-compensator", "concatenated-se3-compensator", "coupled-se3-compensator-master-filter"):
        assert rows[name]["peak_force_slave"] <= normal["peak_force_slave"]
        assert rows[name]["peak_force_master"] <= normal["peak_force_master"]


def test_zero_delay_keeps_the_pcs_idle(runs):
    rows = runs[0]
    assert rows["no-delay"]["pc_fraction_master"] == 0.0 and rows["no-delay"]["pc_fraction_slave"] == 0.0
    assert rows["no-delay"]["pos_drift_max"] < 1e-9


def test_the_slave_stops_at_the_wall(runs):
    _, _, rec = runs[:3]
    case = NAMES.index("no-delay")
    x_wall = rec.p_slave[case, 0, 0] + 0.1
    push = np.linalg.norm(rec.wrench_env[case][:, 3:], axis=1)
    assert push.max() > 20.0  # without delay the operator pushes hard
    assert rec.p_slave[case][:, 0].max() < x_wall + 0.02
    assert np.all(push[rec.p_slave[case][:, 0] < x_wall - 1e-6] == 0.0)


def test_master_filter_smooths_the_impedance_pc_chatter(runs):
    """The impedance PC's step-to-step force chatter on the master (the thesis's high-frequency oscillation)
    is present without the filter and strongly reduced with it, at the same drift."""
    rows = runs[0]
    plain, filtered = rows["coupled-se3-compensator"], rows["coupled-se3-compensator-master-filter"]
    assert plain["pc_onset_rate_master"] > 1.0  # the PC switches on several times a second
    assert filtered["master_wrench_rate_rms"] < 0.2 * plain["master_wrench_rate_rms"]
    assert filtered["pos_drift_final"] < 2 * plain["pos_drift_final"] + 1e-4


@pytest.mark.parametrize("changes, message", [
    ({"slave": {"inertia": [1, 1, 1, 0, 10, 10]}}, "slave.inertia"),
    ({"slave": {"K_D": [1e4, 10, 10, 150, 150, 150]}}, "slave.K_D"),
    ({"master_filter": {"enabled": True, "inertia": [0.3, 0.3, 0.3, 3.0, 3.0, -1.0]}}, "master_filter.inertia"),
    ({"pc": "cascaded"}, "pc"),
    ({"k_R": 2.0}, "k_R"),
])
def test_bad_input_is_named_before_compiling(changes, message):
    raw = copy.deepcopy(RAW)
    raw["defaults"].update(changes)
    with pytest.raises(config.StudyError, match=message):
        device_study.build(kinds.parse_any_study(raw))


# device limits low enough to clip (array leaves: no compilation of their own): the master without and
# with the filter, the slave device (the shipped 100 N / 30 N m are never reached in this study)
LIMITED = {"coupled-no-compensator": ("master", 0.3, 0.05), "coupled-se3-compensator-master-filter": ("master", 0.3, 0.05),
           "concatenated-se3-compensator": ("slave", 0.4, 0.08)}


@pytest.fixture(scope="module")
def every_step():
    """The hug study's first 5 s, recorded every step (its thesis-pd case: the PD's one-step-late twist
    feedforward, c = 1, on the coupled compensated case), three cases with low device limits (LIMITED)."""
    raw = copy.deepcopy(RAW)
    raw["sim"].update(duration=5.0, record_every=1)
    for case in raw["cases"]:
        if case["name"] in LIMITED:
            device, force, torque = LIMITED[case["name"]]
            case[device] = {**raw["defaults"].get(device, {}), **case.get(device, {}),
                            "force_limit": force, "torque_limit": torque}
    study = kinds.parse_any_study(raw)
    result, summary, records = device_study.run_device_study(study, None, progress=lambda *_: None, return_arrays=True)
    return study, result, summary, records


@pytest.mark.slow
def test_se3_network_absorbs_energy_at_every_step(every_step):
    """The independent audit of the SE(3) loop: dT sum[(-F_port) . V_m - F_s . V_sd] >= 0 at every step,
    from the applied port variables (master port: the device or the filter's proxy; slave port in D)."""
    study, _, summary, rec = every_step
    dt = study.sim.dt
    power = -(rec.wrench_port * rec.v_port_master).sum(-1) - (rec.wrench_port_slave * rec.v_ref).sum(-1)
    energy = np.cumsum(dt * np.asarray(power), axis=1)
    # each SE(3) PO lets rounding-level deficits of a quarter of 1e-9 J pass (passivity.pc_gain's
    # tolerance): 2 POs coupled, 2 x 6 concatenated
    pos = {row.name: 2 * (1 if row.pc == "coupled" else 6) for row in study.cases}
    bound = np.array([0.25e-9 * pos[c.name] + 1e-12 for c in study.cases])
    assert np.all(energy.min(axis=1) >= -bound), energy.min(axis=1)
    assert np.asarray(summary.pc_fraction_slave).max() > 0.01


def test_se3_slave_termination_audit(every_step):
    """The Cartesian device slave under the default PD (c = 0) is a passive termination (the sampled
    spring credited); with the one-step-late desired twist (c = 1) the audit flags it."""
    study, result, summary, rec = every_step
    flags = {row["name"]: row["slave_termination_active"] for row in result["cases"]}
    assert flags.pop("coupled-se3-compensator-thesis-pd") is True
    assert not any(flags.values()), flags
    # the loop's audit equals the one recomputed from the recorded variables
    dt, i = study.sim.dt, NAMES.index("coupled-se3-compensator")
    pd = study.cases[i].slave
    v = np.asarray(rec.v_ref[i])
    received = (np.asarray(rec.wrench_port_slave[i]) * v).sum(-1) * dt
    sampling = 0.5 * dt * dt * (pd.k_w * (v[:, :3] ** 2).sum(-1) + pd.k_v * (v[:, 3:] ** 2).sum(-1))
    np.testing.assert_allclose(min(np.cumsum(received + sampling).min(), 0.0),
                               summary.slave_termination_margin[i], rtol=1e-9, atol=1e-12)


def test_se3_drift_relation_in_the_device_loop(every_step):
    """g_E(k) = exp(-V~ dT) exp((V~ + V_ad) dT) g_E(k-1) wherever the admittance PC is inactive (3.36)
    with (3.39)-(3.40): the drift evolves only through what the compensator adds."""
    import jax.numpy as jnp

    from tdpa_jax.core import lie

    study, _, _, rec = every_step
    dt, case = study.sim.dt, NAMES.index("coupled-se3-compensator")
    free = np.flatnonzero(~np.asarray(rec.pc_active_slave[case]))
    assert len(free) > 1000
    for k in free[::97]:
        prev = lie.SE3(jnp.asarray(rec.drift_prev.R[case, k]), jnp.asarray(rec.drift_prev.p[case, k]))
        v_tilde, v_ad = jnp.asarray(rec.v_delayed[case, k]), jnp.asarray(rec.v_drift_comp[case, k])
        predicted = lie.compose(lie.compose(lie.se3_exp(-v_tilde * dt), lie.se3_exp((v_tilde + v_ad) * dt)), prev)
        np.testing.assert_allclose(predicted.R, rec.drift_now.R[case, k], atol=1e-12)
        np.testing.assert_allclose(predicted.p, rec.drift_now.p[case, k], atol=1e-12)


@pytest.mark.slow
def test_thesis_form_pd_shows_the_master_oscillation(runs):
    """Section 3.6.3: with the thesis's (4.16) slave PD the master PC switches on far more often and the
    master force changes faster than with the default PD, all else equal (comparison.md explains it)."""
    rows = runs[0]
    default, thesis = rows["coupled-se3-compensator"], rows["coupled-se3-compensator-thesis-pd"]
    assert thesis["pc_onset_rate_master"] > 2 * default["pc_onset_rate_master"]
    assert thesis["master_wrench_rate_rms"] > 10 * default["master_wrench_rate_rms"]


@pytest.mark.slow
def test_device_limits_are_never_exceeded_and_the_observer_counts_the_applied_wrench(every_step):
    """Issue 20 item 4 on SE(3): no device ever applies a force or torque beyond its limit (every step
    recorded), the saturation fractions say which devices clipped, and where the master's own port wrench
    was clipped the PO counted what the applied wrench did: the port's energies equal the applied
    power's integral at every step. That master then cannot always apply the PC's correction, and the
    verdict says so; with the filter (the device outside the network) and on the slave side passivity holds."""
    study, result, summary, rec = every_step
    rows = {row["name"]: row for row in result["cases"]}
    norms = lambda w, part: np.linalg.norm(np.asarray(w)[..., 3:] if part == "force" else np.asarray(w)[..., :3], axis=-1)  # noqa: E731
    for i, case in enumerate(study.cases):
        device, force, torque = LIMITED.get(case.name, (None, np.inf, np.inf))
        for side, wrench in (("master", rec.wrench_master[i]), ("slave", rec.wrench_slave[i])):
            limited = side == device
            assert norms(wrench, "force").max() <= (force if limited else np.inf) * (1 + 1e-12), (case.name, side)
            assert norms(wrench, "torque").max() <= (torque if limited else np.inf) * (1 + 1e-12), (case.name, side)
            assert (rows[case.name][f"saturation_fraction_{side}"] > 0.05) == limited, (case.name, side)
    dt, i = study.sim.dt, NAMES.index("coupled-no-compensator")
    applied = np.cumsum(dt * (np.asarray(rec.wrench_port[i]) * np.asarray(rec.v_port_master[i])).sum(-1))
    port = np.asarray(rec.energy_out_master[i]) - np.asarray(rec.energy_in_master[i]) - np.asarray(rec.energy_pc_master[i])
    np.testing.assert_allclose(port, applied, rtol=0, atol=1e-12)
    assert rows["coupled-no-compensator"]["min_passivity_margin"] < -1e-6 and not rows["coupled-no-compensator"]["passive"]
    assert rows["coupled-se3-compensator-master-filter"]["passive"] and rows["concatenated-se3-compensator"]["passive"]


@pytest.mark.slow
def test_float32_pcs_switch_where_float64_ones_do(tmp_path):
    """``run --precision float32`` of the hug study's coupled and concatenated cases without compensator
    (the whole 42 s) against float64: the PCs' switching (step fractions and peak master force within 10 %,
    onset rate within 25 %) and the margins within the PCs' floor. E_in is carried as
    hi + lo, the allowance follows this step's energies (passivity's docstring); when it followed the run's
    cumulative energies the float32 PCs acted later and in bursts once those had grown (coupled: master PC
    fraction 0.13 against 0.23; in the 7-case study onset rate 21.7 against 0.38 /s, and concatenated peak
    master force 5.2 against 2.4 N; at 12 s both versions agree)."""
    text = (ROOT / "tdpa_jax" / "studies" / "ch3-6dof-hug.toml").read_text().split("[[cases]]")[0]
    study = tmp_path / "hug-two.toml"
    study.write_text(text + '[[cases]]\nname = "coupled"\ncompensator = "none"\n\n'
                            '[[cases]]\nname = "concatenated"\npc = "concatenated"\ncompensator = "none"\n')
    rows = {}
    for precision in ("float64", "float32"):
        res = run_cli("run", study, "--precision", precision, "--no-figures", "-q", "--out", tmp_path / precision,
                      cwd=tmp_path, timeout=600)
        assert res.returncode == 0, res.stderr
        rows[precision] = json.loads((tmp_path / precision / "summary.json").read_text())["cases"]
    # (not the wrench rate RMS: a few PC onsets make most of it, and it moved by 30 % in float32 with the
    # batch's composition, 2 cases against 7)
    tolerance = {"pc_fraction_master": 0.1, "pc_fraction_slave": 0.1, "peak_force_master": 0.1,
                 "pc_onset_rate_master": 0.25}
    for r64, r32 in zip(rows["float64"], rows["float32"]):
        assert r64["pc_onset_rate_master"] > 0.1, r64  # the PCs work
        for metric, rel in tolerance.items():
            assert r32[metric] == pytest.approx(r64[metric], rel=rel), (r64["name"], metric, r32[metric], r64[metric])
        assert r32["min_passivity_margin"] >= -1e-9, r32


@pytest.mark.slow
def test_a_float32_zero_delay_run_is_exactly_transparent(tmp_path):
    """``run --precision float32`` of the hug study at zero delay, coupled and concatenated, without and with the
    SE(3) compensator (4 s): the slave reference integrates the master's own twists, so the drift g_E stays the
    identity exactly, the POs read no deficit and the PCs never act. Before ``drift.se3_drift`` took the poses'
    difference, g_D~^-1 g_D was I only to float32 rounding: 2.5e-6 m of drift in 6 s, which the compensator
    corrected as real (PCs on 9-12 % of the steps) and the concatenated PO saw across the two frames (1-5 %)."""
    text = (ROOT / "tdpa_jax" / "studies" / "ch3-6dof-hug.toml").read_text().split("[[cases]]")[0]
    study = tmp_path / "hug-zero-delay.toml"
    cases = [("coupled-se3", ""), ("coupled-none", 'compensator = "none"\n'),
             ("concatenated-se3", 'pc = "concatenated"\n'),
             ("concatenated-none", 'pc = "concatenated"\ncompensator = "none"\n')]
    study.write_text(text.replace("duration = 42.0", "duration = 4.0")
                     + "".join(f'[[cases]]\nname = "{name}"\nrtt_ms = 0.0\n{extra}\n' for name, extra in cases))
    res = run_cli("run", study, "--precision", "float32", "--no-figures", "-q", "--out", tmp_path / "out",
                  cwd=tmp_path, timeout=600)
    assert res.returncode == 0, res.stderr
    rows = json.loads((tmp_path / "out" / "summary.json").read_text())["cases"]
    assert [r["name"] for r in rows] == [name for name, _ in cases]
    for r in rows:
        assert r["pos_drift_max"] == 0.0 and r["rot_drift_max"] == 0.0, r
        assert r["pc_fraction_master"] == 0.0 and r["pc_fraction_slave"] == 0.0, r
        assert r["energy_pc_master"] == 0.0 and r["energy_pc_slave"] == 0.0, r
        assert r["min_passivity_margin"] >= -1e-9, r


def short_coupled_group():
    """(params, in_axes, loop config) of the coupled cases without and with the compensator (one group), 50 ms."""
    raw = copy.deepcopy(RAW)
    raw["sim"]["duration"] = 0.05
    raw["cases"] = raw["cases"][1:3]
    (_, params, in_axes, cfg), = device_study.build(kinds.parse_any_study(raw)).values()
    return params, in_axes, cfg


def test_the_device_loop_calls_no_lapack_factorisation():
    """The devices' implicit step solves Lambda + dT D by an elementwise Cholesky: no LAPACK call in the rollout
    (jaxlib 0.10's batched LAPACK kernels can stall a CPU batch of ~1024+ when two run at once, bench/RESULTS.md
    session 32), and its solve is jnp.linalg.solve's to rounding."""
    import jax
    import jax.numpy as jnp
    from conftest import primitive_count
    from tdpa_jax.core import lie
    from tdpa_jax.devices import cartesian
    from tdpa_jax.loops import se3_teleop

    params, in_axes, cfg = short_coupled_group()
    jaxpr = se3_teleop.batched_rollout(se3_teleop.make_device_slave, cfg._replace(record_every=0), in_axes).trace(
        params).jaxpr.jaxpr
    assert primitive_count(jaxpr, "scan") + primitive_count(jaxpr, "while") > 0  # the walk reaches the loop
    for name in ("lu", "cholesky", "triangular_solve", "qr", "eigh", "svd"):
        assert primitive_count(jaxpr, name) == 0, name
    rng = np.random.default_rng(3)
    G, D = rng.normal(size=(6, 6)), rng.normal(size=(6, 6))
    device = cartesian.CartesianDeviceParams(jnp.asarray(G @ G.T + 6 * np.eye(6)), jnp.asarray(D @ D.T))
    state = cartesian.CartesianState(lie.SE3(jnp.eye(3), jnp.zeros(3)), jnp.asarray(rng.normal(size=6)))
    wrench, dt = jnp.asarray(rng.normal(size=6)), 1e-3
    twist = cartesian.cartesian_step(state, wrench, device, dt).twist
    expected = jnp.linalg.solve(device.inertia + dt * device.damping, device.inertia @ state.twist + dt * wrench)
    np.testing.assert_allclose(twist, expected, rtol=1e-12, atol=1e-14)


@pytest.mark.slow
def test_a_device_slaves_rollout_unrolls_off_the_cpu_and_the_sams_does_not(monkeypatch):
    """Without a trajectory the device slave's rollout scan is unrolled ``unroll_off_cpu`` steps in the program's
    non-CPU branch (the CPU's keeps 1), and that branch (run here on the CPU) gives the recorded run's summaries;
    the SAM slave (an MJX step a step) declares no unroll, so its rollout stays one plain scan."""
    import jax
    from conftest import scan_unrolls_by_platform
    from tdpa_jax.loops import se3_teleop
    from tdpa_jax.slaves.sam.teleop import SamSlave

    assert se3_teleop.slave_unroll(se3_teleop.DeviceSlave) > 1 and se3_teleop.slave_unroll(SamSlave) == 1
    params, in_axes, cfg = short_coupled_group()
    sweep_cfg, recording = cfg._replace(steps=cfg.steps + 1, record_every=0), cfg._replace(steps=cfg.steps + 1, record_every=1)
    run = lambda c: se3_teleop.batched_rollout(se3_teleop.make_device_slave, c, in_axes)  # noqa: E731

    def branches_with_scans(c):  # (a library cond for Mosaic GPU kernels holds no scan)
        return {p: u for p, u in scan_unrolls_by_platform(run(c).trace(params).jaxpr.jaxpr).items() if u}

    branches = branches_with_scans(sweep_cfg)
    assert set(branches) == {("cpu",), None}
    assert (branches[("cpu",)][0], branches[None][0]) == (1, se3_teleop.slave_unroll(se3_teleop.DeviceSlave))
    assert branches[("cpu",)][1:] == branches[None][1:]
    assert branches_with_scans(recording) == {}
    expected, _ = run(recording)(params)
    monkeypatch.setattr(jax.lax, "platform_dependent", lambda *args, cpu, default: default(*args))
    unrolled, _ = run(sweep_cfg)(params)  # an odd step count: 1 + 2 x (n / 2)
    for got, want in zip(jax.tree.leaves(unrolled), jax.tree.leaves(expected)):
        np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-12, atol=1e-15)

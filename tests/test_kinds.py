"""Study kinds as plug-ins, and the engines on every kind: the registry and the layering; a sweep's
sampled values are the values in the rollout's parameters for each kind; a SAM sweep killed after a
chunk resumes to the uninterrupted table; ``check`` passes the committed SAM and 6-DoF baselines and
catches a planted regression; bad sweeps of the SE(3) kinds name the field before compiling."""
import ast
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from conftest import run_cli

from tdpa_jax.engines import check, sampling, sweep
from tdpa_jax import kinds
from tdpa_jax.loops import se3_teleop, teleop
from tdpa_jax.io.config import StudyError

ROOT = Path(__file__).resolve().parents[1]
SAM_CHECK = ROOT / "studies" / "ci-check-sam.toml"
DEVICE_CHECK = ROOT / "studies" / "ci-check-6dof.toml"


LAYERS = ("core", "io", "devices", "loops", "slaves", "kinds", "engines")  # bottom up (tdpa_jax/__init__.py)


def _imports(path: Path) -> set[str]:
    """The tdpa_jax modules a package file imports, as absolute dotted names (``tdpa_jax.core.lie``)."""
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    package = parts[:-1]  # the file's package (an __init__'s own package too)
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            base = package[:len(package) - node.level + 1] if node.level else []
            module = ".".join(base + (node.module.split(".") if node.module else []))
            names.add(module)
            names.update(f"{module}.{a.name}" for a in node.names)
        elif isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
    return {n for n in names if n.startswith("tdpa_jax.")}


def _layer(module: str) -> int:
    """The rank of a module's layer; the top-level modules (cli, __main__) sit above every layer."""
    top = module.split(".")[1]
    return LAYERS.index(top) if top in LAYERS else len(LAYERS)


def test_every_kind_is_registered_and_no_import_runs_up_a_layer():
    assert set(kinds.KINDS) == {"teleop", "cartesian-teleop", "sam-teleop", "sam-wbc"}
    for name in ("ch3-1dof-wall", "ch3-6dof-hug", "ch4-wbc", "ch5-sam-teleop"):
        study = kinds.resolve_study(name)
        assert kinds.kind_of(study).name == getattr(study, "kind", "teleop")
    files = sorted((ROOT / "tdpa_jax").rglob("*.py"))
    assert {f.relative_to(ROOT / "tdpa_jax").parts[0] for f in files if len(f.relative_to(ROOT / "tdpa_jax").parts) > 1} == set(LAYERS)
    for path in files:
        module = ".".join(path.relative_to(ROOT).with_suffix("").parts)
        if module == "tdpa_jax.__init__":
            continue
        upward = [m for m in _imports(path) if m.count(".") >= 1 and _layer(m) > _layer(module)]
        assert not upward, f"{module} imports from a layer above it: {upward}"
    for shared in ("se3_study.py", "device_study.py"):  # the shared SE(3) layer and the device kind know no SAM
        sam = [m for m in _imports(ROOT / "tdpa_jax" / "kinds" / shared) if "sam" in m]
        assert not sam, f"{shared} imports the SAM modules: {sam}"


def test_each_kind_declares_its_loops_summary():
    # every scalar field of the Summary; the per-contact arrays stay in studies (summary.json's contacts)
    from tdpa_jax.kinds.euclidean_study import CONTACT_LISTS

    assert kinds.get_kind("teleop").sweep.metrics == tuple(f for f in teleop.Summary._fields if f not in CONTACT_LISTS)
    assert kinds.get_kind("sam-teleop").sweep.metrics == se3_teleop.Summary._fields
    device = kinds.get_kind("cartesian-teleop").sweep.metrics
    assert set(se3_teleop.Summary._fields) - set(device) == {"slave_feasible_fraction"}
    for kind in kinds.KINDS.values():  # a results table holds every swept field and every metric: no name twice
        columns = list(kind.sweep.metrics) + list(kind.sweep.verdicts()[1])
        assert not set(columns) & set(kind.case_fields()), kind.name


def _runner(path: Path):
    return sweep.ChunkRunner(sampling.load_sweep(str(path)))


@pytest.mark.parametrize("path", [DEVICE_CHECK, SAM_CHECK], ids=["cartesian-teleop", "sam-teleop"])
def test_sampled_values_are_the_values_in_the_rollout_parameters(path):
    runner = _runner(path)
    ids = np.arange(6)
    params, values = runner.params(ids)
    dt = runner.sweep.sim.dt
    se3 = values.get("compensator", np.full(len(ids), "se3")) == "se3"
    np.testing.assert_array_equal(np.asarray(params.k_rot), np.where(se3, values["k_R"], 0.0))
    np.testing.assert_allclose(np.asarray(params.K_trans), np.where(se3, values["K_T"], 0.0)[:, None, None] * np.eye(3))
    np.testing.assert_array_equal(np.asarray(params.forward.delay_steps), np.round(values["rtt_ms"] / 2e3 / dt))
    np.testing.assert_array_equal(np.asarray(params.backward.delay_steps), np.round(values["rtt_ms"] / 2e3 / dt))
    np.testing.assert_array_equal(np.asarray(params.forward.jitter_steps), np.round(values["channel.forward.jitter_ms"] / 1e3 / dt))
    np.testing.assert_array_equal(np.asarray(params.forward.loss_good), values["channel.forward.loss"])
    np.testing.assert_array_equal(np.asarray(params.backward.loss_good), values["channel.backward.loss"])
    if "channel.forward.loss_model" in values:
        gilbert = values["channel.forward.loss_model"] == "gilbert_elliott"
        np.testing.assert_array_equal(np.asarray(params.forward.p_good_to_bad),
                                      np.where(gilbert, values["channel.forward.p_good_to_bad"], 0.0))
        np.testing.assert_array_equal(np.asarray(params.forward.loss_bad), np.where(gilbert, 1.0, values["channel.forward.loss"]))
    if "slave.k_v" in values:
        np.testing.assert_array_equal(np.asarray(params.slave_pd.k_v), values["slave.k_v"])
    if "slave.mass_scale" in values:  # the MuJoCo plant's bodies (platform, links 1-7; the controller keeps its model)
        bodies = np.asarray(params.slave.physics.mass_scale)[:, 1:9]
        np.testing.assert_allclose(bodies, values["slave.mass_scale"][:, None] * np.ones_like(bodies), rtol=1e-7)
        np.testing.assert_array_equal(np.asarray(params.slave.plant.mass_scale), 1.0)
    again, _ = runner.params(ids[3:5])  # a scenario's parameters depend on (seed, id) alone
    np.testing.assert_array_equal(np.asarray(again.forward.key), np.asarray(params.forward.key)[3:5])


def _edit_sam(tmp_path, old: str, new: str) -> Path:
    text = SAM_CHECK.read_text()
    assert old in text
    path = tmp_path / "edited.toml"
    path.write_text(text.replace(old, new))
    return path


@pytest.mark.parametrize("old,new,needle", [
    ('"slave.mass_scale" =', '"slave.mass_scal" =', "unknown parameter 'slave.mass_scal' for a 'sam-teleop' study (closest: slave.mass_scale"),
    ('k_R = { dist = "log_uniform", low = 1e-2, high = 1.0 }', 'k_R = { dist = "log_uniform", low = 1e-2, high = 2.5 }', "k_R"),
    ('"slave.mass_scale" = { dist = "uniform", low = 0.8, high = 1.2 }', 'pc = { grid = ["coupled", "concatenated"] }', "params.pc: cannot be swept"),
    ('"slave.mass_scale" = { dist = "uniform", low = 0.8, high = 1.2 }', '"master_filter.enabled" = { dist = "choice", values = [true, false] }', "master_filter.enabled"),
    ('"slave.mass_scale" = { dist = "uniform", low = 0.8, high = 1.2 }', '"slave.mass_scale" = { dist = "uniform", low = -0.5, high = 1.2 }', "mass_scale"),
    ('high = 80.0', 'high = 200.0', "max_delay_ms"),
    ('compensator = "se3"', 'compensator = "none"', "ignores k_R"),
])
def test_bad_sam_sweeps_name_the_field(tmp_path, old, new, needle):
    with pytest.raises(StudyError) as err:
        sampling.load_sweep(str(_edit_sam(tmp_path, old, new)))
    assert needle in str(err.value)


@pytest.mark.slow
def test_bad_kind_and_unswept_kind_exit_2_naming_the_field(tmp_path):
    (tmp_path / "study.toml").write_text('name = "x"\nkind = "quadrotor"\n')
    (tmp_path / "s.toml").write_text('name = "s"\nbase = "study.toml"\nscenarios = 4\n')
    res = run_cli("sweep", "s.toml", "--out", "o", cwd=tmp_path)
    assert res.returncode == 2 and "field 'kind': 'quadrotor' is not a study kind" in res.stderr
    (tmp_path / "w.toml").write_text('name = "w"\nbase = "ch4-wbc"\nscenarios = 4\n[params]\nK_Pb = { dist = "uniform", low = -1.0, high = 1.0 }\n')
    res = run_cli("check", "w.toml", "--baseline", "b.json", cwd=tmp_path)
    assert res.returncode == 2 and "K_Pb" in res.stderr and "positive semi-definite" in res.stderr
    assert not (tmp_path / "o").exists() and not (tmp_path / "b.json").exists()


@pytest.fixture(scope="module")
def wbc_runner():
    """The compiled chunk program of the quick whole-body control sweep (4 scenarios x 20 steps)."""
    return sweep.ChunkRunner(sampling.load_sweep("mc-sam-wbc", quick=True))


@pytest.mark.slow
def test_wbc_sweep_samples_into_the_controller_and_plant_and_checks_against_a_baseline(wbc_runner, tmp_path):
    spec = wbc_runner.sweep
    params, values = wbc_runner.params(np.arange(4))
    gains = params.gains
    np.testing.assert_array_equal(np.asarray(gains.null_space_projection), values["projection"] == "nullspace")
    np.testing.assert_array_equal(np.asarray(gains.coriolis_decoupling), values["tau_mu"])
    for name in ("K_Pb", "K_Db"):
        np.testing.assert_allclose(np.asarray(getattr(gains, name)), values[name][:, None, None] * np.eye(6), rtol=1e-7)
    for name in ("K_m", "K_d10", "k_v", "k_w"):
        np.testing.assert_allclose(np.asarray(getattr(gains, name)), values[name], rtol=1e-7)
    mass_scale = np.asarray(params.physics.mass_scale)[:, 1:9]  # (scenario, body): the MuJoCo plant's platform and links
    np.testing.assert_allclose(mass_scale, values["mass_scale"][:, None] * np.ones_like(mass_scale), rtol=1e-7)
    assert len(set(values["projection"])) == 2 and len(set(values["tau_mu"])) == 2  # both structures in one program

    summary = sweep.run_sweep(spec, tmp_path / "s", progress=False, runner=wbc_runner)
    df = pd.read_parquet(tmp_path / "s" / "results.parquet")
    np.testing.assert_array_equal(df["tau_mu"].to_numpy(), values["tau_mu"])  # the case field, not a metric
    assert summary["kind"] == "sam-wbc" and "min_passivity_margin" not in summary
    for verdict in ("finite", "thrust_feasible", "within_torque_limits"):
        assert summary[f"fraction_{verdict}"] == float(df[verdict].mean())
    assert (df["max_position_error"] > 0).all() and (df["mean_tau_x"] > 0).all() and (df["max_thrust"] > 0).all()
    assert df["thrust_feasible"].equals((df["thrust_feasible_fraction"] >= 1.0) & df["finite"])
    assert df["within_torque_limits"].equals((df["peak_torque_ratio"] <= 1.0) & df["finite"])
    figures = {p.name for p in (tmp_path / "s").glob("*.png")}
    assert figures == {"tracking_map.png", "thrust_feasibility_map.png"}

    baseline = tmp_path / "baseline.json"
    assert check.run_check(spec, baseline, update=True, out=lambda _: None, runner=wbc_runner) == 0
    lines = []
    assert check.run_check(spec, baseline, out=lines.append, runner=wbc_runner) == 0, "\n".join(lines)
    planted = json.loads(baseline.read_text())
    worst = int(np.argmax(planted["metrics"]["max_position_error"]))
    planted["metrics"]["max_position_error"][worst] *= 0.9  # "now" tracks 11 % worse in that scenario
    (tmp_path / "planted.json").write_text(json.dumps(planted))
    lines = []
    assert check.run_check(spec, tmp_path / "planted.json", out=lines.append, runner=wbc_runner) == 1
    row = next(line for line in "\n".join(lines).splitlines() if line.startswith("max_position_error"))
    assert "REGRESSION" in row and f" {worst} " in row


@pytest.fixture(scope="module")
def sam_runner():
    """One compiled chunk program of the SAM check set, shared by the sweep and check tests below."""
    return _runner(SAM_CHECK)


@pytest.mark.slow
@pytest.mark.parametrize("runner", ["sam_runner", "wbc_runner"])
def test_a_sam_sweeps_cpu_calls_stay_below_lapacks_fan_out(runner, request):
    """The SAM rollouts factorise with LAPACK on a CPU: the kind's CPU call size must stay below the batch at which
    jaxlib 0.10 fans one of those kernels out over its pool (two at once stalled a 512- and a 2048-scenario chunk of
    mc-sam-teleop for ever, bench/RESULTS.md session 32)."""
    runner = request.getfixturevalue(runner)
    call = runner.sweep.study_kind().cpu_lapack_call
    fanout = sweep.lapack_fanout_batch(runner.jaxpr(np.arange(2)).jaxpr, traced_batch=2)
    assert fanout is not None and call < fanout
    large = sweep.ChunkRunner(runner.sweep.model_copy(update={"scenarios": 300, "chunk_size": 300}))
    expected = call if sweep.fanning_lapack(large.devices) else 300  # a CPU with jaxlib 0.10: calls of `call`
    assert (large.call_size, large.padded) == (expected, -(-300 // expected) * expected)


class _Killed(Exception):
    pass


@pytest.mark.slow
def test_sam_sweep_killed_after_a_chunk_resumes_to_the_same_table(sam_runner, tmp_path):
    spec = sam_runner.sweep
    reference = sweep.run_sweep(spec, tmp_path / "ref", progress=False, runner=sam_runner)
    assert reference["kind"] == "sam-teleop" and reference["scenarios"] == 4
    assert "fraction_thrust_feasible" in reference and (tmp_path / "ref" / "thrust_feasibility_map.png").exists()
    collect = sam_runner.collect
    calls = []

    def dies_on_the_second_chunk(pending):
        calls.append(1)
        if len(calls) == 2:
            raise _Killed
        return collect(pending)

    sam_runner.collect = dies_on_the_second_chunk
    try:
        with pytest.raises(_Killed):
            sweep.run_sweep(spec, tmp_path / "killed", progress=False, runner=sam_runner)
    finally:
        sam_runner.collect = collect
    assert [p.name for p in (tmp_path / "killed" / "chunks").glob("*.parquet")] == ["chunk-00000.parquet"]
    assert not (tmp_path / "killed" / "results.parquet").exists()
    sweep.run_sweep(spec, tmp_path / "killed", progress=False, runner=sam_runner)
    ref = pd.read_parquet(tmp_path / "ref" / "results.parquet")
    pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "killed" / "results.parquet"), ref)
    # the set exercises the loop: the slave pushes everywhere, and a PC made the reference drift somewhere (where
    # none acts the slave reference integrates the delayed master's twists, and g_E stays the identity exactly)
    assert ref["peak_force_slave"].min() > 0 and ref["pos_drift_max"].max() > 1e-6
    assert reference["fraction_thrust_feasible"] == float((ref["slave_feasible_fraction"] == 1.0).mean())
    assert ref["passive"].all() and ref["finite"].all()


def test_sam_check_passes_the_committed_baseline_and_catches_a_planted_regression(sam_runner, tmp_path):
    baseline = ROOT / "studies" / "ci-baseline-sam.json"
    lines = []
    assert check.run_check(sam_runner.sweep, baseline, out=lines.append, runner=sam_runner) == 0, "\n".join(lines)
    planted = json.loads(baseline.read_text())
    planted["metrics"]["peak_force_slave"][2] *= 0.9  # "now" has an 11 % higher slave force in scenario 2
    (tmp_path / "planted.json").write_text(json.dumps(planted))
    lines = []
    assert check.run_check(sam_runner.sweep, tmp_path / "planted.json", out=lines.append, runner=sam_runner) == 1
    row = next(line for line in "\n".join(lines).splitlines() if line.startswith("peak_force_slave"))
    assert "REGRESSION" in row and " 2 " in row


@pytest.mark.slow
def test_device_check_passes_the_committed_baseline():
    res = run_cli("check", DEVICE_CHECK, "--baseline", ROOT / "studies" / "ci-baseline-6dof.json", cwd=ROOT)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "all metrics within tolerance" in res.stdout and "pos_drift_final" in res.stdout


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


TWO_PROCESS_SWEEP = """
name = "two-process"
base = "ch3-1dof-wall"
scenarios = 40
seed = 5
chunk_size = 8
[sim]
duration = 0.5
max_delay_ms = 320
[params]
rtt_ms = { dist = "uniform", low = 0.0, high = 600.0 }
"channel.forward.loss" = { dist = "uniform", low = 0.0, high = 0.3 }
compensator = { dist = "choice", values = ["none", "accumulator", "gain"] }
"""


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["teleop", "cartesian-teleop"])
def test_two_processes_through_the_cli_write_the_one_process_table(tmp_path, kind):
    """Two local processes (coordinator on 127.0.0.1), each running its share of the chunks into one
    directory: the merged table equals a one-process run's bit for bit. The Euclidean sweep is launched
    with the environment variables of the README, the device sweep with the CLI's options."""
    if kind == "teleop":
        (tmp_path / "s.toml").write_text(TWO_PROCESS_SWEEP)
        config = tmp_path / "s.toml"
    else:
        config = DEVICE_CHECK
    address = f"127.0.0.1:{_free_port()}"
    procs = []
    for i in range(2):
        if kind == "teleop":
            env = {"JAX_COORDINATOR_ADDRESS": address, "JAX_NUM_PROCESSES": "2", "JAX_PROCESS_ID": str(i)}
            args = ("sweep", config, "--out", "two", "--distributed", "--no-progress")
        else:
            env = {}
            args = ("sweep", config, "--out", "two", "--distributed", "--coordinator-address", address,
                    "--num-processes", "2", "--process-id", str(i), "--no-progress")
        procs.append(run_cli(*args, cwd=tmp_path, env_extra=env, popen=True))
    outputs = [p.communicate(timeout=900) for p in procs]
    for p, (out, err) in zip(procs, outputs):
        assert p.returncode == 0, out + err
    assert "process 1 of 2" in outputs[1][0] and "results in" in outputs[0][0]
    res = run_cli("sweep", config, "--out", "one", "--no-progress", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    two, one = (pd.read_parquet(tmp_path / d / "results.parquet") for d in ("two", "one"))
    pd.testing.assert_frame_equal(two, one)


def test_distributed_options_are_checked_before_anything_runs(tmp_path):
    (tmp_path / "s.toml").write_text(TWO_PROCESS_SWEEP)
    res = run_cli("sweep", "s.toml", "--out", "o", "--distributed", "--num-processes", "2", "--process-id", "2",
                  "--coordinator-address", "127.0.0.1:1", cwd=tmp_path)
    assert res.returncode == 2 and "allowed range 0 <= process id < number of processes" in res.stderr
    res = run_cli("sweep", "s.toml", "--out", "o", "--distributed", "--num-processes", "2", cwd=tmp_path)
    assert res.returncode == 2 and "--coordinator-address, --process-id: needed" in res.stderr
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("path,extra", [
    (DEVICE_CHECK, {"twist_feedforward": '{ dist = "uniform", low = 0.0, high = 1.0 }',
                    '"operator.k_v"': '{ dist = "uniform", low = 100.0, high = 400.0 }',
                    '"wall.stiffness"': '{ grid = [1000.0, 5000.0] }', "loss": '{ dist = "uniform", low = 0.0, high = 0.2 }'}),
    (SAM_CHECK, {'"slave.k_v"': '{ dist = "uniform", low = 300.0, high = 600.0 }', '"slave.K_m"': "0.1",
                 '"channel.backward.loss_model"': '{ dist = "choice", values = ["bernoulli", "gilbert_elliott"] }',
                 "compensator": '{ dist = "choice", values = ["none", "se3"] }'}),
], ids=["cartesian-teleop", "sam-teleop"])
def test_vectorised_chunk_parameters_equal_the_case_by_case_ones(tmp_path, monkeypatch, path, extra):
    """The fast path (base parameters broadcast, swept leaves set as columns) builds exactly what
    validating every scenario's case and converting it one by one builds."""
    import jax

    from tdpa_jax.kinds import scenario

    text = path.read_text().replace("[params]\n", "[params]\n" + "".join(f"{k} = {v}\n" for k, v in extra.items()))
    (tmp_path / "s.toml").write_text(text)
    spec = sampling.load_sweep(str(tmp_path / "s.toml"))
    study = sampling.sweep_study(spec)
    fast, slow = (spec.study_kind().sweep.program(spec, study, vectorise=v) for v in (True, False))
    values, keys = sampling.sample(spec, np.arange(7))
    b = slow.params(values, keys)

    def no_cases(*args):
        raise AssertionError("the vectorised path built the scenarios' cases")

    monkeypatch.setattr(scenario, "scenario_cases", no_cases)
    a = fast.params(values, keys)
    for (where, x), y in zip(jax.tree_util.tree_leaves_with_path(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=jax.tree_util.keystr(where))


@pytest.mark.slow
def test_tune_6dof_hug_quick_lowers_its_training_objective_and_reports_the_holdout(tmp_path):
    res = run_cli("tune", "tune-6dof-hug", "--quick", "--out", "t", "--no-progress", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    summary = json.loads((tmp_path / "t" / "summary.json").read_text())
    ev = summary["evaluation"]
    assert ev["tuned_train"]["objective"] < ev["initial_train"]["objective"]  # exact law, the training windows
    assert summary["initial_gains"] == {"k_R": 0.02, "K_T": 0.02}
    assert all(0.0 < g < 2.0 for g in summary["tuned_gains"].values())  # (3.49) at every iterate, so at the last
    for label in ("initial_holdout", "tuned_holdout"):
        assert np.isfinite(ev[label]["objective"]) and ev[label]["min_passivity_margin"] >= -1e-9
    assert "held-out objective" in res.stdout
    assert {p.name for p in (tmp_path / "t").iterdir()} >= {"summary.json", "history.csv", "tuning.png",
                                                              "before_after.png", "checkpoint.npz"}


@pytest.mark.parametrize("edit,needle", [
    (("K_T = 0.02\n\n[objective]", "K_T = 0.02\nK = 0.1\n\n[objective]"), "field 'tune.K': not a tunable parameter of 'cartesian-teleop'"),
    (("k_R = 0.02\n", "k_R = 2.5\n"), "field 'tune.k_R': start value 2.5 must be in (0, 2)"),
    (("K_T = 0.02\n\n", 'K_T = 0.02\n"slave.k_v" = -1.0\n\n'), "field 'tune.slave.k_v': start value -1.0 must be > 0"),
    (('name = "adam"', 'name = "adam"\ntemperature = 0.1'), "no smooth PC relaxation"),
    (('base = "ch3-6dof-hug"\nscenarios = 32\nseed = 1', 'base = "ch3-1dof-wall"\nscenarios = 32\nseed = 1'), "defaults: field 'compensator'"),
])
def test_bad_se3_tune_configs_name_the_field(tmp_path, edit, needle):
    from tdpa_jax.engines import tune

    text = (ROOT / "tdpa_jax" / "studies" / "tune" / "tune-6dof-hug.toml").read_text()
    assert edit[0] in text
    (tmp_path / "t.toml").write_text(text.replace(*edit))
    with pytest.raises(StudyError) as err:
        tune.load_tune(str(tmp_path / "t.toml"))
    assert needle in str(err.value)


def test_a_kind_without_tunable_gains_is_refused_by_tune(tmp_path):
    (tmp_path / "t.toml").write_text('name = "t"\n[train]\nbase = "ch4-wbc"\nscenarios = 2\n[holdout]\nbase = "ch4-wbc"\n'
                                     'scenarios = 2\n[tune]\nK_m = 0.2\n')
    res = run_cli("tune", "t.toml", "--out", "o", cwd=tmp_path)
    assert res.returncode == 2 and "field 'base': 'sam-wbc' studies have no tunable gains" in res.stderr, res.stderr
    assert not (tmp_path / "o").exists()


def test_tune_train_and_holdout_of_different_kinds_are_refused(tmp_path):
    from tdpa_jax.engines import tune

    text = (ROOT / "tdpa_jax" / "studies" / "tune" / "tune-6dof-hug.toml").read_text()
    train, holdout = text.split("[holdout]")
    holdout = holdout.replace('base = "ch3-6dof-hug"', 'base = "ch3-1dof-wall"').replace('"se3"', '"gain"')
    (tmp_path / "t.toml").write_text(train + "[holdout]" + holdout)
    with pytest.raises(StudyError, match="field 'holdout.base': a 'teleop' study, train's is a 'cartesian-teleop' study"):
        tune.load_tune(str(tmp_path / "t.toml"))


@pytest.mark.slow
def test_se3_force_rate_term_is_the_smooth_peak_of_the_recorded_force_rate():
    """The SE(3) tuning objective's terms against the same quantities computed from the recorded
    trajectory of the exact rollout (every step recorded)."""
    import jax

    from tdpa_jax.loops import se3_teleop
    from tdpa_jax.kinds import se3_common
    from tdpa_jax.engines.tune import ObjectiveSpec

    spec = sampling.load_sweep(str(DEVICE_CHECK))
    spec = spec.model_copy(update={"sim": spec.sim.model_copy(update={"duration": 0.6})})
    program = spec.study_kind().sweep.program(spec, sampling.sweep_study(spec))
    values, keys = sampling.sample(spec, np.arange(1))
    params = jax.tree.map(lambda x: np.asarray(x)[0], program.params(values, keys))
    config = program.loop.config._replace(record_every=1)
    weights = ObjectiveSpec(rot_drift_rms=10.0, rot_drift_final=10.0, force_rate=1e-3)
    slave = program.loop.make_slave(params)
    _, terms = jax.jit(lambda p: se3_common.loop_objective(slave, config, p, weights))(params)
    traj = jax.jit(lambda p: se3_teleop.rollout(slave, config, p)[2])(params)
    force = np.asarray(traj.wrench_slave)[:, 3:]
    rate = np.diff(np.vstack([np.zeros(3), force]), axis=0) / config.dt
    p = weights.peak_power
    expected_rate = np.mean(np.sum(rate ** 2, axis=-1) ** (p / 2)) ** (1 / p)
    assert expected_rate > 1.0  # the window has contact and motion
    np.testing.assert_allclose(float(terms["force_rate"]), expected_rate, rtol=1e-6)
    np.testing.assert_allclose(float(terms["drift_rms"]), np.sqrt(np.mean(np.asarray(traj.pos_drift) ** 2)), rtol=1e-6)
    np.testing.assert_allclose(float(terms["rot_drift_rms"]), np.sqrt(np.mean(np.asarray(traj.rot_drift) ** 2)), rtol=1e-6)
    np.testing.assert_allclose(float(terms["drift_final"]), float(np.asarray(traj.pos_drift)[-1]), rtol=1e-6)


def test_a_gain_swept_with_the_compensator_is_validated_with_the_compensator_on(tmp_path):
    """k_R's support is checked against (3.49) even where the base case has no compensator (the gain
    acts in the scenarios that draw compensator = "se3")."""
    text = SAM_CHECK.read_text().replace('compensator = "se3"', 'compensator = "none"')
    text = text.replace('k_R = { dist = "log_uniform", low = 1e-2, high = 1.0 }',
                        'k_R = { dist = "log_uniform", low = 1e-2, high = 2.5 }\n'
                        'compensator = { dist = "choice", values = ["none", "se3"] }')
    (tmp_path / "s.toml").write_text(text)
    with pytest.raises(StudyError, match=r"params.k_R = 2.5.*k_R.*\(0, 2\)"):
        sampling.load_sweep(str(tmp_path / "s.toml"))


@pytest.mark.parametrize("path", [DEVICE_CHECK, SAM_CHECK], ids=["cartesian-teleop", "sam-teleop"])
def test_tuned_gains_land_in_every_parameter_they_stand_for(path):
    import jax

    from tdpa_jax.kinds import se3_common

    spec = sampling.load_sweep(str(path))
    kind = spec.study_kind()
    program = kind.sweep.program(spec, sampling.sweep_study(spec))
    params = jax.tree.map(lambda x: np.asarray(x)[0], program.params(*sampling.sample(spec, np.arange(1))))
    gains = {name: 0.3 + 0.1 * i for i, name in enumerate(kind.tune.tunables)}
    leaf_fields = {**se3_common.LEAF_FIELDS, **(kinds.cartesian_teleop.SLAVE_LEAF_FIELDS if kind.name == "cartesian-teleop"
                                                else kinds.sam_teleop.SLAVE_LEAF_FIELDS)}
    tuned = se3_common.with_gains(params, gains, leaf_fields)
    assert float(tuned.k_rot) == gains["k_R"]
    np.testing.assert_array_equal(np.asarray(tuned.K_trans), gains["K_T"] * np.eye(3))
    np.testing.assert_array_equal(np.asarray(tuned.slave_pd.k_v), gains["slave.k_v"])
    np.testing.assert_array_equal(np.asarray(tuned.slave_pd.k_w), gains["slave.k_w"])
    if kind.name == "sam-teleop":  # the whole-body controller's stiffness is the PD's, and the null-space gains
        np.testing.assert_array_equal(np.asarray(tuned.slave.wbc.k_v), gains["slave.k_v"])
        np.testing.assert_array_equal(np.asarray(tuned.slave.wbc.k_w), gains["slave.k_w"])
        np.testing.assert_array_equal(np.asarray(tuned.slave.wbc.K_m), gains["slave.K_m"])
        np.testing.assert_array_equal(np.asarray(tuned.slave.wbc.K_d10), gains["slave.K_d10"])

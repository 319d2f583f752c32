"""Gradient-based tuning (tune.py): exact-law gradients match central differences, a small run lowers the
objective and beats the start on held-out scenarios, a killed run resumes to the same result, gains
stay in (3.49) / positive, bad input is named, and the CLI runs. One shared Problem (8 + 8 scenarios)."""
import copy
import json
import tomllib
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import run_cli, scan_unrolls, scans
from tdpa_jax.io import config
from tdpa_jax.engines import tune

ROOT = Path(__file__).resolve().parents[1]
RAW = tomllib.loads((ROOT / "tdpa_jax" / "studies" / "tune" / "tune-1dof-wall.toml").read_text())


def small(train_s=1.0, holdout_s=4.0, scenarios=8, steps=12):
    raw = copy.deepcopy(RAW)
    raw["train"].update(scenarios=scenarios)
    raw["train"]["sim"]["duration"] = train_s
    raw["holdout"].update(scenarios=scenarios)
    raw["holdout"]["sim"]["duration"] = holdout_s
    raw["optimizer"].update(steps=steps, checkpoint_every=2, training_seeds=1)
    return raw


@pytest.fixture(scope="module")
def problem():
    spec, train, holdout = tune.parse_tune(small(), ROOT)
    return spec, train, holdout, tune.Problem(spec, train, holdout)


@pytest.fixture(scope="module")
def uninterrupted(problem, tmp_path_factory):
    spec, train, holdout, prob = problem
    out = tmp_path_factory.mktemp("tune")
    return tune.run_tune(spec, train, holdout, out, progress=False, problem=prob), out


@pytest.mark.slow
def test_exact_law_gradient_matches_central_differences(problem):
    *_, prob = problem
    theta = {"K": jnp.asarray(tune.to_unconstrained({"K": 0.0025})["K"])}
    # the true gradient of the batch mean (the training step clips per scenario, robust_clip)
    loss, grad = jax.jit(jax.value_and_grad(lambda th: prob.evaluate_train(th)[0]))(theta)
    h = 1e-7  # h = 1e-5 already straddles a PC switching event in one of the 8 scenarios (0.46 % off)
    plus = float(prob.evaluate_train({"K": theta["K"] + h})[0])
    minus = float(prob.evaluate_train({"K": theta["K"] - h})[0])
    assert np.isfinite(float(loss)) and abs(float(grad["K"])) > 0
    np.testing.assert_allclose(float(grad["K"]), (plus - minus) / (2 * h), rtol=1e-4)


@pytest.mark.slow
def test_forward_and_reverse_mode_give_the_same_gradient(problem):
    *_, prob = problem
    theta = {"K": jnp.asarray(tune.to_unconstrained({"K": 0.0025})["K"])}
    (J_fwd, _), g_fwd = jax.jit(tune.gradient_fn(prob.evaluate_train, "forward", 1))(theta)
    (J_rev, _), g_rev = jax.jit(tune.gradient_fn(prob.evaluate_train, "reverse", 1))(theta)
    assert float(J_fwd) == pytest.approx(float(J_rev), rel=1e-12)
    assert abs(float(g_rev["K"])) > 0
    np.testing.assert_allclose(float(g_fwd["K"]), float(g_rev["K"]), rtol=1e-8)


@pytest.mark.slow
def test_a_tuning_in_groups_gives_the_one_batchs_values_and_gradient(problem):
    """Where a CPU's LAPACK kernels could stall (jaxlib 0.10, a kind with ``cpu_lapack_call``: the SAM's), a tuning
    maps its scenarios in groups below their fan-out (``tune.in_groups``, lax.map): per scenario, on average and in
    the gradient the one batch's numbers (8 scenarios in groups of 3: two groups and a remainder of 2)."""
    spec, train, holdout, prob = problem
    assert prob.groups == (None, None)  # the 1-DoF rollout calls no LAPACK: one batch
    grouped = tune.Problem(spec, train, holdout, group=3)
    assert grouped.groups == (3, 3)
    theta = tune.to_unconstrained({"K": 0.0025})
    for one, groups in [(prob.value_and_grad(theta), grouped.value_and_grad(theta)),
                        (prob.evaluate_holdout(theta), grouped.evaluate_holdout(theta))]:
        leaves, grouped_leaves = jax.tree.leaves(one), jax.tree.leaves(groups)
        assert len(leaves) == len(grouped_leaves) and any(np.size(x) == 8 for x in leaves)
        for a, b in zip(leaves, grouped_leaves):
            np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-12, atol=1e-300)

    def mapped(p):  # the (groups, scenarios a group) of the scans over scenario groups in p's gradient program
        jaxpr = jax.make_jaxpr(p._value_and_grad)(tune._strongly_typed(theta), p.train_params).jaxpr
        return {eqn.invars[eqn.params["num_consts"] + eqn.params["num_carry"]].aval.shape[:2] for eqn in scans(jaxpr)
                if len(eqn.invars) > eqn.params["num_consts"] + eqn.params["num_carry"]}
    assert (2, 3) in mapped(grouped) and (2, 3) not in mapped(prob)  # two whole groups of 3 by a scan


@pytest.mark.slow
def test_tuning_lowers_the_objective_and_beats_the_start_on_held_out_scenarios(uninterrupted):
    result, out = uninterrupted
    assert result["training_loss_last"] < result["training_loss_first"]
    ev = result["evaluation"]
    assert ev["tuned_train"]["objective"] < ev["initial_train"]["objective"]
    assert result["tuned_beats_initial_on_holdout"]
    assert ev["tuned_holdout"]["objective"] < ev["initial_holdout"]["objective"]
    for name in ("summary.json", "history.csv", "tuning.png", "before_after.png", "checkpoint.npz"):
        assert (out / name).stat().st_size > 0
    assert json.loads((out / "summary.json").read_text())["tuned_gains"] == result["tuned_gains"]
    assert result["gradient_mode"] == "forward"  # auto, one gain
    assert result["timing"]["iterations_timed"] == result["iterations"] and result["timing"]["evaluation_s"] > 0
    from tdpa_jax.engines.replot import replot

    redrawn = replot(out, "png", out / "redrawn")  # from history.csv, summary.json, before_after.npz, holdout.csv
    assert sorted(p.name for p in redrawn) == ["before_after.png", "holdout_before_after.png", "tuning.png"]
    assert all(p.read_bytes() == (out / p.name).read_bytes() for p in redrawn)
    # the held-out distribution behind holdout_before_after.png: one row a scenario, its means the evaluation's
    import pandas as pd

    holdout = pd.read_csv(out / tune.HOLDOUT)
    assert len(holdout) == result["config"]["holdout"]["scenarios"]
    for label in ("initial", "tuned"):
        for term, value in ev[f"{label}_holdout"].items():
            np.testing.assert_allclose(holdout[f"{label}_{term}"].mean(), value, rtol=1e-9, err_msg=term)
    assert {"git_commit", "devices", "versions"} <= set(result) and result["config"]["tune"]["name"] == result["name"]


def test_killed_run_resumes_to_the_same_result(problem, uninterrupted, tmp_path):
    spec, train, holdout, prob = problem
    stopped = tune.run_tune(spec, train, holdout, tmp_path, progress=False, problem=prob, stop_after=5)
    assert stopped == {"stopped_at": 5}  # checkpoints every 2: the run resumes from iteration 4
    resumed = tune.run_tune(spec, train, holdout, tmp_path, progress=False, problem=prob)
    assert resumed["tuned_gains"] == uninterrupted[0]["tuned_gains"]
    assert resumed["evaluation"] == uninterrupted[0]["evaluation"]
    assert (tmp_path / "history.csv").read_bytes() == (uninterrupted[1] / "history.csv").read_bytes()


def test_a_checkpoint_of_another_config_is_refused(problem, uninterrupted):
    spec, train, holdout, prob = problem
    other = spec.model_copy(update={"tune": {"K": 0.01}})
    with pytest.raises(config.StudyError, match="different tuning config"):
        tune.run_tune(other, train, holdout, uninterrupted[1], progress=False, problem=prob)


def test_constrained_gains_never_leave_3_49():
    for t in (-1e6, -40.0, -1.0, 0.0, 1.0, 40.0, 1e6):
        g = tune.constrain({"K": jnp.asarray(t), "slave_kp": jnp.asarray(t)})
        assert 0.0 < float(g["K"]) < 2.0 and float(g["slave_kp"]) > 0.0
    back = tune.constrain({k: jnp.asarray(v) for k, v in tune.to_unconstrained({"K": 0.3, "slave_kd": 0.25}).items()})
    np.testing.assert_allclose([float(back["K"]), float(back["slave_kd"])], [0.3, 0.25], rtol=1e-12)


def test_history_stays_in_range(uninterrupted):
    result, out = uninterrupted
    ks = np.loadtxt(out / "history.csv", delimiter=",", skiprows=1, usecols=3)
    assert np.all((ks > 0) & (ks < 2)) and len(ks) == result["iterations"]


@pytest.mark.slow
def test_gradients_are_finite_at_zero_delay_and_at_rest():
    from tdpa_jax.kinds.teleop import sweep_loop_config
    from tdpa_jax.engines.sampling import sweep_study
    from tdpa_jax.engines.sweep import ChunkRunner

    raw = small(train_s=0.2, scenarios=1)
    raw["train"]["params"] = {}
    raw["train"]["defaults"] = {"compensator": "gain", "rtt_ms": 0.0, "operator": {"amplitude": 0.0, "offset": 0.0}}
    spec, train, _ = tune.parse_tune(raw, ROOT)
    params = jax.tree.map(lambda x: jnp.asarray(np.asarray(x)[0]), ChunkRunner(train, chunk_size=1).params(np.arange(1))[0])
    cfg = sweep_loop_config(train, sweep_study(train), record_every=0)

    def loss(theta):
        return tune.objective(cfg, tune.apply_gains(params, tune.constrain(theta), 1), spec.objective)[0]

    theta = {"K": jnp.asarray(0.0), "slave_kp": jnp.asarray(1.0)}
    for mode in ("reverse", "forward"):
        _, grad = tune.gradient_fn(lambda th: (loss(th), None), mode, 2)(theta)
        assert all(np.isfinite(float(v)) for v in grad.values()), mode


@pytest.mark.parametrize("change, message", [
    (("tune", {"Kx": 0.1}), "tune.Kx"),
    (("tune", {"K": 2.5}), "tune.K"),
    (("optimizer", {"name": "adamx"}), "optimizer.name"),
    (("optimizer", {"learning_rate": -1.0}), "learning_rate"),
    (("optimizer", {"gradient": "sideways"}), "optimizer.gradient"),
    (("optimizer", {"unroll": 0}), "optimizer.unroll"),
])
def test_bad_tuning_input_is_named(change, message):
    raw = small()
    key, value = change
    raw[key] = value if key == "tune" else {**raw[key], **value}
    with pytest.raises(config.StudyError, match=message):
        tune.parse_tune(raw, ROOT)


def test_reverse_mode_on_the_mujoco_plant_is_refused_before_anything_compiles():
    """MuJoCo's constraint solver (a while loop in every step of the MuJoCo plant) has no reverse mode: the
    config is refused naming optimizer.gradient, not traced into JAX's error; forward mode is accepted."""
    raw = tomllib.loads((ROOT / "tdpa_jax" / "studies" / "tune" / "tune-sam-teleop.toml").read_text())
    for part in ("train", "holdout"):
        raw[part]["sim"] = {**raw[part]["sim"], "plant": "mujoco"}
    for gradient in ("forward", "auto"):
        tune.parse_tune({**raw, "optimizer": {**raw.get("optimizer", {}), "gradient": gradient}}, ROOT)
    with pytest.raises(config.StudyError, match=r"field 'optimizer.gradient': reverse mode .*MuJoCo"):
        tune.parse_tune({**raw, "optimizer": {**raw.get("optimizer", {}), "gradient": "reverse"}}, ROOT)


@pytest.mark.slow
def test_cli_tune_runs_and_names_bad_input(tmp_path):
    text = (ROOT / "tdpa_jax" / "studies" / "tune" / "tune-1dof-wall.toml").read_text()
    text = text.replace("scenarios = 64", "scenarios = 2").replace("duration = 2.0", "duration = 0.3")
    text = text.replace("duration = 8.0", "duration = 0.3").replace("steps = 40", "steps = 2")
    text += "\n[compare]\nfixed = { K = 0.01 }\n"  # a constant policy beside the three seeds' median
    (tmp_path / "t.toml").write_text(text)
    res = run_cli("tune", "t.toml", "--out", "out", "--no-progress", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["iterations"] == 2 and list(summary["comparison"]) == ["fixed", "initial", "tuned"]
    assert f"fixed {summary['comparison']['fixed']['objective']:.4g}" in res.stdout
    assert (tmp_path / "out" / "comparison.md").exists() and (tmp_path / "out" / "comparison.png").exists()
    (tmp_path / "bad.toml").write_text(text.replace("K = 0.0025", "K = 3.0"))
    res = run_cli("tune", "bad.toml", "--out", "bad", cwd=tmp_path)
    assert res.returncode == 2 and "tune.K" in res.stderr and not (tmp_path / "bad").exists()


@pytest.mark.slow
def test_float32_gradients_are_finite_and_follow_float64():
    """The float32 defect (issue 22): a PC acting at forces of ~1e-9 N divided by dT |F|^2 < 5e-20,
    whose inverse square in the quotient's derivative overflowed float32 (NaN gradients in forward and
    reverse mode). Now finite, and on the same scenarios float32 follows float64: the observer is
    recursive (passivity.observe, so a PC action cuts W's tangent exactly instead of to the rounding
    of the run's cumulative energies) and rounding-level deficits do not switch the PC on (the loop's
    tolerance). Measured (``python3 bench/experiments/verdict_figures.py float32 0.3`` / ``1.0``),
    per-scenario relative difference median / 90th percentile: 11 % / - at 0.3 s and 81 % at 1 s with
    the cumulative observer and no tolerance; 0.2 % / 22 % and 0.25 % / 920 % with the tolerance
    alone; 3e-4 % / 0.55 % and 4e-3 % / 2.2 % with both, signs agreeing in all 16."""
    spec, train, holdout = tune.parse_tune(small(train_s=0.3, holdout_s=0.3, scenarios=16), ROOT)
    prob = tune.Problem(spec, train, holdout)
    one = lambda th, prm, cfg: tune.objective(cfg, tune.apply_gains(prm, tune.constrain(th), prob.dof), spec.objective,
                                              spec.optimizer.segment)
    grads = {}
    for label, dtype, mode in (("f64", jnp.float64, "forward"), ("f32", jnp.float32, "forward"),
                               ("f32-reverse", jnp.float32, "reverse")):
        theta = {k: jnp.asarray(v, dtype) for k, v in tune.to_unconstrained(spec.tune).items()}
        params = jax.tree.map(lambda x: x.astype(dtype) if x.dtype == jnp.float64 else x, prob.train_params)
        gradient = jax.vmap(tune.gradient_fn(one, mode, 1), in_axes=(None, 0, None))
        grads[label] = np.asarray(gradient(theta, params, prob.training_config)[1]["K"], float)
    assert np.all(np.isfinite(grads["f32"])) and np.all(np.isfinite(grads["f32-reverse"]))
    np.testing.assert_allclose(grads["f32-reverse"], grads["f32"], rtol=2e-2, atol=1e-9)
    rel = np.abs(grads["f32"] - grads["f64"]) / np.maximum(np.abs(grads["f64"]), 1e-12)
    assert np.quantile(rel, 0.9) < 0.05, rel
    assert np.all(np.sign(grads["f32"]) == np.sign(grads["f64"])), (grads["f32"], grads["f64"])


FLOAT32_GRADIENTS = """
import copy, json, sys, tomllib
import jax, jax.numpy as jnp, numpy as np
from tdpa_jax.engines import tune
raw = tomllib.loads(sys.argv[1])
raw["train"]["scenarios"], raw["holdout"]["scenarios"] = 1024, 1
spec, train, holdout = tune.parse_tune(raw, None)
prob = tune.Problem(spec, train, holdout)
params = jax.tree.map(lambda x: x[np.array([245, 317])], prob.train_params)
theta = {k: jnp.asarray(v) for k, v in tune.to_unconstrained(spec.tune).items()}
out = {"dtype": str(jnp.result_type(float))}
for steps in (500, 2000):
    cfg = prob.training_config._replace(steps=steps)
    one = lambda th, prm: tune.objective(cfg, tune.apply_gains(prm, tune.constrain(th), 1), spec.objective, None)
    for mode in ("forward", "reverse"):
        g = jax.jit(jax.vmap(tune.gradient_fn(one, mode, 1), in_axes=(None, 0)))(theta, params)[1]["K"]
        out[f"{steps} {mode}"] = [float(v) for v in np.asarray(g)]
print(json.dumps(out))
"""


@pytest.mark.slow
def test_float32_reverse_mode_is_finite_where_the_pc_acts_before_energy_arrives():
    """Two scenarios of the built-in training set (seed 0, ids 245 and 317 of 1024) whose float32
    reverse-mode gradient was NaN at 2 s (``JAX_ENABLE_X64=0``, as ``tune --precision float32`` runs):
    the slave PC acts from the first arriving packet, at forces of ~1e-9 N with W ~ -1e-16 J, and the
    observer's cumulative sums cancelled their tangents only to rounding (scenario 245 at 0.5 s: float32
    -7750 against float64 -0.117). With the loop's rounding tolerance (rounding-level deficits no longer
    switch the PC on) and the recursive observer (passivity.observe) float32 is finite in both modes
    and forward and reverse agree. Its value in such a scenario is not float64's: how XLA
    fuses the batch moves the PC's switches (scenario 245 at 0.5 s: -0.137 alone, -0.015 beside 317);
    the agreement over many scenarios is test_float32_gradients_are_finite_and_follow_float64's."""
    import subprocess
    import sys
    import os

    toml = (ROOT / "tdpa_jax" / "studies" / "tune" / "tune-1dof-wall.toml").read_text()
    runs = {}
    for x64 in ("0", "1"):
        env = dict(os.environ, JAX_ENABLE_X64=x64, JAX_PLATFORMS="cpu")
        res = subprocess.run([sys.executable, "-c", FLOAT32_GRADIENTS, toml], capture_output=True, text=True, env=env,
                             timeout=900)
        assert res.returncode == 0, res.stderr[-2000:]
        runs[x64] = json.loads(res.stdout.strip().splitlines()[-1])
    f32, f64 = runs["0"], runs["1"]
    assert (f32["dtype"], f64["dtype"]) == ("float32", "float64")
    for steps in (500, 2000):
        assert np.all(np.isfinite(f32[f"{steps} reverse"])), f32
        np.testing.assert_allclose(f32[f"{steps} reverse"], f32[f"{steps} forward"], rtol=1e-2)
        np.testing.assert_allclose(f64[f"{steps} reverse"], f64[f"{steps} forward"], rtol=1e-8)


@pytest.mark.slow
def test_several_training_seeds_report_every_run_and_the_spread(tmp_path, monkeypatch):
    """optimizer.training_seeds = 2: two independent runs on differently drawn training scenarios, each in
    its own folder; summary.json has both, the median gain and its spread, evaluated on the held-out set.
    The runs share one Problem and each of its programs compiles once (the scenarios are arguments; a
    Python-float start and the optimiser's arrays are one signature)."""
    raw = small(train_s=0.5, holdout_s=1.0, scenarios=4, steps=3)
    raw["optimizer"]["training_seeds"] = 2
    assert RAW["optimizer"]["training_seeds"] == 3  # the built-in reports the spread over three runs
    spec, train, holdout = tune.parse_tune(raw, ROOT)
    prob = tune.Problem(spec, train, holdout)
    built = []
    init = tune.Problem.__init__
    monkeypatch.setattr(tune.Problem, "__init__", lambda self, *a: built.append(a) or init(self, *a))
    summary = tune.run_tune(spec, train, holdout, tmp_path, progress=False, problem=prob)
    assert built == []  # seed 1 ran seed 0's programs (Problem.with_training)
    compiled = [fn._cache_size() for fn in (prob._value_and_grad, prob._evaluate_train, prob._evaluate_holdout)]
    assert compiled == [1, 1, 1]
    monkeypatch.undo()
    seed_1 = train.model_copy(update={"seed": train.seed + 1})
    shared, fresh = prob.with_training(seed_1).train_params, tune.Problem(spec, seed_1, holdout).train_params
    assert all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(shared), jax.tree.leaves(fresh)))
    assert not all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(shared), jax.tree.leaves(prob.train_params)))
    with pytest.raises(ValueError, match="only in its seed"):
        prob.with_training(train.model_copy(update={"scenarios": 5}))
    runs = summary["runs"]
    assert [r["seed"] for r in runs] == [train.seed, train.seed + 1] == summary["training_seeds"]
    for k, run in enumerate(runs):
        one = json.loads((tmp_path / f"seed-{k}" / "summary.json").read_text())
        assert one["tuned_gains"] == run["tuned_gains"]
        assert one["evaluation"]["tuned_holdout"]["objective"] == run["holdout_objective"]
    gains = [r["tuned_gains"]["K"] for r in runs]
    assert gains[0] != gains[1]  # other training scenarios, another result
    spread = summary["spread"]["K"]
    assert spread["min"] == min(gains) and spread["max"] == max(gains)
    assert summary["tuned_gains"]["K"] == pytest.approx(np.median(gains))
    assert 0.0 < summary["tuned_gains"]["K"] < 2.0
    assert np.isfinite(summary["evaluation"]["tuned_holdout"]["objective"])
    assert json.loads((tmp_path / "summary.json").read_text())["spread"]["K"] == spread


def test_quick_runs_a_smaller_variant_of_every_builtin_and_is_refused_without_one():
    """--quick is each built-in's [quick] table (fewer scenarios, shorter windows or fewer iterations);
    on a config without one it is an error naming the field, not the whole tuning run silently."""
    for name in tune.builtin_tunes():
        (full, train, holdout), (quick, q_train, q_holdout) = tune.load_tune(name), tune.load_tune(name, quick=True)
        cost = lambda spec, tr, ho: spec.optimizer.steps * tr.scenarios * tr.sim.duration + ho.scenarios * ho.sim.duration  # noqa: E731
        assert cost(quick, q_train, q_holdout) < cost(full, train, holdout), name
    raw = small()
    raw.pop("quick", None)
    with pytest.raises(config.StudyError, match=r"field 'quick': .*has no \[quick\] table"):
        tune.parse_tune(raw, ROOT, quick=True)
    tune.parse_tune(raw, ROOT)  # without --quick the config is fine


def test_a_reverse_mode_tuning_checkpoints_and_segment_zero_keeps_every_step():
    """``optimizer.segment``: by default reverse mode checkpoints (scratch memory well below a scan that keeps
    every step's residuals), 0 keeps them all; ``optimizer.unroll`` unrolls the scan (its steps a loop
    iteration, in the traced program); all give the same gradient."""
    def compiled(segment, gradient, unroll=1):
        raw = small(train_s=2.0, holdout_s=0.1, scenarios=2)
        raw["optimizer"].update(segment=segment, gradient=gradient, unroll=unroll)
        spec, train, holdout = tune.parse_tune(raw, ROOT)
        prob = tune.Problem(spec, train, holdout)
        theta = tune._strongly_typed({k: jnp.asarray(v) for k, v in tune.to_unconstrained(spec.tune).items()})
        traced = prob._value_and_grad.trace(theta, prob.train_params)
        scans = list(scan_unrolls(traced.jaxpr.jaxpr))
        program = traced.lower().compile()
        return program.memory_analysis().temp_size_in_bytes, program(theta, prob.train_params)[1], scans

    (checkpointed, grad, _), (every_step, grad_all, scans) = compiled(None, "reverse"), compiled(0, "reverse")
    assert checkpointed < 0.5 * every_step, (checkpointed, every_step)
    np.testing.assert_allclose(grad["K"], grad_all["K"], rtol=1e-10)
    _, grad_unrolled, scans_unrolled = compiled(0, "reverse", unroll=4)
    assert 4 in scans_unrolled and 4 not in scans, (scans_unrolled, scans)
    np.testing.assert_allclose(grad_unrolled["K"], grad_all["K"], rtol=1e-10)

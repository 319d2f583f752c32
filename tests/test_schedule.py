"""The learned drift-compensator gain (core.schedule, issue 23): inside (3.49) for every input and
every parameter value, the constant schedule is the gain-K compensator, any schedule keeps the loop
passive, and its gradient is the finite differences'."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tdpa_jax import kinds
from tdpa_jax.core import schedule
from tdpa_jax.kinds import scenario
from tdpa_jax.loops import teleop


def test_the_gain_stays_inside_349_for_any_input_and_parameters():
    rng = np.random.default_rng(0)
    extremes = [0.0, 1e-30, 1e-9, 1.0, 1e6, 1e30]
    for dtype in (jnp.float64, jnp.float32):
        for scale in (1e-3, 1.0, 1e3):
            theta = jnp.asarray(scale * rng.standard_normal((64, schedule.size())), dtype)
            for drift in extremes:
                for energy in (-1e30, -1.0, 0.0, 1e-12, 1e30):
                    inputs = schedule.features(jnp.asarray([drift], dtype), jnp.asarray([energy], dtype),
                                               jnp.asarray([drift * 3], dtype), jnp.asarray(drift, dtype))
                    K = np.asarray(jax.vmap(schedule.gain, in_axes=(0, None))(theta, inputs))
                    assert np.all(np.isfinite(K)) and np.all(K > 0.0) and np.all(K < schedule.K_MAX), (dtype, scale, K)
    with pytest.raises(ValueError, match=r"inside \(0, 2\.0\)"):
        schedule.constant(2.0)


def test_the_constant_schedule_starts_at_its_gain():
    theta = jnp.asarray(schedule.constant(0.0025))
    rng = np.random.default_rng(1)
    for _ in range(20):
        inputs = jnp.asarray(rng.uniform(0, 3, size=len(schedule.FEATURES)))
        np.testing.assert_allclose(schedule.gain(theta, inputs), 0.0025, rtol=0.1)
    flat = jnp.asarray(schedule.constant(0.3, spread=0.0))  # no hidden weights: exactly K everywhere
    np.testing.assert_allclose(schedule.gain(flat, inputs), 0.3, rtol=1e-12)


@pytest.fixture(scope="module")
def wall():
    """ch3-1dof-wall's nine cases, 1.5 s (a wall contact at RTT 100-500 ms), every one with the gain compensator."""
    study = kinds.with_duration(kinds.resolve_study("ch3-1dof-wall"), 1.5)
    study = study.model_copy(update={"cases": [c.model_copy(update={"compensator": "gain", "K": 0.3}) for c in study.cases]})
    params, axes = scenario.study_params(study)
    cfg = scenario.loop_config(study, record_every=0)
    return cfg, params, axes


def _run(cfg, params, axes, theta):
    sched = cfg._replace(gain_schedule=True)
    return teleop.batched_rollout(sched, params._replace(comp_schedule=jnp.asarray(theta)),
                                  axes._replace(comp_schedule=None))[0]


def test_a_flat_schedule_is_the_gain_k_compensator_and_any_schedule_stays_passive(wall):
    cfg, params, axes = wall
    constant = teleop.batched_rollout(cfg, params, axes)[0]
    flat = _run(cfg, params, axes, schedule.constant(0.3, spread=0.0))
    for field in ("drift_rms", "drift_final", "peak_slave_force", "min_passivity_margin", "pc_fraction_slave"):
        np.testing.assert_allclose(np.asarray(getattr(flat, field)), np.asarray(getattr(constant, field)), rtol=1e-6,
                                   atol=1e-12, err_msg=field)
    rng = np.random.default_rng(2)
    for scale in (1.0, 30.0):  # gains anywhere in (0, 2), switching with the signals
        s = _run(cfg, params, axes, scale * rng.standard_normal(schedule.size()))
        assert np.all(np.asarray(s.min_passivity_margin) >= -1e-9) and np.all(np.asarray(s.finite))


@pytest.mark.slow
def test_the_schedules_gradient_matches_central_differences(wall):
    cfg, params, axes = wall
    one = jax.tree.map(lambda x, a: x if a is None else x[2], params, axes,
                       is_leaf=lambda x: x is None)  # the third case (RTT 100 ms)
    cfg = cfg._replace(steps=400, gain_schedule=True)
    theta = jnp.asarray(schedule.constant(0.3, spread=0.5))
    direction = jnp.asarray(np.random.default_rng(3).standard_normal(schedule.size()))

    def drift_rms(th):
        return teleop.rollout(cfg, one._replace(comp_schedule=th))[1].drift_rms

    _, tangent = jax.jit(lambda th: jax.jvp(drift_rms, (th,), (direction,)))(theta)
    grad = jax.jit(jax.grad(drift_rms))(theta)
    h = 1e-5
    central = (float(jax.jit(drift_rms)(theta + h * direction)) - float(jax.jit(drift_rms)(theta - h * direction))) / (2 * h)
    np.testing.assert_allclose(float(tangent), central, rtol=1e-2)  # measured 2.2e-3 (h^2, rounding, PC switches)
    np.testing.assert_allclose(float(jnp.dot(grad, direction)), float(tangent), rtol=1e-6)  # measured 3e-8
    assert abs(central) > 0


@pytest.mark.slow
def test_a_few_gradient_steps_lower_the_training_objective(wall):
    """Reverse-mode gradients of the tuner's objective (kinds.teleop.objective, exact PC law) through the
    schedule's 49 parameters, six Adam steps on the nine cases at 0.5 s (at 1 s the switching loop's
    objective is too rough for so short a run): the objective falls, every iterate's gain stays inside
    (3.49) (by construction) and every case stays passive."""
    import optax

    from tdpa_jax.engines import tune
    from tdpa_jax.kinds.teleop import objective

    cfg, params, axes = wall
    cfg = cfg._replace(steps=500, gain_schedule=True)
    weights = tune.ObjectiveSpec(drift_rms=10.0, drift_final=10.0, force_peak=0.1, passivity=1000.0)

    def loss(theta):
        one = lambda p: objective(cfg, p._replace(comp_schedule=theta), weights)[0]  # noqa: E731
        return jnp.mean(jax.vmap(one, in_axes=(axes,))(params))

    step = jax.jit(jax.value_and_grad(loss))
    theta = jnp.asarray(schedule.constant(0.0025, spread=0.3))
    opt = optax.adam(0.3)
    state = opt.init(theta)
    losses = []
    for _ in range(6):
        value, grad = step(theta)
        assert np.all(np.isfinite(np.asarray(grad)))
        losses.append(float(value))
        updates, state = opt.update(grad, state)
        theta = optax.apply_updates(theta, updates)
    assert losses[-1] < 0.5 * losses[0], losses  # measured 0.83 -> 0.09
    s = _run(cfg, params, axes, theta)
    assert np.all(np.asarray(s.min_passivity_margin) >= -1e-9)


def test_bad_schedule_tuning_configs_are_named_before_compiling():
    import copy
    import tomllib

    from tdpa_jax.engines import tune
    from tdpa_jax.io.config import StudyError

    raw = tomllib.loads(tune.builtin_tunes()["tune-1dof-wall-schedule"].read_text())
    for edit, needle in (({"tune": {"K_schedule": 2.5}}, r"tune.K_schedule': start value 2.5 must be in \(0, 2\)"),
                         ({"optimizer": {**raw["optimizer"], "training_seeds": 3}}, "training_seeds': 3 runs"),
                         ({"compare": {"tuned": {"K_schedule": 0.1}}}, "compare.tuned': a policy label"),
                         ({"compare": {"a b": {"K_schedule": 0.1}}}, "compare.a b': a policy label"),
                         ({"compare": {"initial_K": {"K_schedule": 0.1}}}, "compare.initial_K': a policy label"),
                         ({"compare": {"x": {"K": 0.1}}}, "compare.x.K': not a tuned gain; allowed: K_schedule"),
                         ({"compare": {"x": {"K_schedule": 0.0}}}, r"compare.x.K_schedule': value 0.0 must be in \(0, 2\)")):
        bad = copy.deepcopy(raw)
        bad.update(edit)
        with pytest.raises(StudyError, match=needle):
            tune.parse_tune(bad, None)


@pytest.mark.slow
def test_tdpa_jax_tune_learns_a_schedule_and_reports_it(tmp_path):
    """The built-in schedule tuning, quick: reverse mode (49 parameters), the training objective falls, a
    killed run resumes to the same schedule, summary.json holds the learned parameters, the held-out runs stay passive and every K(k) the loop
    used on the held-out scenario 0 is inside (3.49)."""
    import json

    from tdpa_jax.engines import tune

    spec, train, holdout = tune.load_tune("tune-1dof-wall-schedule", quick=True)
    problem = tune.Problem(spec, train, holdout)
    result = tune.run_tune(spec, train, holdout, tmp_path, progress=False, problem=problem)
    # killed after two iterations (a checkpoint each) and rerun: the same schedule and history as uninterrupted
    every = spec.model_copy(update={"optimizer": spec.optimizer.model_copy(update={"checkpoint_every": 1})})
    assert tune.run_tune(every, train, holdout, tmp_path / "killed", progress=False, problem=problem,
                         stop_after=2) == {"stopped_at": 2}
    resumed = tune.run_tune(every, train, holdout, tmp_path / "killed", progress=False, problem=problem)
    assert resumed["tuned_schedules"] == result["tuned_schedules"]
    assert (tmp_path / "killed" / "history.csv").read_bytes() == (tmp_path / "history.csv").read_bytes()
    assert result["gradient_mode"] == "reverse"
    assert result["training_loss_last"] < result["training_loss_first"]
    learned = np.asarray(result["tuned_schedules"]["K_schedule"])
    assert learned.shape == (schedule.size(),) and np.all(np.isfinite(learned))
    assert json.loads((tmp_path / "summary.json").read_text())["tuned_schedules"]["K_schedule"] == learned.tolist()
    assert result["evaluation"]["tuned_holdout"]["passivity"] <= 1e-9
    with np.load(tmp_path / "before_after.npz") as traces:
        used = traces["tuned/drift_gain"]
        constants = {label: traces[f"{label}/drift_gain"] for label in spec.compare}
    assert np.all(used > 0) and np.all(used < 2) and np.ptp(used) > 0  # a schedule, not a constant
    # the [compare] policies: exactly their constant gains on every step, every policy passive on every
    # held-out scenario, and comparison.md's numbers the held-out table's means
    for label, gains in spec.compare.items():
        np.testing.assert_allclose(constants[label], gains["K_schedule"], rtol=1e-12)
    import csv

    with (tmp_path / "holdout.csv").open() as f:
        rows = list(csv.DictReader(f))
    policies = [*spec.compare, "initial", "tuned"]
    assert list(result["comparison"]) == policies
    for policy in policies:
        margins = [float(r[f"{policy}_min_passivity_margin"]) for r in rows]
        assert min(margins) >= -1e-9 and result["comparison"][policy]["min_passivity_margin"] == min(margins)
        drift = np.mean([float(r[f"{policy}_drift_rms"]) for r in rows])
        np.testing.assert_allclose(result["comparison"][policy]["drift_rms"], drift, rtol=1e-12)
        assert f"| {policy} | " in (tmp_path / "comparison.md").read_text()
    tuned = np.array([float(r["tuned_objective"]) for r in rows])
    for policy, paired in result["paired_objective"].items():
        diff = tuned - np.array([float(r[f"{policy}_objective"]) for r in rows])
        assert paired["tuned_lower_fraction"] == np.mean(diff < 0)
        assert paired["ci95"][0] <= paired["mean_difference"] <= paired["ci95"][1]
    record = json.loads((tmp_path / "schedule.json").read_text())["K_schedule"]
    assert record["policies"]["tuned"] == learned.tolist() and set(record["typical_inputs"]) == set(schedule.FEATURES)
    # tdpa-jax plot redraws the comparison and the schedule figures byte for byte
    from tdpa_jax.engines import replot

    redrawn = {p.name: p for p in replot.replot(tmp_path, "png", tmp_path / "redrawn")}
    for name in ("comparison.png", "schedule.png", "before_after.png"):
        assert redrawn[name].read_bytes() == (tmp_path / name).read_bytes(), name


@pytest.mark.slow
def test_the_se3_schedules_tune_from_the_cli_and_stay_inside_349(tmp_path):
    """The built-in SE(3) schedule tuning (k_R(k), K_T(k) on the 6-DoF device task), quick: reverse mode
    through both networks matching central differences, every gain the loop used on the held-out scenario 0 inside (3.49), the
    [compare] policies exactly their constants on every step, every policy passive on the held-out set,
    and schedule.json with a row of inputs per schedule."""
    import json

    from tdpa_jax.engines import tune

    spec, train, holdout = tune.load_tune("tune-6dof-hug-schedule", quick=True)
    # without the per-scenario clip, the tuner's gradient is the objective's: checked against central differences
    spec = spec.model_copy(update={"optimizer": spec.optimizer.model_copy(update={"robust_clip": 0.0})})
    problem = tune.Problem(spec, train, holdout)
    theta = {k: jnp.asarray(v) for k, v in tune.to_unconstrained(spec.tune).items()}
    (value, _), grad = problem.value_and_grad(theta)
    rng = np.random.default_rng(4)
    direction = {k: jnp.asarray(rng.standard_normal(np.shape(v))) for k, v in theta.items()}
    h = 1e-5
    shifted = lambda sign: float(problem.evaluate_train({k: theta[k] + sign * h * direction[k] for k in theta})[0])  # noqa: E731
    central = (shifted(1.0) - shifted(-1.0)) / (2 * h)
    along = sum(float(jnp.dot(grad[k], direction[k])) for k in theta)
    np.testing.assert_allclose(along, central, rtol=1e-2)
    assert abs(central) > 0 and np.isclose(float(value), float(problem.evaluate_train(theta)[0]), rtol=1e-12)
    result = tune.run_tune(spec, train, holdout, tmp_path, progress=False, problem=problem)
    assert result["gradient_mode"] == "reverse" and set(result["tuned_schedules"]) == {"k_R_schedule", "K_T_schedule"}
    with np.load(tmp_path / "before_after.npz") as traces:
        used = traces["tuned/comp_gains"]
        constants = {label: traces[f"{label}/comp_gains"] for label in spec.compare}
    assert used.shape[-1] == 2 and np.all(used > 0) and np.all(used < 2) and np.all(np.ptp(used, axis=0) > 0)
    for label, gains in spec.compare.items():
        np.testing.assert_allclose(constants[label][:, 0], gains["k_R_schedule"], rtol=1e-12)
        np.testing.assert_allclose(constants[label][:, 1], gains["K_T_schedule"], rtol=1e-12)
    for policy, row in result["comparison"].items():
        assert row["min_passivity_margin"] >= -1e-9, policy
    record = json.loads((tmp_path / "schedule.json").read_text())
    assert set(record) == {"k_R_schedule", "K_T_schedule"}
    assert set(record["K_T_schedule"]["typical_inputs"]) == set(schedule.FEATURES)

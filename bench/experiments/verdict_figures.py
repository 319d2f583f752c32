"""The figures of the issue-17/22 note, by one command each (CPU is enough):

  python3 bench/experiments/verdict_figures.py audit          # random scenarios: stored/budget, termination flags, c = 0 vs 1
  python3 bench/experiments/verdict_figures.py diverge        # a 1e6 N m/rad wall at dT = 1 ms: verdicts
  python3 bench/experiments/verdict_figures.py float32 0.3    # float32 vs float64 per-scenario tuning gradients (same scenarios)
  JAX_ENABLE_X64=0 python3 bench/experiments/verdict_figures.py reverse-nan 1024 2   # float32 reverse-mode NaN scenarios
  JAX_ENABLE_X64=0 python3 bench/experiments/verdict_figures.py horizons 245         # one of them: K gradient per horizon
"""
import copy
import os
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests"))
os.environ.setdefault("JAX_ENABLE_X64", "1")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from tdpa_jax.io import config
from tdpa_jax.kinds import scenario
from tdpa_jax.loops import teleop
from tdpa_jax.engines import tune
from tdpa_jax.core import verdicts  # noqa: E402


def _verdicts(summary):
    return {k: np.asarray(v) for k, v in verdicts.verdicts(summary).items()}


def audit():
    import test_teleop as T

    for dof, pc in ((1, "coupled"), (3, "coupled"), (3, "concatenated")):
        for c in (0.0, 1.0):
            T.rng = np.random.default_rng(7)
            cases = [T._random_case(i, dof) for i in range(24)]
            for case in cases:
                case["slave_pd"]["feedforward"] = c
            s = T._run(T._study(cases, dof=dof, pc=pc))[3]
            v = _verdicts(s)
            ratio = np.asarray(s.peak_stored_energy) / np.asarray(s.energy_budget)
            rel = np.asarray(s.slave_termination_margin) / np.maximum(np.asarray(s.slave_termination_received), 1e-12)
            print(f"dof {dof} {pc:12s} feedforward {c}: peak stored / budget max {ratio.max():.3g}, termination margin / "
                  f"received min {rel.min():.3g}, active {v['slave_termination_active'].sum()}/24, "
                  f"spring sampling max {np.asarray(s.spring_sampling_energy).max():.3g} J")


def diverge():
    raw = tomllib.loads((ROOT / "tdpa_jax/studies/ch3-1dof-wall.toml").read_text())
    raw["sim"].update(duration=10.0, stability_check="warn")
    raw["defaults"]["wall"]["stiffness"] = 1e6
    raw["grid"] = {"rtt_ms": [100, 500], "compensator": ["none", "gain"]}
    study = config.parse_study(raw)
    params, axes = scenario.study_params(study)
    s = teleop.batched_rollout(scenario.loop_config(study, record_every=0), params, axes)[0]
    v = _verdicts(s)
    for i, case in enumerate(study.cases):
        print(f"{case.name:18s} peak stored / budget {float(s.peak_stored_energy[i] / s.energy_budget[i]):.3g}, "
              f"throughput {float(s.energy_throughput[i]):.3g} J, margin {float(s.min_passivity_margin[i]):.3g} J, "
              + ", ".join(f"{k} {bool(v[k][i])}" for k in ("passive", "stable", "slave_termination_active")))


def _problem(scenarios, seconds):
    raw = copy.deepcopy(tomllib.loads(tune.builtin_tunes()["tune-1dof-wall"].read_text()))
    for which in ("train", "holdout"):
        raw[which]["scenarios"] = scenarios
        raw[which]["sim"]["duration"] = seconds
    spec, train, holdout = tune.parse_tune(raw, None)
    one = lambda th, prm, cfg: tune.objective(cfg, tune.apply_gains(prm, tune.constrain(th), 1), spec.objective, None)  # noqa: E731
    return spec, tune.Problem(spec, train, holdout), one


def float32(seconds):
    spec, prob, one = _problem(16, seconds)
    grads = {}
    for dtype in (jnp.float64, jnp.float32):
        theta = {k: jnp.asarray(v, dtype) for k, v in tune.to_unconstrained(spec.tune).items()}
        params = jax.tree.map(lambda x: x.astype(dtype) if x.dtype == jnp.float64 else x, prob.train_params)
        gradient = jax.vmap(tune.gradient_fn(one, "forward", 1), in_axes=(None, 0, None))
        grads[dtype] = np.asarray(gradient(theta, params, prob.training_config)[1]["K"], float)
    rel = np.abs(grads[jnp.float32] - grads[jnp.float64]) / np.abs(grads[jnp.float64])
    print(f"{seconds} s: float32 finite {np.isfinite(grads[jnp.float32]).all()}, per-scenario relative difference "
          f"median {np.median(rel):.3g}, q90 {np.quantile(rel, 0.9):.3g}, "
          f"signs agree {np.mean(np.sign(grads[jnp.float32]) == np.sign(grads[jnp.float64])):.2f}; "
          f"sum over scenarios (the batch gradient) {grads[jnp.float32].sum():.6g} vs {grads[jnp.float64].sum():.6g}")


def reverse_nan(scenarios, seconds):
    spec, prob, one = _problem(scenarios, seconds)
    theta = {k: jnp.asarray(v) for k, v in tune.to_unconstrained(spec.tune).items()}
    for mode in ("forward", "reverse"):
        gradient = jax.jit(jax.vmap(tune.gradient_fn(one, mode, 1), in_axes=(None, 0, None)), static_argnums=2)
        g = np.asarray(gradient(theta, prob.train_params, prob.training_config)[1]["K"])
        print(f"{jnp.result_type(float)} {mode}: non-finite gradients in scenarios {np.flatnonzero(~np.isfinite(g)).tolist()}")


def horizons(index):
    """The K gradient of training scenario ``index`` (of 1024, 2 s) alone, reverse and forward mode, over
    shorter horizons: where float32 departs from float64 (run with JAX_ENABLE_X64=0 and =1)."""
    spec, prob, one = _problem(1024, 2.0)
    theta = {k: jnp.asarray(v) for k, v in tune.to_unconstrained(spec.tune).items()}
    p = jax.tree.map(lambda x: x[index], prob.train_params)
    for steps in (2000, 1000, 500, 250, 125):
        cfg = prob.training_config._replace(steps=steps)
        g = {mode: float(jax.jit(tune.gradient_fn(lambda th, prm: one(th, prm, cfg), mode, 1))(theta, p)[1]["K"])
             for mode in ("reverse", "forward")}
        print(f"{jnp.result_type(float)} scenario {index}, {steps} steps: reverse {g['reverse']:.6g}, forward {g['forward']:.6g}")


if __name__ == "__main__":
    what, args = sys.argv[1], sys.argv[2:]
    {"audit": audit, "diverge": diverge, "float32": lambda: float32(float(args[0])),
     "reverse-nan": lambda: reverse_nan(int(args[0]), float(args[1])), "horizons": lambda: horizons(int(args[0]))}[what]()

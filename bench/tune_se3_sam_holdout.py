"""Held-out delays for the SAM k_R/K_T tuning (issue 6): the gains tuned at 700 ms RTT by bench/tune_se3_sam.py
(read from its JSON) against the study's k_R = K_T = 0.02, on ch5-sam-teleop's tdpa-se3-compensator case at
other round-trip delays, full 10 s, exact law, one compiled batch for both gain sets. CPU, float64.

    python bench/tune_se3_sam_holdout.py [--tuned bench/results/tune_se3_sam_cpu_f64.json] [--rtt-ms 300,1000,1500]
"""
import argparse
import json
import os

parser = argparse.ArgumentParser()
parser.add_argument("--tuned", default="bench/results/tune_se3_sam_cpu_f64.json")
parser.add_argument("--rtt-ms", default="300,1000,1500")
parser.add_argument("--json", default=None)
args = parser.parse_args()
os.environ.setdefault("JAX_ENABLE_X64", "1")

from tdpa_jax import cli, kinds  # noqa: E402

study = kinds.resolve_study("ch5-sam-teleop")
case = next(c for c in study.cases if c.name == "tdpa-se3-compensator")
cases = [case.model_copy(update={"name": f"rtt{r}", "rtt_ms": float(r)}) for r in args.rtt_ms.split(",")]
study = kinds.with_duration(study.model_copy(update={"cases": cases}), study.sim.duration)  # validated again
cli.study_runner(study)  # XLA fusion off for MJX on a CPU, before jax is imported
import numpy as np  # noqa: E402

from tdpa_jax.engines import tune_se3  # noqa: E402

tuned = json.load(open(args.tuned))["tuned_gains"]
groups, make_slave = tune_se3.study_problem(study)
indices, params, in_axes, cfg = groups[("coupled", False)]
run = tune_se3.evaluator(make_slave, cfg._replace(record_every=0), in_axes, len(indices))
keys = ["pos_drift_max", "rot_drift_max", "pos_drift_final", "rot_drift_final", "peak_force_master", "peak_force_slave",
        "min_passivity_margin", "pc_fraction_slave"]
rows = []
for label, gains in (("initial", {"k_R": 0.02, "K_T": 0.02}), ("tuned", tuned)):
    summary, _ = run(params, {k: np.float64(v) for k, v in gains.items()})
    for i in np.argsort(indices):
        row = {"gains": label, "rtt_ms": cases[indices[i]].rtt_ms, **{k: float(np.asarray(getattr(summary, k))[i]) for k in keys}}
        rows.append(row)
        print(" ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()), flush=True)
if args.json:
    with open(args.json, "w") as f:
        json.dump({"tuned_gains": tuned, "rows": rows}, f, indent=2)

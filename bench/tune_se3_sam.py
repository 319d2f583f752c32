"""The SAM k_R/K_T tuning run of bench/RESULTS.md (issue 6): ch5-sam-teleop, case tdpa-se3-compensator, 700 ms
RTT, float64: a 3 s training window, Adam (lr 0.5) from k_R = K_T = 0.02, then the exact rollout over the full
10 s with the initial and the tuned gains.

    python bench/tune_se3_sam.py [--iterations 8] [--gradient auto|forward|reverse] [--json OUT.json]

About 25 min on a 2-core CPU by reverse mode (the gradient program compiles in ~13 min); studies/gain_tuning.ipynb
does the same with SLAVE = "sam".
"""
import argparse
import json
import os
import time

parser = argparse.ArgumentParser()
parser.add_argument("--iterations", type=int, default=8)
parser.add_argument("--learning-rate", type=float, default=0.5)
parser.add_argument("--train-seconds", type=float, default=3.0)
parser.add_argument("--gradient", default="auto", choices=["auto", "forward", "reverse"], help="tune.gradient_fn's mode")
parser.add_argument("--json", default=None)
args = parser.parse_args()
os.environ.setdefault("JAX_ENABLE_X64", "1")

from tdpa_jax import cli, kinds  # noqa: E402

full = kinds.resolve_study("ch5-sam-teleop")
full = full.model_copy(update={"cases": [c for c in full.cases if c.name == "tdpa-se3-compensator"]})
cli.study_runner(full)  # XLA fusion off for MJX on a CPU, before jax is imported
import jax  # noqa: E402
import numpy as np  # noqa: E402

from tdpa_jax.engines import tune_se3  # noqa: E402

t0 = time.perf_counter()
groups, make_slave = tune_se3.study_problem(kinds.with_duration(full, args.train_seconds))
indices, params, in_axes, cfg = groups[("coupled", False)]
start = {"k_R": 0.02, "K_T": 0.02}
stamps = []


def progress(i, loss, gains):
    stamps.append(time.perf_counter() - t0)
    print(f"{stamps[-1]:7.1f} s  iteration {i}  loss {loss:.5g}  {gains}", flush=True)


res = tune_se3.tune_gains(make_slave, cfg, params, in_axes, len(indices), start, iterations=args.iterations,
                          learning_rate=args.learning_rate, gradient=args.gradient, progress=progress)
groups, make_slave = tune_se3.study_problem(full)
indices, params, in_axes, cfg = groups[("coupled", False)]
run = tune_se3.evaluator(make_slave, cfg._replace(record_every=0), in_axes, len(indices))
evaluation = {}
for label, gains in (("initial", start), ("tuned", res["gains"])):
    summary, _ = run(params, {k: np.float64(v) for k, v in gains.items()})
    evaluation[label] = {k: float(np.asarray(v)[0]) for k, v in summary._asdict().items()}
    print(label, gains, evaluation[label], flush=True)
if args.json:
    with open(args.json, "w") as f:
        json.dump({"gradient": args.gradient, "seconds_at_each_iteration": stamps, "history": res["history"],
                   "tuned_gains": res["gains"], "evaluation_full_horizon": evaluation,
                   "jax": jax.__version__, "backend": jax.default_backend()}, f, indent=2)

"""The groups a SAM tuning's scenarios are mapped in on a CPU with jaxlib 0.10, and whether its gradient program
then keeps every LAPACK kernel below the fan-out (issue 22, session 33; traced, not compiled: ~4 min on a 2-core CPU).

Prints ``Problem.groups`` (evaluations, gradient) for ``tune-sam-teleop`` with 64 training scenarios (forward mode,
two gains: the gradient fans out from 46 scenarios, so groups of 45), then ``lapack_fanout_batch`` of the whole
gradient program as compiled: >= 2 means no kernel reaches jaxlib's 200000-FLOP task size (1 would mean one does).

    python3 bench/experiments/tune_lapack_groups.py [--scenarios 64]
"""
import argparse
import time

import jax

from tdpa_jax.engines import sweep, tune

parser = argparse.ArgumentParser()
parser.add_argument("--scenarios", type=int, default=64)
args = parser.parse_args()
jax.config.update("jax_enable_x64", True)  # as the CLI runs a float64 tuning

start = time.time()
spec, train, holdout = tune.load_tune("tune-sam-teleop", overrides={
    "train": {"scenarios": args.scenarios, "sim": {"duration": 0.004}},
    "holdout": {"scenarios": 4, "sim": {"duration": 0.004}}})
problem = tune.Problem(spec, train, holdout)
print(f"{train.scenarios} training scenarios, {problem.gradient_mode} mode: groups (evaluations, gradient) "
      f"{problem.groups} ({time.time() - start:.0f} s)", flush=True)
theta = tune._strongly_typed(tune.to_unconstrained(spec.tune))
whole = jax.make_jaxpr(problem._value_and_grad)(theta, problem.train_params)
print(f"fan-out batch of the whole gradient program: {sweep.lapack_fanout_batch(whole.jaxpr)} "
      f"({time.time() - start:.0f} s)")

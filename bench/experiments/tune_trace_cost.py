"""Tracing + lowering time of a built-in tuning's value_and_grad (issue 22, session 23: what the
memory-optimal segment's vjp trace adds), 2 scenarios x 0.05 s; from each tree for a before/after pair:

    PYTHONPATH=<tree> python3 bench/experiments/tune_trace_cost.py tune-sam-teleop forward
"""
import os
import sys
import time

import jax
import jax.numpy as jnp
import tomllib

from tdpa_jax.engines import tune

name, gradient = sys.argv[1], (sys.argv[2] if len(sys.argv) > 2 else "reverse")
raw = tomllib.loads(tune.builtin_tunes()[name].read_text())
raw = {**raw, "train": {**raw["train"], "scenarios": 2, "sim": {**raw["train"]["sim"], "duration": 0.05}},
       "holdout": {**raw["holdout"], "scenarios": 1}, "optimizer": {**raw["optimizer"], "gradient": gradient}}
spec, train, holdout = tune.parse_tune(raw, None)
problem = tune.Problem(spec, train, holdout)
theta = {k: jnp.asarray(v) for k, v in tune.to_unconstrained(spec.tune).items()}
t = time.perf_counter()
jax.jit(problem.value_and_grad).lower(theta)
print(f"{name} ({gradient} mode) from {os.path.dirname(tune.__file__)}: trace + lower {time.perf_counter() - t:.2f} s")

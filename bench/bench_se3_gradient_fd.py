"""Reverse-mode gradient of the SE(3) tuning objective (tune_se3) in k_R and K_T against central finite
differences at several step sizes, on ch3-6dof-hug's coupled-se3-compensator case (device slave, 800 ms RTT),
float64, for a few training-window lengths: where the two agree, a window is short enough to train on.

    python bench/bench_se3_gradient_fd.py [--seconds 2.5,3,4]
"""
import argparse
import os

parser = argparse.ArgumentParser()
parser.add_argument("--seconds", default="2.5,3,4")
args = parser.parse_args()
os.environ.setdefault("JAX_ENABLE_X64", "1")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from tdpa_jax import kinds
from tdpa_jax.engines import tune_se3  # noqa: E402

base = kinds.resolve_study("ch3-6dof-hug")
base = base.model_copy(update={"cases": [c for c in base.cases if c.name == "coupled-se3-compensator"]})
theta = {k: jnp.asarray(v) for k, v in tune_se3.to_unconstrained({"k_R": 0.02, "K_T": 0.02}).items()}
for seconds in [float(s) for s in args.seconds.split(",")]:
    groups, make_slave = tune_se3.study_problem(kinds.with_duration(base, seconds))
    indices, params, in_axes, cfg = groups[("coupled", False)]
    loss = tune_se3.batch_loss_fn(make_slave, cfg, in_axes, len(indices))
    _, grad = jax.jit(jax.value_and_grad(loss, has_aux=True))(theta, params)
    f = jax.jit(lambda th: loss(th, params)[0])
    for key in theta:
        fds = [float((f({**theta, key: theta[key] + h}) - f({**theta, key: theta[key] - h})) / (2 * h))
               for h in (1e-2, 1e-3, 1e-4, 1e-5)]
        print(f"{seconds:g} s  d/d theta_{key}: reverse mode {float(grad[key]):.4g}  central differences "
              f"h = 1e-2..1e-5: {', '.join(f'{x:.4g}' for x in fds)}", flush=True)

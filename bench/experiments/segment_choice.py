"""What ``scanning.memory_optimal_segment`` sees in a tuning's loop (issue 22 item 3, session 23): the carry's
bytes and one step's residual bytes per scenario, and the segment it picks, for the built-in tune-1dof-wall
at a given horizon.

    JAX_ENABLE_X64=0 python3 bench/experiments/segment_choice.py [SECONDS]    # default 20 (20000 steps)

Session 23, float32, 20 s: carry 6696 B, residuals 659 B, segment 451 (sqrt(steps) would be 141).
"""
import sys

import jax
import jax.numpy as jnp
import tomllib

from tdpa_jax.core import scanning
from tdpa_jax.engines import tune

seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 20.0
raw = tomllib.loads(tune.builtin_tunes()["tune-1dof-wall"].read_text())
raw = {**raw, "train": {**raw["train"], "scenarios": 4, "sim": {**raw["train"]["sim"], "duration": seconds}},
       "holdout": {**raw["holdout"], "scenarios": 1}, "optimizer": {**raw["optimizer"], "gradient": "reverse"}}
spec, train, holdout = tune.parse_tune(raw, None)
problem = tune.Problem(spec, train, holdout)
library_scan, seen = scanning.checkpointed_scan, {}


def probe(step, state, steps, segment=None, **options):
    residuals = jax.eval_shape(lambda s: jax.vjp(lambda x: step(x)[0], s)[1], state)
    seen.update(steps=steps, carry=scanning.tree_bytes(state), residuals=scanning.tree_bytes(residuals),
                segment=scanning.memory_optimal_segment(step, state, steps))
    return library_scan(step, state, steps, segment, **options)


scanning.checkpointed_scan = probe
theta = {k: jnp.asarray(v) for k, v in tune.to_unconstrained(spec.tune).items()}
jax.eval_shape(problem.value_and_grad, theta)  # traces the reverse-mode gradient once, computes nothing
print(f"{jnp.zeros(()).dtype}, {seconds} s: {seen['steps']} steps, "
      f"carry {seen['carry']} B, residuals {seen['residuals']} B a step (per scenario), segment {seen['segment']} "
      f"(sqrt(steps) {round(seen['steps'] ** 0.5)})")

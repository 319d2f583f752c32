"""Timing shared by the experiments that time one batched call (plant_step_parts.py, plant_solver_options.py)."""
import time

import jax
import numpy as np


def calls_per_s(jitted, args, batch: int, repeats: int):
    """(instance-calls/s, first output) of ``jitted(*args)`` for a batch of ``batch``: compiled once, called once
    to warm up, then the median of ``repeats`` calls."""
    compiled = jitted.lower(*args).compile()
    out = jax.block_until_ready(compiled(*args))
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        times.append(time.perf_counter() - start)
    return batch / float(np.median(times)), out

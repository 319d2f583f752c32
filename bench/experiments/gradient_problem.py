"""What the reverse-mode experiments share (``packed_residuals.py``, ``reverse_ops.py``): the built-in
``tune-1dof-wall`` objective shrunk to BATCH scenarios x SECONDS, and a median-of-three timer."""
import time

import jax
import jax.numpy as jnp
import numpy as np
import tomllib

from tdpa_jax.engines import tune


def tune_1dof_problem(batch: int, seconds: float, gradient: str = "reverse"):
    """(spec, training scenarios, holdout scenarios, start gains theta) of the shrunk objective."""
    raw = tomllib.loads(tune.builtin_tunes()["tune-1dof-wall"].read_text())
    r = {**raw, "train": {**raw["train"], "scenarios": batch, "sim": {**raw["train"]["sim"], "duration": seconds}},
         "holdout": {**raw["holdout"], "scenarios": 1}, "optimizer": {**raw["optimizer"], "gradient": gradient}}
    spec, train, holdout = tune.parse_tune(r, None)
    theta = {k: jnp.asarray(v) for k, v in tune.to_unconstrained(spec.tune).items()}
    return spec, train, holdout, theta


def timed(fn, *args) -> float:
    """Median seconds of three calls after a first (compile, warm-up)."""
    jax.block_until_ready(fn(*args))
    times = []
    for _ in range(3):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t)
    return float(np.median(times))


def pack_by_dtype(leaves):
    """(one flat array per dtype, the leaf indices of each, every leaf's shape): the layout ``unpack_by_dtype`` reverses."""
    groups: dict = {}
    for i, leaf in enumerate(leaves):
        groups.setdefault(jnp.result_type(leaf), []).append(i)
    shapes = [jnp.shape(leaf) for leaf in leaves]
    flats = tuple(jnp.concatenate([jnp.ravel(leaves[i]) for i in g]) for g in groups.values())
    return flats, groups, shapes


def unpack_by_dtype(flats, groups, shapes) -> list:
    """The leaves ``pack_by_dtype`` packed, in their order."""
    leaves = [None] * len(shapes)
    for flat, group in zip(flats, groups.values()):
        offset = 0
        for i in group:
            size = int(np.prod(shapes[i], dtype=int))
            leaves[i] = flat[offset:offset + size].reshape(shapes[i])
            offset += size
    return leaves

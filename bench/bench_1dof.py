"""Throughput of the ch3-1dof-wall loop: compile time and steady instance-steps/s at several batch
sizes (the study's nine cases tiled), no trajectory recorded, metrics accumulated on the fly.

    python bench/bench_1dof.py [--batches 9,1024,65536] [--steps 2000] [--precision float32|float64]
             [--json OUT.json]
"""
import argparse
import json
import os
import time

parser = argparse.ArgumentParser()
parser.add_argument("--batches", default="9,1024,65536")
parser.add_argument("--steps", type=int, default=2000)
parser.add_argument("--precision", choices=["float32", "float64"], default="float64")
parser.add_argument("--json", default=None)
args = parser.parse_args()
os.environ.setdefault("JAX_ENABLE_X64", "1" if args.precision == "float64" else "0")

import jax  # noqa: E402
import numpy as np  # noqa: E402

from tdpa_jax import config, scenario, teleop  # noqa: E402

study = config.resolve_study("ch3-1dof-wall")
base_params, base_axes = scenario.study_params(study)
cfg = scenario.loop_config(study, steps=args.steps, record_every=0)
rows = []
for batch in [int(b) for b in args.batches.split(",")]:
    # tile the nine cases up to `batch` (every leaf batched, as a sweep would be)
    idx = np.arange(batch) % len(study.cases)
    params = jax.tree_util.tree_map(
        lambda x, a: (x[idx] if a == 0 else np.broadcast_to(x, (batch,) + x.shape)), base_params, base_axes
    )
    params = jax.device_put(jax.tree_util.tree_map(np.asarray, params))
    axes = jax.tree_util.tree_map(lambda _: 0, base_axes, is_leaf=lambda x: x is None)
    t0 = time.perf_counter()
    compiled = teleop.batched_rollout.lower(cfg, params, axes).compile()
    t1 = time.perf_counter()
    jax.block_until_ready(compiled(params))
    times = []
    for _ in range(3):
        t2 = time.perf_counter()
        out = jax.block_until_ready(compiled(params))
        times.append(time.perf_counter() - t2)
    run = float(np.median(times))
    passive = bool(np.all(np.asarray(teleop.passivity_verdict(out[0])[1])))
    rows.append({"batch": batch, "steps": args.steps, "compile_s": t1 - t0, "run_s": run,
                 "instance_steps_per_s": batch * args.steps / run, "all_passive": passive})
    print(f"batch {batch:8d}  compile {t1 - t0:6.2f} s  run {run:8.4f} s  {batch * args.steps / run:10.3e} instance-steps/s  passive={passive}", flush=True)
info = {"device": str(jax.devices()[0]), "backend": jax.default_backend(), "jax": jax.__version__,
        "precision": args.precision, "rows": rows}
if args.json:
    with open(args.json, "w") as f:
        json.dump(info, f, indent=2)
print(json.dumps(info))

"""A float32 sweep's chunk program against a float64 one in the same process (issue 22 item 1, session 20):
before 895c6e7 the float32 one ran float64 arithmetic (the parameters cast back to jax's default float).

    python3 bench/experiments/sweep_precision.py [--config mc-1dof-stability] [--scenarios 4096] [--duration 1]
                                                 [--repeats 4] [--json OUT]

Both ChunkRunners compile first; then each runs the same chunk ``--repeats`` times, interleaved; medians.
"""
import argparse
import json
import os
import time

os.environ.setdefault("JAX_ENABLE_X64", "1")  # as the CLI runs sweeps
parser = argparse.ArgumentParser()
parser.add_argument("--config", default="mc-1dof-stability")
parser.add_argument("--scenarios", type=int, default=4096)
parser.add_argument("--duration", type=float, default=1.0)
parser.add_argument("--repeats", type=int, default=4)
parser.add_argument("--json", default=None)
args = parser.parse_args()

import jax  # noqa: E402
import numpy as np  # noqa: E402

from tdpa_jax.engines.sampling import load_sweep  # noqa: E402
from tdpa_jax.engines.sweep import ChunkRunner  # noqa: E402

sweep = load_sweep(args.config)
sweep = sweep.model_copy(update={"scenarios": args.scenarios, "chunk_size": args.scenarios,
                                 "sim": sweep.sim.model_copy(update={"duration": args.duration})})
runners = {p: ChunkRunner(sweep, precision=p) for p in ("float64", "float32")}
ids = np.arange(args.scenarios)
tables = {p: r.run(ids) for p, r in runners.items()}  # compiles
times = {p: [] for p in runners}
for _ in range(args.repeats):
    for p, r in runners.items():
        t0 = time.perf_counter()
        r.run(ids)
        times[p].append(time.perf_counter() - t0)
row = {"config": args.config, "scenarios": args.scenarios, "steps": runners["float32"].steps,
       "device": str(jax.devices()[0]), "seconds": times,
       **{f"{p}_instance_steps_per_s": args.scenarios * r.steps / float(np.median(times[p])) for p, r in runners.items()},
       "fraction_passive": {p: float(t["passive"].mean()) for p, t in tables.items() if "passive" in t}}
row["float32_over_float64_throughput"] = row["float32_instance_steps_per_s"] / row["float64_instance_steps_per_s"]
print(json.dumps(row, indent=1))
if args.json:
    with open(args.json, "w") as f:
        json.dump(row, f, indent=2)

"""The figures of a 10^6-scenario mc-1dof-stability sweep, built and encoded as ``finalize`` does, per tree
(fresh process each, interleaved; issue 22 item 1, session 20).

    python3 bench/experiments/sweep_figures.py --trees OLD,. [--repeats 4] [--scenarios 1000000]

The table: the sweep's own draws (``sampling.sample``) with synthetic metrics (drift rising with the RTT, force
with the loss), so the maps have structure. Prints each tree's seconds per repeat (the first includes fonts).
"""
import argparse
import os
import subprocess
import sys

CHILD = r"""
import os, sys, time
os.environ.setdefault("JAX_ENABLE_X64", "1")
import numpy as np, pandas as pd
from tdpa_jax.engines import sampling, sweep as se
from tdpa_jax.io import plots
from tdpa_jax.io.config import parse_overrides
n, repeats = int(sys.argv[1]), int(sys.argv[2])
spec = sampling.load_sweep("mc-1dof-stability", overrides=parse_overrides([f"scenarios={n}", "chunk_size=131072"]))
values, _ = sampling.sample(spec, np.arange(n))
df = pd.DataFrame({k: v for k, v in values.items()})
rng = np.random.default_rng(0)
df["drift_rms"] = 1e-3 * (1 + df["rtt_ms"] / 100) * (1 + rng.random(n))
df["peak_slave_force"] = 0.5 + 3 * df["channel.forward.loss"] + rng.random(n)
df["min_passivity_margin"] = 10.0 ** rng.uniform(-12, -2, n)
df["passive"] = True
times = []
for _ in range(repeats):
    t0 = time.perf_counter()
    encoded = {k: plots.encode(f) for k, f in se.map_figures(df, spec.kind, spec.axes, spec.params, spec.sim.model_dump()).items()}
    times.append(time.perf_counter() - t0)
print(se.__file__, " ".join(f"{t:.2f}" for t in times))
"""

parser = argparse.ArgumentParser()
parser.add_argument("--trees", required=True)
parser.add_argument("--repeats", type=int, default=4)
parser.add_argument("--scenarios", type=int, default=1_000_000)
args = parser.parse_args()
for _ in range(2):
    for tree in args.trees.split(","):
        env = {**os.environ, "PYTHONPATH": os.path.abspath(tree)}
        out = subprocess.run([sys.executable, "-c", CHILD, str(args.scenarios), str(args.repeats)], env=env,
                             capture_output=True, text=True, check=True, cwd="/")
        print(out.stdout.strip().splitlines()[-1], flush=True)

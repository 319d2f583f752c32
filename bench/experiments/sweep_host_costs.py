"""The host's share of a chunked sweep (issue 22 item 1, session 18): the 10^6-scenario mc-1dof-stability
command with its loop shortened to 2 steps, so that what is left is host work.

    python3 bench/experiments/sweep_host_costs.py [--out DIR] [--scenarios 1000000] [--chunk-size 131072]

Runs the sweep into DIR (the CLI's runner: timing in summary.json), then times one chunk's pieces
(the first chunk's collect; sampling, parameters, device_put, the 2-step run, collecting, its Parquet file;
float32, twice) and
``finalize``'s (reading the chunks with Arrow as ``sweep.read_results`` does and with a pandas concat,
writing results.parquet, the quantiles, building and encoding the figures).
"""
import argparse
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("JAX_ENABLE_X64", "1")
parser = argparse.ArgumentParser()
parser.add_argument("--out", default=None)
parser.add_argument("--scenarios", type=int, default=1_000_000)
parser.add_argument("--chunk-size", type=int, default=131072)
args = parser.parse_args()

import jax  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import pyarrow.parquet as pq  # noqa: E402

from tdpa_jax.engines import sampling, sweep as sweep_engine  # noqa: E402
from tdpa_jax.io import plots  # noqa: E402
from tdpa_jax.io.config import parse_overrides  # noqa: E402

out = Path(args.out or tempfile.mkdtemp(prefix="sweep-host-")) / "sweep"
spec = sampling.load_sweep("mc-1dof-stability", overrides=parse_overrides(
    [f"scenarios={args.scenarios}", f"chunk_size={args.chunk_size}", "sim.duration=0.002"]))
t0 = time.perf_counter()
summary = sweep_engine.run_sweep(spec, out, progress=False)
timing = summary["timing"]
print(f"sweep: {time.perf_counter() - t0:.1f} s with finalize; compile {timing['compile_s']:.1f} s, "
      f"chunk loop {timing['run_s']:.1f} s")

runner = sweep_engine.ChunkRunner(spec, precision="float32")
ids = np.arange(args.chunk_size)
pending = runner.submit(ids)  # compiles the chunk program (and, since session 22, the verdicts)
jax.block_until_ready(pending[2])
t_first = time.perf_counter()
runner.collect(pending)
print(f"first collect: {time.perf_counter() - t_first:.3f} s (the chunk already computed)")
for _ in range(2):
    t = [time.perf_counter()]
    values, keys = sampling.sample(spec, ids)
    t.append(time.perf_counter())
    host = runner.program.params(values, keys)
    t.append(time.perf_counter())
    params = jax.block_until_ready(jax.device_put(runner._device_params(host), runner.sharding))
    t.append(time.perf_counter())
    pending = (ids, values, [jax.block_until_ready(runner.compiled(params))])
    t.append(time.perf_counter())
    table = runner.collect(pending)
    t.append(time.perf_counter())
    pq.write_table(sweep_engine._to_arrow(table, {"results_hash": "x", "first": 0, "stop": 1}), out / "probe.parquet")
    t.append(time.perf_counter())
    d = np.diff(t)
    print("one chunk: sampling %.3f, parameters %.3f, device_put %.3f, run (2 steps) %.3f, collect %.3f, "
          "Parquet %.3f s" % tuple(d))

files = [sweep_engine._chunk_path(out, c) for c in range(-(-spec.scenarios // spec.chunk_size))]
t = [time.perf_counter()]
df = sweep_engine.read_results(out, spec)
t.append(time.perf_counter())
pd.concat([pd.read_parquet(f) for f in files], ignore_index=True)
t.append(time.perf_counter())
df.to_parquet(out / "merged.parquet", index=False)
t.append(time.perf_counter())
sweep_engine.aggregate(df, spec)
t.append(time.perf_counter())
figures = sweep_engine.map_figures(df, spec.kind, spec.axes, spec.params, spec.sim.model_dump())
t.append(time.perf_counter())
for fig in figures.values():
    plots.encode(fig)
t.append(time.perf_counter())
print("finalize: read (Arrow) %.2f, read (pandas concat) %.2f, results.parquet %.2f, quantiles %.2f, "
      "figures %.2f, PNG %.2f s" % tuple(np.diff(t)))

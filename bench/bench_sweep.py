"""Sweep throughput and the overhead of chunking and writing, against one in-memory batch.

    python bench/bench_sweep.py [--config mc-1dof-stability] [--quick] [--precision float32|float64]
                                [--scenarios N] [--json OUT.json]

Runs the sweep (any kind) with the runner (chunks, Parquet writes, manifest, summary, plots) into a
temporary directory, then the same scenarios as one in-memory batch (one compiled chunk of size N,
nothing written), and reports both (compile excluded), their throughput ratio
(``chunked_over_in_memory_throughput``: 1 means chunking costs nothing) and the host's time to
build one chunk's parameters (``--case-by-case``: also on the SE(3) kinds' per-scenario path).
``--duration`` shortens the scenarios.
"""
import argparse
import json
import os
import tempfile
import time

parser = argparse.ArgumentParser()
parser.add_argument("--config", default="mc-1dof-stability")
parser.add_argument("--quick", action="store_true")
parser.add_argument("--precision", choices=["float32", "float64"], default="float64")
parser.add_argument("--scenarios", type=int, default=None)
parser.add_argument("--chunk-size", type=int, default=None)
parser.add_argument("--duration", type=float, default=None, help="override sim.duration [s]")
parser.add_argument("--case-by-case", action="store_true",
                    help="also time one chunk's parameters built case by case (the SE(3) kinds' fallback path)")
parser.add_argument("--json", default=None)
args = parser.parse_args()
os.environ.setdefault("JAX_ENABLE_X64", "1")

from tdpa_jax import cli  # noqa: E402
from tdpa_jax.engines.sampling import load_sweep  # noqa: E402

sweep = load_sweep(args.config, quick=args.quick)
if sweep.study_kind().mjx:
    cli._unfused_cpu_compilation()  # as the CLI does on a CPU-only machine (never on a GPU); nothing computed yet

import jax  # noqa: E402
import numpy as np  # noqa: E402

from tdpa_jax.engines.sweep import ChunkRunner, run_sweep  # noqa: E402

update = {k: v for k, v in (("scenarios", args.scenarios), ("chunk_size", args.chunk_size)) if v}
if args.duration:
    update["sim"] = sweep.sim.model_copy(update={"duration": args.duration})
sweep = sweep.model_copy(update=update)
with tempfile.TemporaryDirectory() as d:
    t0 = time.perf_counter()
    summary = run_sweep(sweep, os.path.join(d, "out"), progress=False, precision=args.precision)
    total = time.perf_counter() - t0
chunked = summary["timing"]
runner = ChunkRunner(sweep, chunk_size=sweep.scenarios, precision=args.precision)
ids = np.arange(sweep.scenarios)
t0 = time.perf_counter()
runner.run(ids)  # compile
in_memory_first_s = time.perf_counter() - t0
t0 = time.perf_counter()
table = runner.run(ids)
single = time.perf_counter() - t0
t0 = time.perf_counter()
runner.params(ids[: sweep.chunk_size])
host_params_s = time.perf_counter() - t0
steps = runner.steps
case_by_case_s = None
if args.case_by_case:
    from tdpa_jax.engines.sampling import sample, sweep_study

    slow = sweep.study_kind().sweep.program(sweep, sweep_study(sweep), vectorise=False)
    values, keys = sample(sweep, ids[: sweep.chunk_size])
    t0 = time.perf_counter()
    slow.params(values, keys)
    case_by_case_s = time.perf_counter() - t0
row = {
    "config": args.config, "quick": args.quick, "scenarios": sweep.scenarios, "chunk_size": sweep.chunk_size,
    "steps": steps, "precision": args.precision, "device": str(jax.devices()[0]), "device_count": len(jax.devices()),
    "chunked_run_s": chunked["run_s"], "chunked_compile_s": chunked["compile_s"], "chunked_total_s_with_finalize": total,
    "chunked_scenarios_per_s": chunked["scenarios_per_s"], "chunked_instance_steps_per_s": chunked["instance_steps_per_s"],
    "in_memory_run_s": single, "in_memory_scenarios_per_s": sweep.scenarios / single,
    "in_memory_instance_steps_per_s": sweep.scenarios * steps / single,
    "in_memory_first_call_s": in_memory_first_s, "host_params_one_chunk_s": host_params_s,
    "host_params_one_chunk_case_by_case_s": case_by_case_s,
    "chunked_over_in_memory_throughput": single / chunked["run_s"], "chunking_overhead_ratio": chunked["run_s"] / single, "fraction_passive": summary["fraction_passive"],
    "kind": sweep.kind,
}
for k, v in row.items():
    print(f"{k:32s} {v}")
if args.json:
    with open(args.json, "w") as f:
        json.dump(row, f, indent=2)

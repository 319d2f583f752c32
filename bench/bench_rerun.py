"""What a rerun pays, as a user's shell sees it (issue 22 item 4): one CLI command three times in fresh
processes sharing a new compilation cache folder:

1. cold: nothing cached (the first run);
2. warm: XLA's executables and the lowered programs (``traces/``) both cached: a rerun today;
3. XLA only: ``traces/`` deleted first, so the program is traced again and only XLA's compilation is
   skipped: what a rerun paid before the trace cache (``io.trace_cache``).

    python bench/bench_rerun.py "run ch5-sam-teleop --no-figures" [--json OUT.json]
    python bench/bench_rerun.py "sweep mc-sam-wbc --quick --no-progress"

``--out`` and ``--compilation-cache`` are added to the command (a new folder each run). Reports each run's
``compile_s`` and ``timing.trace_cache`` from its summary.json, the process's wall time, and whether the
three runs' per-case (or per-scenario) results are identical.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

parser = argparse.ArgumentParser()
parser.add_argument("command", help="a tdpa-jax command line without --out and --compilation-cache")
parser.add_argument("--json", default=None)
args = parser.parse_args()

work = Path(tempfile.mkdtemp(prefix="bench-rerun-"))
cache = work / "cache"
rows = []
for attempt in ("cold", "warm", "xla-only"):
    if attempt == "xla-only":
        shutil.rmtree(cache / "traces", ignore_errors=True)
    out = work / attempt
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "tdpa_jax", *args.command.split(), "--out", str(out),
                           "--compilation-cache", str(cache)], capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        sys.exit(f"{attempt}: failed\n{proc.stderr[-3000:]}")
    summary = json.loads((out / "summary.json").read_text())
    timing = summary.get("timing", {})
    table = out / "results.parquet" if (out / "results.parquet").exists() else None
    results = table.read_bytes() if table else json.dumps(summary.get("cases"), sort_keys=True).encode()
    if table:  # the Parquet file's metadata may differ; compare the numbers
        import pandas as pd

        results = pd.read_parquet(table).to_csv().encode()
    rows.append({"command": args.command, "attempt": attempt, "compile_s": timing.get("compile_s"),
                 "run_s": timing.get("run_s"), "trace_cache": timing.get("trace_cache"), "process_wall_s": wall,
                 "results_sha256": hashlib.sha256(results).hexdigest()[:16]})
    print(f"{attempt:9s} compile {timing.get('compile_s', float('nan')):7.1f} s  run {timing.get('run_s', float('nan')):7.2f} s  "
          f"process {wall:7.1f} s  trace cache {timing.get('trace_cache')}  results {rows[-1]['results_sha256']}", flush=True)
print("results identical across the three runs:", len({r["results_sha256"] for r in rows}) == 1)
if args.json:
    Path(args.json).write_text(json.dumps(rows, indent=2))
shutil.rmtree(work, ignore_errors=True)

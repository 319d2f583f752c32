"""The default study end to end, warm (issue 22 item 4: <= 5 s): ``tdpa-jax`` as a user types it, each
repeat a fresh process with the compilation cache already filled, in three variants in the same run:
no figures, figures drawn in one process, and figures drawn by the CLI's default number of processes
(one per CPU, ``io.figure_workers``). Reports the median and range of the wall times.

    python bench/bench_default_study.py [--repeats 5] [--study ch3-1dof-wall] [--json OUT.json]
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

parser = argparse.ArgumentParser()
parser.add_argument("--study", default="ch3-1dof-wall")
parser.add_argument("--repeats", type=int, default=5)
parser.add_argument("--json", default=None)
args = parser.parse_args()

# the CLI in a fresh interpreter; `-c` has no __main__ file, so the spawned figure workers need none
ONE_PROCESS = "import sys, tdpa_jax.cli as c; c._figure_workers = lambda: 1; sys.exit(c.main(sys.argv[1:]))"
DEFAULT = "import sys, tdpa_jax.cli as c; sys.exit(c.main(sys.argv[1:]))"
variants = {"no figures": (DEFAULT, ["--no-figures"]), "figures, one process": (ONE_PROCESS, []),
            "figures, default processes": (DEFAULT, [])}

with tempfile.TemporaryDirectory() as tmp:
    def once(code, extra):
        start = time.perf_counter()
        subprocess.run([sys.executable, "-c", code, "run", args.study, "--out", os.path.join(tmp, "run"), "-q", *extra],
                       check=True)
        return time.perf_counter() - start

    once(DEFAULT, [])  # fills the compilation cache
    walls = {name: [] for name in variants}
    for _ in range(args.repeats):  # interleaved, so that a busy spell of the machine hits every variant alike
        for name, (code, extra) in variants.items():
            walls[name].append(once(code, extra))

cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
result = {"study": args.study, "cpus": cpus, "repeats": args.repeats,
          "wall_s": {name: {"median": statistics.median(w), "min": min(w), "max": max(w)} for name, w in walls.items()}}
for name, w in result["wall_s"].items():
    print(f"{args.study} warm, {name}: median {w['median']:.2f} s (min {w['min']:.2f}, max {w['max']:.2f}) on {cpus} CPUs")
if args.json:
    with open(args.json, "w") as f:
        json.dump(result, f, indent=1)

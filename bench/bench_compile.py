"""Compile times of the built-in studies (issue 9 (d)): each study in a fresh process (a cold compile, as a
user's first run sees it), through the CLI's own runner, without figures; the compile and run seconds the
runner measures (AOT ``lower().compile()``, then one run), summed over a study's compiled groups.

    python bench/bench_compile.py [--studies ch3-1dof-wall,ch3-3dof,...] [--json OUT.json]

The SAM studies (ch4-wbc, ch5-sam-teleop, sam-delay-sweep) take minutes each on a CPU.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time

ALL = "ch3-1dof-wall,ch3-3dof,ch3-6dof-hug,ch4-wbc,ch5-sam-teleop,sam-delay-sweep"
parser = argparse.ArgumentParser()
parser.add_argument("--studies", default=ALL)
parser.add_argument("--json", default=None)
parser.add_argument("--one", default=None, help=argparse.SUPPRESS)  # child process: run one study, print timing
args = parser.parse_args()

if args.one:
    import os

    os.environ.setdefault("JAX_ENABLE_X64", "1")  # the CLI's default precision (float64)
    from tdpa_jax import cli, kinds

    study = kinds.resolve_study(args.one)
    run = cli.study_runner(study)  # before jax is imported (XLA flags for the MJX kinds on a CPU)
    import jax

    result = run(study, None, figures=False, progress=lambda *_: None)
    print(json.dumps({"study": args.one, "backend": jax.default_backend(), "device": str(jax.devices()[0]),
                      "jax": jax.__version__, "cases": len(study.cases), **result["timing"]}))
    sys.exit(0)

rows = []
for name in args.studies.split(","):
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, __file__, "--one", name], capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        print(f"{name}: failed\n{proc.stderr[-2000:]}", flush=True)
        continue
    row = json.loads(proc.stdout.strip().splitlines()[-1]) | {"process_wall_s": wall}
    rows.append(row)
    print(f"{name:18s} compile {row['compile_s']:7.1f} s  run {row['run_s']:7.2f} s  process {wall:7.1f} s  "
          f"({row['backend']})", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=2)

"""Compile times of the built-in studies (issue 9 (d)): each study in a fresh process (a cold compile, as a
user's first run sees it), through the CLI's own runner, without figures; the compile and run seconds the
runner measures (AOT ``lower().compile()``, then one run), summed over a study's compiled groups.

    python bench/bench_compile.py [--studies ch3-1dof-wall,ch3-3dof,...] [--json OUT.json]
    python bench/bench_compile.py --studies ch5-sam-teleop --cache [--xla-flags "..."]   # first and second compile

``--cache``: each study twice in fresh processes sharing a new persistent compilation cache folder, set
up as the CLI does (every program kept): the first compile, then the second (what a rerun pays: tracing,
lowering and reading XLA's executable back). ``--xla-flags``: added to the children's XLA_FLAGS (the MJX
kinds also get the CLI's fusion-off flag on a CPU, as there).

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
parser.add_argument("--cache", action="store_true", help="first and second compile with a persistent cache")
parser.add_argument("--xla-flags", default="", help="added to the children's XLA_FLAGS")
parser.add_argument("--one", default=None, help=argparse.SUPPRESS)  # child process: run one study, print timing
args = parser.parse_args()

if args.one:
    import os

    os.environ.setdefault("JAX_ENABLE_X64", "1")  # the CLI's default precision (float64)
    from tdpa_jax import cli, kinds

    study = kinds.resolve_study(args.one)
    run = cli.study_runner(study)  # before jax is imported (XLA flags for the MJX kinds on a CPU)
    import jax

    if os.environ.get("BENCH_CACHE_DIR"):  # the CLI's cache settings (cli._compilation_cache)
        cli._compilation_cache(os.environ["BENCH_CACHE_DIR"])

    result = run(study, None, figures=False, progress=lambda *_: None)
    import hashlib

    # the rows' numbers, so that runs (traced, read back from the trace cache, older code) can be compared
    digest = hashlib.sha256(json.dumps(result["cases"], sort_keys=True, default=str).encode()).hexdigest()
    print(json.dumps({"study": args.one, "backend": jax.default_backend(), "device": str(jax.devices()[0]),
                      "jax": jax.__version__, "cases": len(study.cases), "cases_sha256": digest[:16], **result["timing"]}))
    sys.exit(0)

import os
import tempfile

rows = []
env = dict(os.environ)
if args.xla_flags:
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " " + args.xla_flags).strip()
for name in args.studies.split(","):
    cache = tempfile.mkdtemp(prefix="bench-compile-cache-") if args.cache else None
    for attempt in (["first", "second"] if args.cache else ["cold"]):
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, __file__, "--one", name], capture_output=True, text=True,
                              env={**env, **({"BENCH_CACHE_DIR": cache} if cache else {})})
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            print(f"{name}: failed\n{proc.stderr[-2000:]}", flush=True)
            break
        row = json.loads(proc.stdout.strip().splitlines()[-1]) | {"process_wall_s": wall, "compile": attempt,
                                                                   "xla_flags": args.xla_flags}
        rows.append(row)
        print(f"{name:18s} {attempt:6s} compile {row['compile_s']:7.1f} s  run {row['run_s']:7.2f} s  "
              f"process {wall:7.1f} s  ({row['backend']}; trace cache {row.get('trace_cache', '-')}; "
              f"rows {row['cases_sha256']})", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=2)

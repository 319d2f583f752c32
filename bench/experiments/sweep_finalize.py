"""A chunked sweep's host remainder (issue 22 item 1): the 10^6-scenario mc-1dof-stability sweep with its loop
shortened to 2 steps, run through ``run_sweep`` in a fresh process per tree, interleaved; what is not compile
and not the chunk loop is ``finalize`` (merging, results.parquet, summary.json, figures) and the directory's setup;
``aggregate_s`` times summary.json's statistics (``sweep.aggregate``) alone on the merged table afterwards.

    python3 bench/experiments/sweep_finalize.py --trees OLD,. [--repeats 3] [--scenarios 1000000] [--json OUT]

OLD: a checkout's root (``git worktree add /tmp/old REV``); each run imports tdpa_jax from its tree. The
results.parquet and summary.json (without its timing) of each tree's first run are compared.
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile

CHILD = r"""
import json, os, sys, time
os.environ.setdefault("JAX_ENABLE_X64", "1")
from tdpa_jax.engines import sampling, sweep
from tdpa_jax.io.config import parse_overrides
spec = sampling.load_sweep("mc-1dof-stability", overrides=parse_overrides(
    [f"scenarios={sys.argv[2]}", "chunk_size=131072", "sim.duration=0.002"]))
t0 = time.perf_counter()
summary = sweep.run_sweep(spec, sys.argv[1], progress=False)
total = time.perf_counter() - t0
t = summary["timing"]
df = sweep.read_results(sys.argv[1], spec)
t1 = time.perf_counter()
sweep.aggregate(df, spec)  # summary.json's statistics alone, on the merged table
print(json.dumps({"total_s": total, "compile_s": t["compile_s"], "run_s": t["run_s"],
                  "finalize_s": total - t["compile_s"] - t["run_s"], "aggregate_s": time.perf_counter() - t1,
                  "tdpa_jax": sweep.__file__}))
"""

parser = argparse.ArgumentParser()
parser.add_argument("--trees", required=True)
parser.add_argument("--repeats", type=int, default=3)
parser.add_argument("--scenarios", type=int, default=1_000_000)
parser.add_argument("--json", default=None)
args = parser.parse_args()
trees = [os.path.abspath(t) for t in args.trees.split(",")]
rows, first = [], {}
with tempfile.TemporaryDirectory() as tmp:
    for r in range(args.repeats):
        for i, tree in enumerate(trees):
            out = os.path.join(tmp, f"t{i}-r{r}")
            env = {**os.environ, "PYTHONPATH": tree}
            res = subprocess.run([sys.executable, "-c", CHILD, out, str(args.scenarios)], env=env, cwd=tmp,
                                 capture_output=True, text=True, check=True)
            row = {"tree": tree, "repeat": r, **json.loads(res.stdout.strip().splitlines()[-1])}
            rows.append(row)
            first.setdefault(i, out)
            print(json.dumps(row), flush=True)
    import pandas as pd

    frames = [pd.read_parquet(os.path.join(first[i], "results.parquet")) for i in range(len(trees))]
    summaries = [json.load(open(os.path.join(first[i], "summary.json"))) for i in range(len(trees))]
    for s in summaries:
        s.pop("timing")
    same = {"results_parquet": all(f.equals(frames[0]) for f in frames), "summary": all(s == summaries[0] for s in summaries)}
    print(same)
if args.json:
    with open(args.json, "w") as f:
        json.dump({"rows": rows, "identical": same}, f, indent=2)

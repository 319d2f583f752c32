"""How often a tuning compiles, and what it costs: ``tdpa-jax tune NAME --quick`` (``--no-quick``: the full config) from scratch (no persistent
compilation cache) in a fresh process per run, interleaved over source trees for before/after pairs.

    python3 bench/bench_tune_compiles.py --configs tune-1dof-wall,tune-6dof-hug --trees OLD_TREE,. --repeats 2

Per run: the wall time, the number of XLA compilations that took over a second (the rollout programs;
counted from JAX_LOG_COMPILES, so independent of the machine's load) with their names and total seconds,
and the tuned gains. A tree is a folder holding a ``tdpa_jax`` package (a checkout, or ``git worktree add``
of an older commit); it goes first on PYTHONPATH.
"""
import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

COMPILE = re.compile(r"Finished XLA compilation of (\S+) in ([0-9.]+) s")


def one_run(tree: Path, config: str, precision: str, quick: bool = True) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "tune"
        env = dict(os.environ, PYTHONPATH=str(tree.resolve()), JAX_LOG_COMPILES="1", JAX_PLATFORMS="cpu")
        cmd = [sys.executable, "-m", "tdpa_jax", "tune", config, *(["--quick"] if quick else []), "--no-compilation-cache",
               "--no-progress", "--precision", precision, "--out", str(out)]
        start = time.perf_counter()
        proc = subprocess.run(cmd, cwd=tmp, env=env, capture_output=True, text=True)
        wall = time.perf_counter() - start
        if proc.returncode:
            raise SystemExit(f"{tree} {config}: exit {proc.returncode}\n{proc.stderr[-3000:]}")
        summary = json.loads((out / "summary.json").read_text())
    big = [(name, float(s)) for name, s in COMPILE.findall(proc.stderr) if float(s) > 1.0]
    return {"tree": str(tree), "config": config, "wall_s": wall, "compiles_over_1s": len(big),
            "compile_s": sum(s for _, s in big), "programs": sorted({name for name, _ in big}),
            "tuned_gains": summary["tuned_gains"], "timing": summary.get("timing")}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--configs", default="tune-1dof-wall,tune-6dof-hug")
    parser.add_argument("--trees", default=".", help="comma-separated folders holding a tdpa_jax package")
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--precision", default="float64", choices=["float64", "float32"])
    parser.add_argument("--no-quick", action="store_true", help="the full configs, not their [quick] variants")
    parser.add_argument("--json", help="write every run's record here")
    args = parser.parse_args()
    rows = []
    for config in args.configs.split(","):
        for repeat in range(args.repeats):
            for tree in map(Path, args.trees.split(",")):  # interleaved: the machine's drift hits both alike
                row = one_run(tree, config, args.precision, not args.no_quick)
                rows.append(row)
                print(f"{config:18s} {str(tree):24s} run {repeat + 1}: {row['wall_s']:6.1f} s wall, "
                      f"{row['compiles_over_1s']:2d} compilations over 1 s ({row['compile_s']:5.1f} s), "
                      f"gains {row['tuned_gains']}", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    main()

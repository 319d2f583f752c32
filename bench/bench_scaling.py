"""Multi-device scaling of the sweep runner: the same sweep on 1, 2, 4 (8) devices of one host.

    python bench/bench_scaling.py [--config mc-1dof-stability] [--devices 1,2,4] [--scenarios N]
                                  [--chunk-size C] [--precision float32] [--json OUT.json]

Each device count runs in its own process (the device count is fixed at process start); on a CPU
machine the devices are forced with XLA_FLAGS=--xla_force_host_platform_device_count=N, on a GPU
host CUDA_VISIBLE_DEVICES selects the first N cards. Reports scenarios/s, scaling efficiency
(throughput on N / (N x throughput on 1)) and whether every results table equals the 1-device one.
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

parser = argparse.ArgumentParser()
parser.add_argument("--config", default="mc-1dof-stability")
parser.add_argument("--devices", default="1,2,4")
parser.add_argument("--scenarios", type=int, default=None)
parser.add_argument("--chunk-size", type=int, default=None)
parser.add_argument("--duration", type=float, default=None)
parser.add_argument("--precision", choices=["float32", "float64"], default="float64")
parser.add_argument("--platform", choices=["cpu", "gpu"], default=None, help="default: gpu if nvidia-smi works")
parser.add_argument("--json", default=None)
parser.add_argument("--worker", type=int, default=None, help=argparse.SUPPRESS)
parser.add_argument("--out", default=None, help=argparse.SUPPRESS)
args = parser.parse_args()

if args.worker is not None:  # one device count, in a fresh process
    os.environ.setdefault("JAX_ENABLE_X64", "1")
    import jax

    from tdpa_jax.engines.sampling import load_sweep
    from tdpa_jax.engines.sweep import run_sweep

    sweep = load_sweep(args.config)
    update = {k: v for k, v in (("scenarios", args.scenarios), ("chunk_size", args.chunk_size)) if v}
    if args.duration:
        update["sim"] = sweep.sim.model_copy(update={"duration": args.duration})
    sweep = sweep.model_copy(update=update)
    assert len(jax.devices()) == args.worker, jax.devices()
    summary = run_sweep(sweep, args.out, progress=False, precision=args.precision)
    print(json.dumps({**summary["timing"], "devices": args.worker, "device_kind": jax.devices()[0].device_kind}))
    sys.exit(0)

platform = args.platform or ("gpu" if subprocess.run(["nvidia-smi"], capture_output=True).returncode == 0 else "cpu")
rows, tables = [], {}
import pandas as pd  # noqa: E402

with tempfile.TemporaryDirectory() as tmp:
    for n in [int(x) for x in args.devices.split(",")]:
        env = dict(os.environ)
        if platform == "cpu":
            env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={n}"
            env["JAX_PLATFORMS"] = "cpu"
        else:
            env["CUDA_VISIBLE_DEVICES"] = ",".join(str(i) for i in range(n))
        out = Path(tmp) / f"dev{n}"
        cmd = [sys.executable, __file__, "--worker", str(n), "--out", str(out), "--config", args.config,
               "--precision", args.precision]
        for flag, val in (("--scenarios", args.scenarios), ("--chunk-size", args.chunk_size), ("--duration", args.duration)):
            if val:
                cmd += [flag, str(val)]
        res = subprocess.run(cmd, env=env, capture_output=True, text=True)
        if res.returncode != 0:
            print(res.stderr[-3000:])
            rows.append({"devices": n, "error": res.stderr[-500:]})
            continue
        row = json.loads(res.stdout.strip().splitlines()[-1])
        tables[n] = pd.read_parquet(out / "results.parquet")
        rows.append(row)
base = next((r for r in rows if r.get("devices") == 1 and "scenarios_per_s" in r), None)
for r in rows:
    if "scenarios_per_s" in r and base:
        r["efficiency"] = r["scenarios_per_s"] / (r["devices"] * base["scenarios_per_s"])
        r["identical_to_1_device"] = bool(tables[r["devices"]].equals(tables[1]))
print(f"platform {platform}, config {args.config}, precision {args.precision}")
print(f"{'devices':>7} {'scenarios/s':>12} {'inst-steps/s':>13} {'efficiency':>10} {'identical':>9}")
for r in rows:
    if "scenarios_per_s" in r:
        print(f"{r['devices']:7d} {r['scenarios_per_s']:12.4g} {r['instance_steps_per_s']:13.4g} "
              f"{r.get('efficiency', float('nan')):10.3f} {str(r.get('identical_to_1_device')):>9}")
    else:
        print(f"{r['devices']:7d} failed")
if args.json:
    Path(args.json).write_text(json.dumps({"platform": platform, "config": args.config, "rows": rows}, indent=2))

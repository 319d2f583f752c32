"""Throughput of the ch3-1dof-wall loop: compile time and steady instance-steps/s at several batch
sizes (the study's nine cases tiled), no trajectory recorded, metrics accumulated on the fly.

    python bench/bench_1dof.py [--batches 9,1024,65536] [--steps 2000] [--precision float32|float64]
             [--jitter-ms J] [--loss P] [--gilbert] [--max-delay-ms D] [--rtt-ms R,R,..]
             [--hlo FILE] [--profile DIR] [--unroll N] [--json OUT.json]

``--jitter-ms``/``--loss``/``--gilbert`` make every case's channel jittery and lossy (both directions;
Gilbert-Elliott bursts with ``--gilbert``), the issue-9 "full-featured" loop; ``--max-delay-ms`` sets
the ring size (ring slots = max delay in steps + 1), ``--rtt-ms`` replaces the study's delay grid.
Each row also reports the memory-traffic floor: the bytes one instance-step must move at the least
(the loop carry without the ring buffers read and written once, the parameters read once, and one
32-byte sector per ring row touched), and the throughput that floor allows at ``--bandwidth-gbs``.
"""
import argparse
import contextlib
import json
import os
import time

parser = argparse.ArgumentParser()
parser.add_argument("--batches", default="9,1024,65536")
parser.add_argument("--steps", type=int, default=2000)
parser.add_argument("--precision", choices=["float32", "float64"], default="float64")
parser.add_argument("--jitter-ms", type=float, default=0.0)
parser.add_argument("--loss", type=float, default=0.0)
parser.add_argument("--gilbert", action="store_true", help="Gilbert-Elliott loss (p_gb 0.01, p_bg 0.2, loss_bad 0.8)")
parser.add_argument("--max-delay-ms", type=float, default=None)
parser.add_argument("--rtt-ms", default=None)
parser.add_argument("--bandwidth-gbs", type=float, default=3350.0, help="H100 SXM HBM3: 3350 GB/s")
parser.add_argument("--hlo", default=None, help="write the optimised HLO of the last batch's program here")
parser.add_argument("--profile", default=None, help="trace one run of the last batch into this folder (perfetto json)")
parser.add_argument("--unroll", type=int, default=None, help="an experiment: every lax.scan unrolled this many steps "
                    "a loop iteration while the program is lowered, whatever the library chose (default: the "
                    "library's, loops.teleop.UNROLL_OFF_CPU on a GPU)")
parser.add_argument("--json", default=None)
args = parser.parse_args()
os.environ.setdefault("JAX_ENABLE_X64", "1" if args.precision == "float64" else "0")

import jax  # noqa: E402
import numpy as np  # noqa: E402

import tomllib  # noqa: E402

from tdpa_jax.io import config
from tdpa_jax import kinds
from tdpa_jax.kinds import scenario
from tdpa_jax.loops import teleop
from tdpa_jax.core import verdicts  # noqa: E402

raw = tomllib.loads(kinds.builtin_studies()["ch3-1dof-wall"].read_text())
direction = {"jitter_ms": args.jitter_ms, "loss": args.loss}
if args.gilbert:
    direction.update(loss_model="gilbert_elliott", p_good_to_bad=0.01, p_bad_to_good=0.2, loss_bad=0.8)
raw["defaults"]["channel"] = {"forward": direction, "backward": direction}
if args.max_delay_ms is not None:
    raw["sim"]["max_delay_ms"] = args.max_delay_ms
if args.rtt_ms is not None:
    raw["grid"]["rtt_ms"] = [float(r) for r in args.rtt_ms.split(",")]
study = config.parse_study(raw)
base_params, base_axes = scenario.study_params(study)
cfg = scenario.loop_config(study, steps=args.steps, record_every=0)


def traffic_floor_bytes(params_one):
    """Least bytes an instance-step moves: the carry without ring buffers read + written, the params read,
    and one 32-byte sector for each ring row read or written (one packet row each way per direction)."""
    state = jax.eval_shape(lambda p: teleop.init(cfg, p), params_one)
    n = cfg.max_delay_steps + 1
    channels = jax.tree_util.tree_leaves((state.forward, state.backward))
    rings = sum(x.size * x.dtype.itemsize for x in channels if x.ndim and x.shape[0] == n)
    carry = sum(x.size * x.dtype.itemsize for x in jax.tree_util.tree_leaves(state)) - rings
    par = sum(np.asarray(x).size * np.asarray(x).dtype.itemsize for x in jax.tree_util.tree_leaves(params_one))
    ring_rows = 2 * 2  # two directions, one packet row written and one read a step
    return 2 * carry + par + 32 * ring_rows, carry, par


@contextlib.contextmanager
def unrolled_scans(unroll):
    """jax.lax.scan with ``unroll`` while the rollout is traced (the library's scans call jax.lax.scan), over
    the library's own choice (its rollout unrolls ``loops.teleop.UNROLL_OFF_CPU`` off the CPU); None: the
    library's."""
    plain = jax.lax.scan
    if unroll is not None:
        jax.lax.scan = lambda *a, **k: plain(*a, **{**k, "unroll": unroll})
    try:
        yield
    finally:
        jax.lax.scan = plain


rows = []
for batch in [int(b) for b in args.batches.split(",")]:
    # tile the nine cases up to `batch` (every leaf batched, as a sweep would be)
    idx = np.arange(batch) % len(study.cases)
    params = jax.tree_util.tree_map(
        lambda x, a: (x[idx] if a == 0 else np.broadcast_to(x, (batch,) + x.shape)), base_params, base_axes
    )
    params = jax.device_put(jax.tree_util.tree_map(np.asarray, params))
    axes = jax.tree_util.tree_map(lambda _: 0, base_axes, is_leaf=lambda x: x is None)
    t0 = time.perf_counter()
    with unrolled_scans(args.unroll):
        compiled = teleop.batched_rollout.lower(cfg, params, axes).compile()
    t1 = time.perf_counter()
    jax.block_until_ready(compiled(params))
    times = []
    for _ in range(3):
        t2 = time.perf_counter()
        out = jax.block_until_ready(compiled(params))
        times.append(time.perf_counter() - t2)
    run = float(np.median(times))
    if args.hlo:
        with open(args.hlo, "w") as f:
            f.write(compiled.as_text())
    if args.profile:
        with jax.profiler.trace(args.profile, create_perfetto_trace=True):
            jax.block_until_ready(compiled(params))
    passive = bool(np.all(np.asarray(verdicts.verdicts(out[0])["passive"])))
    one = jax.tree_util.tree_map(lambda x: np.asarray(x)[0], params)
    floor, carry, par = traffic_floor_bytes(one)
    rate = batch * args.steps / run
    floor_rate = args.bandwidth_gbs * 1e9 / floor
    rows.append({"batch": batch, "steps": args.steps, "compile_s": t1 - t0, "run_s": run,
                 "instance_steps_per_s": rate, "all_passive": passive, "carry_bytes": carry, "param_bytes": par,
                 "floor_bytes_per_step": floor, "floor_instance_steps_per_s": floor_rate,
                 "fraction_of_floor": rate / floor_rate})
    print(f"batch {batch:8d}  compile {t1 - t0:6.2f} s  run {run:8.4f} s  {rate:10.3e} instance-steps/s  "
          f"passive={passive}  floor {floor} B/step -> {floor_rate:.3e}/s ({rate / floor_rate:.1%})", flush=True)
info = {"device": str(jax.devices()[0]), "backend": jax.default_backend(), "jax": jax.__version__,
        "precision": args.precision, "unroll": args.unroll, "random_channel": cfg.random_channel, "max_delay_steps": cfg.max_delay_steps,
        "jitter_ms": args.jitter_ms, "loss": args.loss, "gilbert": args.gilbert, "rows": rows}
if args.json:
    with open(args.json, "w") as f:
        json.dump(info, f, indent=2)
print(json.dumps(info))

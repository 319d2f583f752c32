"""Closed-loop whole-body control step of the SAM (ch4-wbc controller no. 3), or with ``--loop teleop``
the full SE(3) teleoperation step (ch5-sam-teleop with the compensator: master, channel both ways,
coupled PCs, SE(3) compensator, WBC, MJX physics), beside raw mjx.step on the packaged models/sam.xml, same batch,
same process: instance-steps/s and their ratio.

The WBC step: one linearised MJX position pass (M, J, J-dot, N, N-dot, dJ/dq_10), the velocity pass
and RNE (bias, gravity, two C w products), the SE(3) PD, the secondary task, tau (4.6)-(4.9), the
thrust allocation and the semi-implicit Euler step; metrics accumulated on the fly, no recording.
Raw: jit(vmap(scan(mjx.step))) with zero control. Each batch gets distinct initial states.

    python bench/bench_wbc.py [--loop wbc|teleop] [--batches 1,1024,4096,16384] [--steps 1000]
             [--precision float32|float64] [--json OUT.json]
"""
import argparse
import json
import os
import time

parser = argparse.ArgumentParser()
parser.add_argument("--loop", choices=["wbc", "teleop"], default="wbc")
parser.add_argument("--batches", default="1,1024,4096,16384")
parser.add_argument("--steps", type=int, default=1000)
parser.add_argument("--precision", choices=["float32", "float64"], default="float32")
parser.add_argument("--json", default=None)
args = parser.parse_args()
os.environ.setdefault("JAX_ENABLE_X64", "1" if args.precision == "float64" else "0")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from mujoco import mjx  # noqa: E402

from tdpa_jax import kinds  # noqa: E402
from tdpa_jax.slaves.sam import plant, simulate  # noqa: E402
from tdpa_jax.kinds import sam_wbc_study  # noqa: E402

if args.loop == "wbc":
    study = kinds.resolve_study("ch4-wbc")
    study = study.model_copy(update={"cases": study.cases[2:]})  # controller no. 3
    model, _, params, in_axes, _ = sam_wbc_study.build(study)
    mx, sites = plant.put(model)
    cfg = simulate.TrackingConfig(steps=args.steps, dt=study.sim.dt, record_every=0)
    batched_rollout = simulate.batched_rollout
else:
    from tdpa_jax.slaves.sam import teleop
    from tdpa_jax.kinds import sam_teleop_study  # noqa: E402

    study = kinds.resolve_study("ch5-sam-teleop")
    study = study.model_copy(update={"cases": [c for c in study.cases if c.name == "tdpa-se3-compensator"]})
    batches, model = sam_teleop_study.build(study)
    _, params, in_axes, cfg = next(iter(batches.values()))
    mx, sites = plant.put(model)
    cfg = cfg._replace(steps=args.steps, record_every=0)
    batched_rollout = teleop.batched_rollout
in_axes = jax.tree.map(lambda _: None, in_axes)
if args.loop == "wbc":
    in_axes = in_axes._replace(q0=0)
    with_q0 = lambda q0: params._replace(q0=q0)  # noqa: E731
else:
    in_axes = in_axes._replace(slave=in_axes.slave._replace(q0=0))
    with_q0 = lambda q0: params._replace(slave=params.slave._replace(q0=q0))  # noqa: E731
wbc_fn = batched_rollout(mx, sites, cfg, in_axes)


@jax.jit
def raw_fn(qpos):
    def one(q):
        d = mjx.make_data(mx).replace(qpos=q)
        d = jax.lax.scan(lambda d, _: (mjx.step(mx, d), None), d, None, length=args.steps)[0]
        return d.qpos
    return jax.vmap(one)(qpos)


def timed(fn, arg):
    t0 = time.perf_counter()
    compiled = fn.lower(arg).compile()
    t1 = time.perf_counter()
    jax.block_until_ready(compiled(arg))
    times = []
    for _ in range(3):
        t2 = time.perf_counter()
        out = jax.block_until_ready(compiled(arg))
        times.append(time.perf_counter() - t2)
    return t1 - t0, float(np.median(times)), out


rows = []
home = np.asarray(model.key_qpos[0])
for batch in [int(b) for b in args.batches.split(",")]:
    q0 = jnp.asarray(home + 0.05 * np.random.default_rng(batch).normal(size=(batch, 13)))
    wbc_compile, wbc_run, (summary, _) = timed(wbc_fn, with_q0(q0))
    raw_compile, raw_run, _ = timed(raw_fn, q0)
    finite = float(np.mean(np.asarray(summary.finite)))
    row = {"batch": batch, "steps": args.steps,
           "wbc_compile_s": wbc_compile, "wbc_run_s": wbc_run, "wbc_instance_steps_per_s": batch * args.steps / wbc_run,
           "raw_compile_s": raw_compile, "raw_run_s": raw_run, "raw_instance_steps_per_s": batch * args.steps / raw_run,
           "ratio_wbc_to_raw": raw_run / wbc_run, "finite_fraction": finite}
    rows.append(row)
    print(f"batch {batch:6d}  {args.loop} {row['wbc_instance_steps_per_s']:10.3e}/s (compile {wbc_compile:5.1f} s)  "
          f"raw mjx.step {row['raw_instance_steps_per_s']:10.3e}/s (compile {raw_compile:5.1f} s)  "
          f"ratio {row['ratio_wbc_to_raw']:.3f}  finite {finite:.3f}", flush=True)
    info = {"device": str(jax.devices()[0]), "backend": jax.default_backend(), "jax": jax.__version__,
            "precision": args.precision, "loop": args.loop, "rows": rows}
    if args.json:  # after every batch, so a run cut short keeps what it measured
        with open(args.json, "w") as f:
            json.dump(info, f, indent=2)
print(json.dumps(info))

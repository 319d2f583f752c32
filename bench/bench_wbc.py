"""Closed-loop whole-body control step of the SAM (ch4-wbc controller no. 3), or with ``--loop teleop``
the full SE(3) teleoperation step (ch5-sam-teleop with the compensator: master, channel both ways,
coupled PCs, SE(3) compensator, WBC, the plant), on each plant (``--plants``: the MuJoCo plant, two MJX
passes a step: the controller's (``wbc.whole_body``) and ``mjx.step`` on the plant model; the controller-model
plant, one pass), beside raw ``mjx.step`` on the MuJoCo plant's model (rotors, payload body; zero control),
same batch, same process: instance-steps/s and their ratios. Each batch gets distinct initial states.

    python bench/bench_wbc.py [--loop wbc|teleop] [--plants mujoco,controller-model] [--batches 1,1024,4096,16384]
             [--steps 1000] [--precision float32|float64] [--json OUT.json]
"""
import argparse
import json
import os
import time

parser = argparse.ArgumentParser()
parser.add_argument("--loop", choices=["wbc", "teleop"], default="wbc")
parser.add_argument("--plants", default="mujoco,controller-model")
parser.add_argument("--batches", default="1,1024,4096,16384")
parser.add_argument("--steps", type=int, default=1000)
parser.add_argument("--precision", choices=["float32", "float64"], default="float32")
parser.add_argument("--linalg-elementwise", action="store_true",
                    help="sim.factorisations = 'unrolled': whole_body's Cholesky factorisations and triangular solves "
                         "unrolled off the CPU too (session 28's candidate, an option since session 29)")
parser.add_argument("--plant-ls-iterations", type=int, default=None,
                    help="sim.ls_iterations of the MuJoCo plant (default: the MJCF's); raw mjx.step keeps the MJCF's "
                         "solver options, and is also timed with the plant's when they differ (session 33)")
parser.add_argument("--json", default=None)
args = parser.parse_args()
os.environ.setdefault("JAX_ENABLE_X64", "1" if args.precision == "float64" else "0")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from mujoco import mjx  # noqa: E402

from tdpa_jax import kinds  # noqa: E402
from tdpa_jax.slaves.sam import physics, simulate, teleop  # noqa: E402
from tdpa_jax.kinds import sam_teleop_study, sam_wbc_study  # noqa: E402


FACTORISATIONS = "unrolled" if args.linalg_elementwise else "library"  # sim.factorisations of the SAM kinds


def sim_update(plant_kind) -> dict:
    """The study's sim fields for one plant (sim.ls_iterations only where the plant runs MuJoCo's solver)."""
    update = {"plant": plant_kind, "factorisations": FACTORISATIONS}
    if plant_kind == "mujoco" and args.plant_ls_iterations is not None:
        update["ls_iterations"] = args.plant_ls_iterations
    return update


def program(plant_kind):
    """(jitted params -> (summary, _), params, with_q0, models) of the loop on one plant, q0 batched."""
    if args.loop == "wbc":
        study = kinds.resolve_study("ch4-wbc")
        study = study.model_copy(update={"cases": study.cases[2:], "sim": study.sim.model_copy(update=sim_update(plant_kind))})
        models, _, params, in_axes, _ = sam_wbc_study.build(study)
        cfg = simulate.TrackingConfig(steps=args.steps, dt=study.sim.dt, record_every=0)
        params = jax.tree.map(lambda x, a: np.asarray(x)[0] if a == 0 else x, params, in_axes)  # the one case
        in_axes = jax.tree.map(lambda _: None, in_axes)._replace(q0=0)
        fn = simulate.batched_rollout(physics.put(models), cfg, in_axes)
        return fn, lambda q0: params._replace(q0=q0), models
    study = kinds.resolve_study("ch5-sam-teleop")
    study = study.model_copy(update={"cases": [c for c in study.cases if c.name == "tdpa-se3-compensator"],
                                     "sim": study.sim.model_copy(update=sim_update(plant_kind))})
    batches, models = sam_teleop_study.build(study)
    _, params, in_axes, cfg = next(iter(batches.values()))
    cfg = cfg._replace(steps=args.steps, record_every=0)
    params = jax.tree.map(lambda x, a: np.asarray(x)[0] if a == 0 else x, params, in_axes)  # the one case
    in_axes = jax.tree.map(lambda _: None, in_axes)
    in_axes = in_axes._replace(slave=in_axes.slave._replace(q0=0))
    fn = teleop.batched_rollout(physics.put(models), cfg, in_axes)
    return fn, lambda q0: params._replace(slave=params.slave._replace(q0=q0)), models


plants = args.plants.split(",")
programs = {kind: program(kind) for kind in plants}
sam_models = (programs.get("mujoco") or program("mujoco"))[2]
plant_model = sam_models.physics
mjcf_model = plant_model.__copy__()  # raw mjx.step: the plant model with the MJCF's solver options, as before
mjcf_model.opt.ls_iterations = sam_models.controller.opt.ls_iterations


def raw_step(model):
    mx = mjx.put_model(model)

    @jax.jit
    def raw_fn(qpos):
        def one(q):
            d = mjx.make_data(mx).replace(qpos=q)
            d = jax.lax.scan(lambda d, _: (mjx.step(mx, d), None), d, None, length=args.steps)[0]
            return d.qpos
        return jax.vmap(one)(qpos)
    return raw_fn


raw_fn = raw_step(mjcf_model)
raw_plant_fn = raw_step(plant_model) if plant_model.opt.ls_iterations != mjcf_model.opt.ls_iterations else None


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
home = np.asarray(plant_model.key_qpos[0])
for batch in [int(b) for b in args.batches.split(",")]:
    q0 = jnp.asarray(home + 0.05 * np.random.default_rng(batch).normal(size=(batch, 13)))
    raw_compile, raw_run, _ = timed(raw_fn, q0)
    row = {"batch": batch, "steps": args.steps, "raw_compile_s": raw_compile, "raw_run_s": raw_run,
           "raw_instance_steps_per_s": batch * args.steps / raw_run}
    line = f"batch {batch:6d}  raw mjx.step {row['raw_instance_steps_per_s']:10.3e}/s (compile {raw_compile:5.1f} s)"
    if raw_plant_fn is not None:  # the same with the plant's solver options
        _, plant_raw_run, _ = timed(raw_plant_fn, q0)
        row.update({"raw_plant_options_run_s": plant_raw_run, "plant_ls_iterations": plant_model.opt.ls_iterations,
                    "raw_plant_options_instance_steps_per_s": batch * args.steps / plant_raw_run})
        line += f"  raw at the plant's ls_iterations {plant_model.opt.ls_iterations}: " \
                f"{row['raw_plant_options_instance_steps_per_s']:10.3e}/s"
    for kind, (fn, with_q0, _) in programs.items():
        compile_s, run_s, (summary, _) = timed(fn, with_q0(q0))
        key = kind.replace("-", "_")
        row.update({f"{key}_compile_s": compile_s, f"{key}_run_s": run_s,
                    f"{key}_instance_steps_per_s": batch * args.steps / run_s, f"ratio_{key}_to_raw": raw_run / run_s,
                    f"{key}_finite_fraction": float(np.mean(np.asarray(summary.finite)))})
        line += (f"  {args.loop}/{kind} {row[f'{key}_instance_steps_per_s']:10.3e}/s (compile {compile_s:5.1f} s, "
                 f"ratio {row[f'ratio_{key}_to_raw']:.3f}, finite {row[f'{key}_finite_fraction']:.3f})")
    rows.append(row)
    print(line, flush=True)
    info = {"device": str(jax.devices()[0]), "backend": jax.default_backend(), "jax": jax.__version__,
            "precision": args.precision, "loop": args.loop, "plants": plants,
            "linalg_elementwise": args.linalg_elementwise, "rows": rows}
    if args.json:  # after every batch, so a run cut short keeps what it measured
        with open(args.json, "w") as f:
            json.dump(info, f, indent=2)
print(json.dumps(info))

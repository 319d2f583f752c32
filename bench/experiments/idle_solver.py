"""``physics.mjx_step`` (issue 22, item 2, session 35) against ``mjx.step`` on the plant model: MuJoCo's
constraint solver skipped for a whole batch when no instance has an active constraint row.

MJX builds every constraint row a model can have (the arm's 7 joint limits, the wall contact) in every
step, inactive rows with a zero Jacobian row, and runs the solver's set-up (three cost evaluations and a
Hessian factorisation) even when every row is inactive, where its answer is qacc_smooth. Under ``vmap`` a
per-instance ``lax.cond`` is a select (both branches run), so the skip is decided for the batch:
``jax.custom_batching.custom_vmap`` gives the batched call a rule with one ``lax.cond`` on "any row of any
instance active". A rollout of each from the MJCF's home pose plus noise (the arm inside its ranges, the
wall where the plant model compiles it), and from the same with one instance past a joint limit (the solver runs
for the batch: what the decision costs), each compiled once, timed alternately twice.

    python3 bench/experiments/idle_solver.py [--batch 256] [--steps 200] [--wall] [--precision float64] [--json OUT]
"""
import argparse
import json
import os
import time
from pathlib import Path

parser = argparse.ArgumentParser()
parser.add_argument("--batch", type=int, default=256)
parser.add_argument("--steps", type=int, default=200)
parser.add_argument("--wall", action="store_true")
parser.add_argument("--precision", choices=["float32", "float64"], default="float64")
parser.add_argument("--json", default=None)
args = parser.parse_args()
os.environ.setdefault("JAX_ENABLE_X64", "1" if args.precision == "float64" else "0")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from mujoco import mjx  # noqa: E402

from tdpa_jax.slaves.sam import physics, plant  # noqa: E402


def main():
    nominal = plant.load_model()
    q0 = np.asarray(nominal.key_qpos[0])
    model = physics.build_model(plant.DEFAULT_MODEL, physics.PlantOptions(wall=args.wall), q0, 0.001)
    mx = mjx.put_model(model)
    rng = np.random.default_rng(0)
    qpos = jnp.asarray(q0 + 0.05 * rng.normal(size=(args.batch, model.nq)))

    def rollout(step_fn):
        @jax.jit
        def fn(qpos):
            def one(q):
                d = mjx.make_data(mx).replace(qpos=q)
                d, (qs, active) = jax.lax.scan(
                    lambda d, _: (lambda n: (n, (n.qpos, jnp.any(n._impl.efc_J != 0))))(step_fn(mx, d)),
                    d, None, length=args.steps)
                return qs, active
            return jax.vmap(one)(qpos)
        return fn

    programs = {}
    for name, step_fn in (("mjx.step", mjx.step), ("physics.mjx_step", physics.mjx_step)):
        t0 = time.perf_counter()
        programs[name] = rollout(step_fn).lower(qpos).compile()
        print(f"{name:16s} compile {time.perf_counter() - t0:6.1f} s", flush=True)
    past_limit = np.array(qpos)
    joint = 8  # LWR joint 3: one instance starts 0.03 rad past its upper end, so the batch runs the solver
    past_limit[0, model.jnt_qposadr[joint]] = model.jnt_range[joint, 1] + 0.03
    rows, diffs = [], {}
    for start, initial in (("inside the ranges", qpos), ("one instance past a limit", jnp.asarray(past_limit))):
        outputs = {}
        for round_ in (1, 2):  # alternated, each compiled once
            for name, compiled in programs.items():
                outputs[name] = jax.block_until_ready(compiled(initial))
                t0 = time.perf_counter()
                jax.block_until_ready(compiled(initial))
                run_s = time.perf_counter() - t0
                active = float(np.mean(np.any(np.asarray(outputs[name][1]), axis=0)))
                rows.append({"start": start, "round": round_, "step": name, "run_s": run_s,
                             "instance_steps_per_s": args.batch * args.steps / run_s, "steps_with_an_active_row": active})
                print(f"{start}, round {round_}: {name:16s} {rows[-1]['instance_steps_per_s']:.3e} instance-steps/s, "
                      f"steps with a row active in some instance {active:.3f}", flush=True)
        diffs[start] = float(np.max(np.abs(np.asarray(outputs["physics.mjx_step"][0]) - np.asarray(outputs["mjx.step"][0]))))
        print(f"{start}: max |qpos - mjx.step's| over the rollout {diffs[start]:.3e}", flush=True)
    if args.json:
        info = {"device": str(jax.devices()[0]), "jax": jax.__version__, "batch": args.batch, "steps": args.steps,
                "wall": args.wall, "precision": args.precision, "max_qpos_difference": diffs, "rows": rows}
        Path(args.json).write_text(json.dumps(info, indent=1))

if __name__ == "__main__":
    main()

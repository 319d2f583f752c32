"""Does the MuJoCo-plant teleop step of ``bench_wbc.py --loop teleop`` ever run MuJoCo's constraint solver
in its window? (issue 22, session 35: the caveat on its ratio to raw ``mjx.step``.) The same program as that
bench's (ch5-sam-teleop's "tdpa-se3-compensator" case, q0 = the home pose plus N(0, 0.05) noise, seeded by the
batch), with ``mjx.solve`` replaced by one that returns NaN: the summary stays finite exactly when no batch step
had an active constraint row (``physics.mjx_step`` then never calls the solver).

    python3 bench/experiments/teleop_active_rows.py [--batch 256] [--steps 200] [--precision float32]
"""
import argparse
import os

parser = argparse.ArgumentParser()
parser.add_argument("--batch", type=int, default=256)
parser.add_argument("--steps", type=int, default=200)
parser.add_argument("--precision", choices=["float32", "float64"], default="float32")
args = parser.parse_args()
os.environ.setdefault("JAX_ENABLE_X64", "1" if args.precision == "float64" else "0")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from mujoco import mjx  # noqa: E402

from tdpa_jax import kinds  # noqa: E402
from tdpa_jax.kinds import sam_teleop_study  # noqa: E402
from tdpa_jax.slaves.sam import physics, teleop  # noqa: E402

mjx.solve = lambda m, d: d.replace(qacc=jnp.full_like(d.qacc, jnp.nan))  # a solver call shows as NaN

study = kinds.resolve_study("ch5-sam-teleop")
study = study.model_copy(update={"cases": [c for c in study.cases if c.name == "tdpa-se3-compensator"],
                                 "sim": study.sim.model_copy(update={"plant": "mujoco"})})
batches, models = sam_teleop_study.build(study)
_, params, in_axes, cfg = next(iter(batches.values()))
cfg = cfg._replace(steps=args.steps, record_every=0)
params = jax.tree.map(lambda x, a: np.asarray(x)[0] if a == 0 else x, params, in_axes)
in_axes = jax.tree.map(lambda _: None, in_axes)
in_axes = in_axes._replace(slave=in_axes.slave._replace(q0=0))
fn = teleop.batched_rollout(physics.put(models), cfg, in_axes)
home = np.asarray(models.physics.key_qpos[0])
q0 = jnp.asarray(home + 0.05 * np.random.default_rng(args.batch).normal(size=(args.batch, 13)))
summary, _ = fn(params._replace(slave=params.slave._replace(q0=q0)))
finite = np.asarray(summary.finite)
print(f"batch {args.batch}, {args.steps} steps, {args.precision}: finite in {finite.mean():.3f} of the instances "
      f"({'the solver never ran' if finite.all() else 'the solver ran in some step'})")

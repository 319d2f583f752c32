"""What the MuJoCo plant's step costs, and what a rigid-tree plant step could save (issue 22 item 2, the MuJoCo
plant's >= 0.5x raw target; session 29).

The MuJoCo-plant teleop step pays ``wbc.whole_body`` on the controller's model plus ``mjx.step`` on the plant's
(``slaves.sam.physics``), so a whole_body as fast as ``mjx.step`` gives 0.5x at best. A step written like
``rigid_tree`` would be cheaper, but the plant model is not constraint-free even with no wall, no joint friction
and no cable limit: the arm's joint ranges (``models/sam.xml``, autolimits) are MuJoCo limit constraints,
solved by MJX's Newton solver every step. This times, jitted and vmapped over one batch of distinct states
(float32 unless --precision float64), one call each:

- ``mjx.step`` on the plant model as ``physics.build_model`` makes it (free suspension, no wall);
- the same with limits disabled (``mjDSBL_LIMIT``: no constraint rows; what MJX's step costs without its solver);
- the tree's share of a step on the plant model: kinematics, M, the bias, the eight rotors' site Jacobians,
  the generalized forces and the semi-implicit Euler solve (``rigid_tree`` + ``plant.semi_implicit_euler``;
  no limits, no actuator dynamics: a lower bound on what a rigid-tree plant step would cost).

    python bench/experiments/plant_step_parts.py [--batch 65536] [--precision float32|float64] [--json OUT]
"""
import argparse
import json
import os

parser = argparse.ArgumentParser()
parser.add_argument("--batch", type=int, default=4096)
parser.add_argument("--precision", choices=["float32", "float64"], default="float32")
parser.add_argument("--repeats", type=int, default=5)
parser.add_argument("--json", default=None)
args = parser.parse_args()
os.environ.setdefault("JAX_ENABLE_X64", "1" if args.precision == "float64" else "0")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from mujoco import mjx  # noqa: E402

from call_timing import calls_per_s  # noqa: E402
from tdpa_jax.slaves.sam import physics, plant, rigid_tree  # noqa: E402

nominal = plant.load_model()
home = np.asarray(nominal.key_qpos[0])
plant_model = physics.build_model(plant.DEFAULT_MODEL, physics.PlantOptions(), home, nominal.opt.timestep)
unlimited_model = physics.build_model(plant.DEFAULT_MODEL, physics.PlantOptions(), home, nominal.opt.timestep)
unlimited_model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_LIMIT)
pmx, unlimited_mx = mjx.put_model(plant_model), mjx.put_model(unlimited_model)
h = physics.handles(plant_model)
rotor_sites = np.asarray(plant_model.actuator_trnid[np.asarray(h.rotors), 0])
gear = jnp.asarray(plant_model.actuator_gear[np.asarray(h.rotors)])  # (8, 6): [force; torque] along the site axes
dt = float(plant_model.opt.timestep)


def mjx_step(mx):
    def step(q, qd, ctrl):
        d = mjx.make_data(mx).replace(qpos=q, qvel=qd, ctrl=ctrl)
        return mjx.step(mx, d).qpos
    return step


def tree_step(q, qd, ctrl):
    """kinematics, M, bias, rotor Jacobians, forces, the Euler solve on the plant model (no limits, no act)."""
    kin = rigid_tree.kinematics(pmx, q)
    terms = rigid_tree.body_terms(pmx, kin)
    M, bias = rigid_tree.mass_matrix(pmx, terms), rigid_tree.bias(pmx, kin, terms, qd)
    lo, hi = pmx.actuator_ctrlrange[:, 0], pmx.actuator_ctrlrange[:, 1]
    force = jnp.clip(ctrl, lo, hi)
    jacp, jacr = rigid_tree.point_jacobians(pmx, kin, kin.site_pos[rotor_sites], np.asarray(plant_model.site_bodyid)[rotor_sites])
    R = kin.site_rot[rotor_sites]  # (8, 3, 3)
    thrust = force[np.asarray(h.rotors)][:, None]
    world_force = jnp.einsum("rij,rj->ri", R, gear[:, :3]) * thrust
    world_torque = jnp.einsum("rij,rj->ri", R, gear[:, 3:]) * thrust
    tau = jnp.einsum("rin,ri->n", jacp, world_force) + jnp.einsum("rin,ri->n", jacr, world_torque)
    arm_dofs = np.asarray(plant_model.jnt_dofadr[plant_model.actuator_trnid[np.asarray(h.arm), 0]])
    tau = tau.at[arm_dofs].add(force[np.asarray(h.arm)])
    q_next, _, _ = plant.semi_implicit_euler(M, bias, pmx.dof_damping, q, qd, tau, dt)
    return q_next


rng = np.random.default_rng(0)
q = jnp.asarray(home + 0.05 * rng.normal(size=(args.batch, plant_model.nv)))
qd = jnp.asarray(0.2 * rng.normal(size=(args.batch, plant_model.nv)))
ctrl = jnp.asarray(rng.uniform(plant_model.actuator_ctrlrange[:, 0], plant_model.actuator_ctrlrange[:, 1],
                               size=(args.batch, plant_model.nu)))
parts = {"plant mjx.step (arm joint limits on)": mjx_step(pmx),
         "plant mjx.step, limits disabled": mjx_step(unlimited_mx),
         "tree share of a plant step (no limits)": tree_step}
rows, base = [], None
for name, fn in parts.items():
    rate, out = calls_per_s(jax.jit(jax.vmap(fn)), (q, qd, ctrl), args.batch, args.repeats)
    assert bool(jnp.all(jnp.isfinite(out))), name
    base = base or rate
    rows.append({"part": name, "instance_calls_per_s": rate, "ratio_to_plant_mjx_step": rate / base})
    print(f"{name:42s} {rate:10.3e}/s  x{rate / base:6.2f} of the plant's mjx.step", flush=True)
limits_q = jnp.asarray(plant_model.jnt_range[6:, 1])
print("arm joint ranges [rad]:", np.round(np.asarray(limits_q), 3))
if args.json:
    with open(args.json, "w") as f:
        json.dump({"device": str(jax.devices()[0]), "jax": jax.__version__, "precision": args.precision,
                   "batch": args.batch, "rows": rows}, f, indent=2)

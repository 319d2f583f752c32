"""MJX's constraint-solver options on the SAM's MuJoCo plant: cost of ``mjx.step`` and distance from MuJoCo's C
``mj_step`` (issue 22 item 2, the MuJoCo plant's >= 0.5x raw target; session 33).

The plant model keeps the MJCF's solver (Newton, ``iterations = 100``, ``ls_iterations = 50``). MJX runs its line
search as a scan of ``ls_iterations`` steps whose early exit is a ``lax.cond``: under ``vmap`` the predicate is
batched, so the cond becomes a select and every step runs. This times ``mjx.step`` vmapped over one batch of
distinct states for a few option sets, on the plant without a wall (the arm's joint limits are its only constraint
rows), with the wall (most states touch it) and with the arm joints' dry friction (``--friction``: frictionloss
rows active in every state), and measures each option set's next (qpos, qvel) against MuJoCo's C ``mj_step``
with the MJCF's options, state by state, in float64 on a subset (C is the reference; MJX with the default options
is the first row), and the timed precision's own next qvel against C on the same subset (float32 on a card).

    python bench/experiments/plant_solver_options.py [--batch 4096] [--precision float32] [--check 32] [--friction 0.5]
        [--variants newton-100-50,newton-100-4,while-100-50,...] [--sets free,wall,friction] [--json OUT]

``while-ITERATIONS-LS``: Newton with MJX's line search patched into a bounded ``lax.while_loop`` (``_bounded_while``):
what the upstream fix of the select-under-vmap would give (session 34), checked equal to ``newton-...`` at that ls.
"""
import argparse
import contextlib
import json
import os

parser = argparse.ArgumentParser()
parser.add_argument("--batch", type=int, default=4096)
parser.add_argument("--precision", choices=["float32", "float64"], default="float32")
parser.add_argument("--repeats", type=int, default=5)
parser.add_argument("--check", type=int, default=32, help="states compared with MuJoCo's C mj_step (float64; 0: none)")
parser.add_argument("--variants", default="newton-100-50,newton-100-8,newton-100-4,newton-100-2,newton-8-4,cg-100-50,cg-100-8")
parser.add_argument("--friction", type=float, default=0.5, help="N m: the arm joints' dry friction of the third set")
parser.add_argument("--sets", default="free,wall,friction", help="which plants: free (limits only), wall, friction")
parser.add_argument("--json", default=None)
args = parser.parse_args()
os.environ.setdefault("JAX_ENABLE_X64", "1")  # the C comparison runs in float64; the timing in --precision

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from mujoco import mjx  # noqa: E402
from mujoco.mjx._src import solver as solver_module  # noqa: E402

from call_timing import calls_per_s  # noqa: E402
from tdpa_jax.slaves.sam import physics, plant  # noqa: E402

SOLVERS = {"newton": mujoco.mjtSolver.mjSOL_NEWTON, "while": mujoco.mjtSolver.mjSOL_NEWTON, "cg": mujoco.mjtSolver.mjSOL_CG}
nominal = plant.load_model()
home = np.asarray(nominal.key_qpos[0])
dt = float(nominal.opt.timestep)


def states(model, n, rng, wall: bool):
    """n distinct states near home (with a wall through the home tool point, most of them touch it); every other
    state has one arm joint 0-3 degrees past an end of its range."""
    q = home + 0.05 * rng.normal(size=(n, model.nq))
    arm = np.arange(6, model.nq)
    past = rng.integers(0, len(arm), n)
    for i in range(0, n, 2):  # every other state: one arm joint 0-3 degrees past its upper or lower end
        j = arm[past[i]]
        lo, hi = model.jnt_range[j]
        upper = rng.random() < 0.5
        q[i, j] = hi + np.deg2rad(rng.uniform(0, 3)) if upper else lo - np.deg2rad(rng.uniform(0, 3))
    qd = 0.2 * rng.normal(size=(n, model.nv))
    ctrl = rng.uniform(model.actuator_ctrlrange[:, 0], model.actuator_ctrlrange[:, 1], size=(n, model.nu))
    return q, qd, ctrl


def variant_model(base, name):
    """``SOLVER-ITERATIONS-LS`` (newton, cg; ``while``: Newton with the line search as a while loop, below)."""
    solver, iterations, ls = name.split("-")
    m = base.__copy__()
    m.opt.solver, m.opt.iterations, m.opt.ls_iterations = SOLVERS[solver], int(iterations), int(ls)
    return m


def _bounded_while(cond_fun, body_fun, init_val, max_iter):
    """MJX's ``solver._while_loop_scan`` as a ``lax.while_loop`` of at most ``max_iter`` steps: the same steps and
    values (a lane that is done stays as it is), but under ``vmap`` it stops when every lane is done instead of
    running all ``max_iter`` as selects (not reverse-differentiable: what MJX's scan is for)."""
    def cond(state):
        _, i, go = state
        return go & (i < max_iter)

    def body(state):
        val, i, _ = state
        val = body_fun(val)
        return val, i + 1, cond_fun(val)

    return jax.lax.while_loop(cond, body, (init_val, 0, cond_fun(init_val)))[0]


@contextlib.contextmanager
def line_search(name):
    """Trace inside: the ``while`` variants' line search patched into MJX's solver, the others as they are."""
    original = solver_module._while_loop_scan
    if name.startswith("while-"):
        solver_module._while_loop_scan = _bounded_while
    try:
        yield
    finally:
        solver_module._while_loop_scan = original


def c_step(model, q, qd, ctrl):
    d = mujoco.MjData(model)
    out = []
    for qi, qdi, ci in zip(q, qd, ctrl):
        mujoco.mj_resetData(model, d)
        d.qpos[:], d.qvel[:], d.ctrl[:] = qi, qdi, ci
        mujoco.mj_step(model, d)
        out.append(np.concatenate([d.qpos, d.qvel]))
    return np.array(out)


def mjx_step(mx):
    def step(q, qd, ctrl):
        d = mjx.make_data(mx).replace(qpos=q, qvel=qd, ctrl=ctrl)
        d = mjx.step(mx, d)
        return jnp.concatenate([d.qpos, d.qvel])
    return jax.jit(jax.vmap(step))


rows = []
SETS = {"free": (False, 0.0), "wall": (True, 0.0), "friction": (False, args.friction)}
for wall, friction in (SETS[name] for name in args.sets.split(",")):
    options = physics.PlantOptions(wall=wall, joint_friction=friction > 0)
    wall_pose = None
    if wall:  # one plane for all states, through the home tool point, 5 mm into the tool tip's sphere (compiled
        # there: MuJoCo's C API keeps a world geom where it was compiled)
        free = physics.build_model(plant.DEFAULT_MODEL, physics.PlantOptions(), home, dt)
        d = mujoco.MjData(free); d.qpos[:] = home; mujoco.mj_forward(free, d)
        tool = mujoco.mj_name2id(free, mujoco.mjtObj.mjOBJ_SITE, "tool")
        normal = -d.site_xmat[tool].reshape(3, 3)[:, 2]
        wall_pose = (d.site_xpos[tool] - normal * (options.contact.tool_radius - 0.005), normal)
    base = physics.build_model(plant.DEFAULT_MODEL, options, home, dt, wall_pose=wall_pose)
    if friction:  # dry friction on the arm joints: frictionloss rows active in every state
        base.dof_frictionloss[physics.N_BASE:] = friction
    rng = np.random.default_rng(0)
    q, qd, ctrl = states(base, args.batch, rng, wall)
    n = args.check
    ref = c_step(base, q[:n], qd[:n], ctrl[:n]) if n else None  # C with the MJCF's options
    dc, touching, limited = mujoco.MjData(base), 0, 0
    for qi in q[:256]:  # what is active (MuJoCo C at the state)
        dc.qpos[:] = qi
        mujoco.mj_forward(base, dc)
        touching += dc.ncon > 0
        limited += int(np.any(dc.efc_type == mujoco.mjtConstraint.mjCNSTR_LIMIT_JOINT))
    print(f"wall={wall}: of the first {len(q[:256])} states {touching} touch the wall, {limited} have a limit row",
          flush=True)
    outputs = {}
    for name in args.variants.split(","):
        m = variant_model(base, name)
        err_qpos = err_qvel = float("nan")
        if n:  # MJX in float64 against C
            with line_search(name):
                out64 = np.asarray(mjx_step(mjx.put_model(m))(jnp.asarray(q[:n]), jnp.asarray(qd[:n]), jnp.asarray(ctrl[:n])))
            err = np.abs(out64 - ref).max(axis=0)
            err_qpos, err_qvel = float(err[:base.nq].max()), float(err[base.nq:].max())
        dtype = jnp.float32 if args.precision == "float32" else jnp.float64
        with jax.enable_x64(args.precision == "float64"), line_search(name):
            states_t = tuple(jnp.asarray(x, dtype) for x in (q, qd, ctrl))
            rate, out = calls_per_s(mjx_step(mjx.put_model(m)), states_t, args.batch, args.repeats)
            finite = bool(jnp.all(jnp.isfinite(out)))
        if name.startswith("while-"):  # the same steps as Newton at that ls (MJX's scan): equal outputs
            same = "newton" + name[len("while"):]
            if same in outputs:
                print(f"  {name} against {same} in {args.precision}: largest difference "
                      f"{float(jnp.max(jnp.abs(out - outputs[same]))):.3g}", flush=True)
        outputs[name] = out
        # the timed precision's own distance from C (float32 on a card: what a GPU run steps with)
        err_timed = np.abs(np.asarray(out[:n], np.float64) - ref).max(axis=0) if n else np.full(base.nq + base.nv, np.nan)
        row = {"wall": wall, "joint_friction": friction, "variant": name, "instance_calls_per_s": rate, "finite": finite,
               "max_abs_qpos_vs_c_f64": err_qpos, "max_abs_qvel_vs_c_f64": err_qvel,
               f"max_abs_qvel_vs_c_{args.precision}": float(err_timed[base.nq:].max())}
        rows.append(row)
        print(f"wall={wall!s:5s} friction={friction:3.1f} {name:14s} {rate:10.3e}/s  |qpos - C| {err_qpos:.2e}  |qvel - C| {err_qvel:.2e}"
              f"  ({args.precision}: |qvel - C| {err_timed[base.nq:].max():.2e})  finite {finite}", flush=True)
if args.json:
    with open(args.json, "w") as f:
        json.dump({"device": str(jax.devices()[0]), "jax": jax.__version__, "mujoco": mujoco.__version__,
                   "precision": args.precision, "batch": args.batch, "check": args.check, "rows": rows}, f, indent=2)

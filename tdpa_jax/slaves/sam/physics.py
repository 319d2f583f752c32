"""The SAM simulated by MuJoCo physics, apart from its controller's model (``plant = "mujoco"``).

The whole-body controller computes from its nominal model (``plant.py``: the MJCF as given); the plant
is ``mjx.step`` on a *plant model* built from the same MJCF by ``build_model`` (MuJoCo's model editor,
``mujoco.MjSpec``), with what the real SAM has and the controller does not model:

- **Actuation as on the real system.** The six base motors of the MJCF are removed: the platform is
  driven only by the eight rotors, as unidirectional site actuators (thrust along the rotor axis and the
  drag torque about it, the geometry of ``thrust.OctarotorGeometry``) with ``ctrlrange = [0, u_max]``
  and an optional first-order rotor lag (``dyntype = filterexact``, time constant ``rotor_time_constant``).
  The seven LWR joints are motors with the data-sheet torque limits of the MJCF (``ctrlrange``).
  MuJoCo clamps the controls, so what the allocation asks beyond [0, u_max] is not applied and the
  controller sees the consequences through the state.
- **Model error**, per scenario and batched in one compilation (``PhysicsParams``): a payload at the
  tool (an extra body welded to the last link: mass, centre of mass in the tool frame, principal
  inertia), a mass/inertia scale per body, a centre-of-mass offset per body, joint damping, armature,
  and joint friction (MuJoCo's ``frictionloss``, a constraint: only when ``PlantOptions.joint_friction``).
- **Contact** (``PlantOptions.wall``): the study's wall as an MJCF plane and a sphere on the tool, one
  contact pair with MuJoCo's soft contact (``solref``, ``solimp``, ``friction``); the environment
  wrench at the tool is computed from MuJoCo's contact force (``tool_contact_wrench``).
- **Cable suspension** (``PlantOptions.suspension = "cables"``): N spatial tendons from one fixed anchor
  above the whole system's centre of mass (at the initial pose) to the platform's top face; with
  ``springlength = [0, L0]`` MuJoCo treats them as pull-only cables. L0 of each cable is chosen so that
  at the initial pose the cables carry the weight exactly (``cable_rest_lengths``). The controller
  subtracts the measured suspension force (the cables' generalized force of the last step: the
  winches' tension sensors, 1 ms old) from its torques, so the rotors only stabilise.

Integrator: MuJoCo's semi-implicit Euler, with joint damping implicit (the ``euler`` of MJX). It is the
map the controller-model plant (``plant.semi_implicit_euler``) integrates, so with no mismatch the two
plants agree to rounding (tests); the armature (1.0 / 0.6 kg m^2) keeps the arm's fastest closed-loop
mode well inside the explicit bound at 1 kHz (models/sam.xml); contact and joint friction are soft
constraints solved implicitly by MuJoCo's solver (Newton), stable for ``solref`` time constants of at
least 2 dt (``PlantOptions.ls_iterations`` caps the solver's line search: MJX runs every one of those
iterations on a batch, its early exit being a ``lax.cond``, a select under ``vmap``); the cables'
stiffness and damping act explicitly, stable while dt sqrt(N k / m) << 2 (the nominal values give 0.07).
``implicitfast`` would also treat the tendon damping implicitly, but gives up the exact correspondence with
the controller-model plant.

Differentiability: the plant model always has constraint rows (the arm's seven joint limits; the wall's
contact and the joint friction add more), so MuJoCo's constraint solver, a ``lax.while_loop``, is in every
step: forward mode (``jax.jvp``, which ``tdpa-jax tune`` uses for up to three gains) works, reverse mode
does not; the derivative is that of the active set at each step (finite, but not smooth where a contact
starts or ends). The step is ``mjx_step``: ``mjx.step`` with the solver skipped for a batch in which no
row is active.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from . import plant, thrust

N_BASE = 6
N_ROTORS = 8
PAYLOAD_BODY = "payload"


class CableGeometry(NamedTuple):
    """NOMINAL cable suspension (no public data of the SAM's suspension): three cables from one crane hook.

    The SAM hangs from a crane by a cable ending in three winch cables to the platform; the hook is
    modelled as a fixed anchor ``anchor_height`` above the platform origin, over the total centre of
    mass. Stiffness: a 5 mm steel-core cable of ~2 m, E A / L ~ 2e5 N/m, in series with the winch and
    the crane, taken as 5e4 N/m per cable; damping 100 N s/m (a damping ratio of ~0.05 of the vertical
    mode: cables are lightly damped).
    """

    count: int = 3
    anchor_height: float = 2.0  # [m] above the platform origin
    attach_radius: float = 0.4  # [m] attachment points on the platform's top face, 120 deg apart
    attach_height: float = 0.2  # [m] the top face
    stiffness: float = 5.0e4  # [N/m] per cable
    damping: float = 100.0  # [N s/m] per cable
    max_length: float = 0.0  # [m] a length limit of every cable (a constraint); 0: none


class ContactOptions(NamedTuple):
    """MuJoCo soft contact of the tool with the wall (MuJoCo's defaults, the sphere of a 3 cm tool tip)."""

    solref: tuple = (0.02, 1.0)  # (time constant [s], damping ratio)
    solimp: tuple = (0.9, 0.95, 0.001, 0.5, 2.0)
    friction: float = 0.5  # sliding friction coefficient (condim 3)
    tool_radius: float = 0.03  # [m] the contact sphere at the tool frame's origin


class PlantOptions(NamedTuple):
    """The plant model's structure (one MuJoCo model, one compilation)."""

    octarotor: thrust.OctarotorGeometry = thrust.OctarotorGeometry()
    rotor_time_constant: float = 0.0  # [s]; 0: thrust follows the command within the step
    suspension: str = "free"  # "free" (the thesis's free-flying model) or "cables"
    cables: CableGeometry = CableGeometry()
    wall: bool = False  # a contact plane (placed by PhysicsParams.wall_point / wall_normal)
    contact: ContactOptions = ContactOptions()
    joint_friction: bool = False  # frictionloss rows on the arm joints (values per scenario)
    ls_iterations: int | None = None  # the constraint solver's line-search iteration cap; None: the MJCF's


def _quat_z_to(axis) -> np.ndarray:
    """A unit quaternion (w, x, y, z) rotating +z onto ``axis``."""
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    z = np.array([0.0, 0.0, 1.0])
    c = float(np.dot(z, axis))
    if c < -1.0 + 1e-12:
        return np.array([0.0, 1.0, 0.0, 0.0])
    v = np.cross(z, axis)
    q = np.array([1.0 + c, *v])
    return q / np.linalg.norm(q)


def _site_body(model: mujoco.MjModel, name: str) -> str:
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, name)
    return mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, int(model.site_bodyid[site]))


def cable_rest_lengths(model: mujoco.MjModel, q0, anchor, attachments, stiffness: float):
    """L0 of each cable so that at q0 the tensions carry the weight of ``model`` exactly.

    The cables meet at the anchor, so they balance the weight only with the centre of mass below it
    (the anchor is placed there); the tensions T solve sum_i T_i u_i = m g (u_i the unit vectors from
    the attachments to the anchor; least squares, exact for three cables), and L0_i = L_i - T_i / k.
    Raises ValueError where a cable would have to push."""
    data = mujoco.MjData(model)
    data.qpos[:] = q0
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    weight = -float(np.sum(model.body_mass)) * np.asarray(model.opt.gravity)
    platform = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, _site_body(model, "platform"))
    R, p = data.xmat[platform].reshape(3, 3), data.xpos[platform]
    world_attach = np.array([p + R @ a for a in attachments])
    spans = anchor - world_attach
    lengths = np.linalg.norm(spans, axis=1)
    units = spans / lengths[:, None]
    tensions, *_ = np.linalg.lstsq(units.T, weight, rcond=None)
    if np.any(tensions <= 0.0):
        raise ValueError(f"cable tensions at the initial pose {tensions.round(3)} N: a cable would push; move the anchor")
    return lengths - tensions / stiffness, tensions


def build_model(model_path, options: PlantOptions, q0, dt: float, wall_pose=None) -> mujoco.MjModel:
    """The plant MuJoCo model from the controller's MJCF (see the module docstring for what it adds),
    integrated by MuJoCo's Euler at the control step ``dt``. ``wall_pose`` (point, normal): where the
    wall plane is compiled (the scenarios place it with ``PhysicsParams``; MuJoCo's C API keeps a world
    geom where it was compiled)."""
    nominal = plant.load_model(model_path)
    spec = mujoco.MjSpec.from_file(str(model_path))
    spec.option.timestep = dt
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_EULER
    if options.ls_iterations is not None:  # MJX runs every one of them on a batch (module docstring)
        spec.option.ls_iterations = options.ls_iterations
    # the platform is driven by its rotors only: drop the base's generalized-force motors
    base_joints = {mujoco.mj_id2name(nominal, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(N_BASE)}
    for actuator in list(spec.actuators):
        if actuator.target in base_joints:
            spec.delete(actuator)
    for actuator in spec.actuators:  # the arm's data-sheet torque limits must be in force
        if actuator.ctrllimited == mujoco.mjtLimited.mjLIMITED_FALSE or not actuator.ctrlrange[1] > actuator.ctrlrange[0]:
            raise plant.ModelError(f"actuator '{actuator.name}' has no ctrlrange: the plant needs the joints' torque limits")
    platform_body = spec.body(_site_body(nominal, "platform"))
    tool_site = spec.site("tool")
    tool_body = spec.body(_site_body(nominal, "tool"))

    payload = tool_body.add_body(name=PAYLOAD_BODY, pos=tool_site.pos)
    payload.explicitinertial = True
    payload.mass, payload.inertia = 0.0, [0.0, 0.0, 0.0]

    positions, axes, signs = thrust.rotor_frames(options.octarotor)
    g = options.octarotor
    for k in range(N_ROTORS):
        platform_body.add_site(name=f"rotor{k}", pos=positions[k], quat=_quat_z_to(axes[k]), size=[0.05, 0, 0])
        rotor = spec.add_actuator(name=f"rotor{k}", trntype=mujoco.mjtTrn.mjTRN_SITE, target=f"rotor{k}")
        rotor.gear = [0.0, 0.0, 1.0, 0.0, 0.0, signs[k] * g.drag_ratio]
        rotor.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        rotor.ctrlrange = [0.0, g.u_max]
        if options.rotor_time_constant > 0.0:
            rotor.dyntype = mujoco.mjtDyn.mjDYN_FILTEREXACT
            rotor.dynprm[0] = options.rotor_time_constant

    if options.joint_friction:  # nonzero at compile time: MJX allocates the friction rows (values per scenario)
        for j in spec.joints[N_BASE:]:
            j.frictionloss = 1e-6

    if options.wall:
        c = options.contact
        point, normal = wall_pose if wall_pose is not None else ([0.0, 0.0, -100.0], [0.0, 0.0, 1.0])
        spec.worldbody.add_geom(name="wall", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0.0, 0.0, 0.05],
                                pos=point, quat=_quat_z_to(normal), contype=0, conaffinity=0, rgba=[0.5, 0.5, 0.6, 0.4])
        tool_body.add_geom(name="tool_tip", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[c.tool_radius, 0, 0],
                           pos=tool_site.pos, contype=0, conaffinity=0, mass=0.0, group=2)
        pair = spec.add_pair(geomname1="wall", geomname2="tool_tip", condim=3)
        pair.solref = list(c.solref)
        pair.solimp = list(c.solimp)
        pair.friction = [c.friction, c.friction, 0.005, 0.0001, 0.0001]
        spec.option.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_CONTACT)

    if options.suspension == "cables":
        cg = options.cables
        data = mujoco.MjData(nominal)
        data.qpos[:] = q0
        mujoco.mj_kinematics(nominal, data)
        mujoco.mj_comPos(nominal, data)
        com = data.subtree_com[0]
        platform = mujoco.mj_name2id(nominal, mujoco.mjtObj.mjOBJ_BODY, _site_body(nominal, "platform"))
        anchor = np.array([com[0], com[1], data.xpos[platform][2] + cg.anchor_height])
        angles = 2 * np.pi * np.arange(cg.count) / cg.count
        attachments = [np.array([cg.attach_radius * np.cos(a), cg.attach_radius * np.sin(a), cg.attach_height]) for a in angles]
        rest, _ = cable_rest_lengths(nominal, q0, anchor, attachments, cg.stiffness)
        for i, (attach, length) in enumerate(zip(attachments, rest)):
            spec.worldbody.add_site(name=f"anchor{i}", pos=anchor, size=[0.02, 0, 0])
            platform_body.add_site(name=f"attach{i}", pos=attach, size=[0.02, 0, 0])
            cable = spec.add_tendon(name=f"cable{i}", stiffness=cg.stiffness, damping=cg.damping,
                                    springlength=[0.0, float(length)])
            cable.wrap_site(f"anchor{i}")
            cable.wrap_site(f"attach{i}")
            if cg.max_length > 0.0:
                cable.limited = mujoco.mjtLimited.mjLIMITED_TRUE
                cable.range = [0.0, cg.max_length]
    elif options.suspension != "free":
        raise ValueError(f"suspension = {options.suspension!r}: allowed 'free', 'cables'")
    try:
        return spec.compile()
    except ValueError as err:
        raise plant.ModelError(f"{model_path}: the plant model does not compile: {err}") from None


class PhysicsParams(NamedTuple):
    """What a scenario may change in the plant (arrays; ``nominal_physics`` = the MJCF's)."""

    mass_scale: jnp.ndarray  # (nbody,) body mass and inertia of the plant, against the MJCF
    com_offset: jnp.ndarray  # (nbody, 3) [m] added to each body's centre of mass (body frame)
    damping: jnp.ndarray  # (nv,) joint damping
    armature: jnp.ndarray  # (nv,)
    frictionloss: jnp.ndarray  # (nv,) joint dry friction [N m] (used with PlantOptions.joint_friction)
    payload_mass: jnp.ndarray  # () [kg] at the tool
    payload_com: jnp.ndarray  # (3,) [m] its centre of mass in the tool frame
    payload_inertia: jnp.ndarray  # (3,) [kg m^2] principal, about its centre of mass, tool-frame axes
    u_max: jnp.ndarray  # () [N] a rotor's largest thrust
    torque_limits: jnp.ndarray  # (7,) [N m] the arm motors' limits (ctrlrange)
    cable_stiffness: jnp.ndarray  # (ntendon,) [N/m]; 0: the cable is slack (a free-flying case in a model with cables)
    cable_damping: jnp.ndarray  # (ntendon,) [N s/m]
    wall_point: jnp.ndarray  # (3,) world
    wall_normal: jnp.ndarray  # (3,) world, unit


def nominal_physics(model: mujoco.MjModel, u_max: float) -> PhysicsParams:
    z3 = np.zeros(3)
    limits = plant.torque_limits(model)[N_BASE:]
    return PhysicsParams(np.ones(model.nbody), np.zeros((model.nbody, 3)), np.array(model.dof_damping),
                         np.array(model.dof_armature), np.zeros(model.nv), np.array(0.0), z3, z3, np.array(float(u_max)),
                         limits, np.array(model.tendon_stiffness, float), np.array(model.tendon_damping, float),
                         np.array([0.0, 0.0, -100.0]), np.array([0.0, 0.0, 1.0]))


class Handles(NamedTuple):
    """Static ids of the plant model (Python ints: part of the compiled structure)."""

    payload: int
    rotors: tuple  # actuator ids of the eight rotors
    arm: tuple  # actuator ids of the seven arm motors, in joint order
    wall: int  # geom id or -1
    tool_body: int
    tool_site: int


def handles(model: mujoco.MjModel) -> Handles:
    name = lambda kind, n: mujoco.mj_name2id(model, kind, n)  # noqa: E731
    rotors = tuple(name(mujoco.mjtObj.mjOBJ_ACTUATOR, f"rotor{k}") for k in range(N_ROTORS))
    arm = tuple(sorted((a for a in range(model.nu) if a not in rotors), key=lambda a: model.actuator_trnid[a, 0]))
    tool_site = name(mujoco.mjtObj.mjOBJ_SITE, "tool")
    return Handles(name(mujoco.mjtObj.mjOBJ_BODY, PAYLOAD_BODY), rotors, arm, name(mujoco.mjtObj.mjOBJ_GEOM, "wall"),
                   int(model.site_bodyid[tool_site]), tool_site)


def _quat_z_to_jnp(n):
    """As ``_quat_z_to`` for a traced unit normal (not antiparallel to +z: the half-way quaternion)."""
    z = jnp.array([0.0, 0.0, 1.0], n.dtype)
    q = jnp.concatenate([1.0 + jnp.dot(z, n)[None], jnp.cross(z, n)])
    return q / jnp.linalg.norm(q)


def apply_physics(mx, h: Handles, p: PhysicsParams):
    """The plant MJX model with a scenario's parameters in place (differentiable in them)."""
    dtype = mx.body_mass.dtype
    scale = jnp.asarray(p.mass_scale, dtype)
    mass = (mx.body_mass * scale).at[h.payload].set(p.payload_mass)
    inertia = (mx.body_inertia * scale[:, None]).at[h.payload].set(p.payload_inertia)
    ipos = (mx.body_ipos + p.com_offset).at[h.payload].set(p.payload_com)
    limits = jnp.asarray(p.torque_limits, dtype)
    ctrlrange = (mx.actuator_ctrlrange.at[jnp.array(h.rotors), 1].set(p.u_max)
                 .at[jnp.array(h.arm), 0].set(-limits).at[jnp.array(h.arm), 1].set(limits))
    mx = mx.replace(body_mass=mass, body_inertia=inertia, body_ipos=ipos,
                    tendon_stiffness=jnp.asarray(p.cable_stiffness, dtype), tendon_damping=jnp.asarray(p.cable_damping, dtype),
                    dof_damping=jnp.asarray(p.damping, dtype), dof_armature=jnp.asarray(p.armature, dtype),
                    dof_frictionloss=jnp.asarray(p.frictionloss, dtype), actuator_ctrlrange=ctrlrange)
    if h.wall >= 0:
        mx = mx.replace(geom_pos=mx.geom_pos.at[h.wall].set(p.wall_point),
                        geom_quat=mx.geom_quat.at[h.wall].set(_quat_z_to_jnp(jnp.asarray(p.wall_normal, dtype))))
    return mx


class PhysicsState(NamedTuple):
    data: mjx.Data
    suspension_force: jnp.ndarray  # (nv,) the cables' generalized force at the last step's state (0: free)


# The stages of mj_forward the initial state needs: the first suspension measurement is qfrc_passive (the
# cables' tension), which needs the poses, the tendons and the transmission, then the velocity stage.
# mjx.step recomputes every derived field from qpos/qvel, so leaving out the inertia, collision,
# constraint, actuation and acceleration stages here changes no step (tests/test_sam_physics.py) and
# takes them out of the compiled program's start: the SAM studies' first compile several seconds shorter.
INIT_STAGES = (mjx.kinematics, mjx.com_pos, mjx.tendon, mjx.transmission, mjx.fwd_velocity)


def init_state(mx, q0, qd0) -> PhysicsState:
    """The plant at (q0, qd0) with what the first suspension measurement needs evaluated (``INIT_STAGES``)."""
    d = mjx.make_data(mx).replace(qpos=q0, qvel=qd0)
    for stage in INIT_STAGES:
        d = stage(mx, d)
    return PhysicsState(d, d.qfrc_passive + mx.dof_damping * qd0)


class Actuation(NamedTuple):
    """One step's actuation: what the controller asked, what the actuators applied, and the flags."""

    thrust_commanded: jnp.ndarray  # (8,) B^+ F_b
    thrust_applied: jnp.ndarray  # (8,) rotor forces MuJoCo applied
    torque_applied: jnp.ndarray  # (7,) arm motor torques MuJoCo applied
    thrust_saturated: jnp.ndarray  # bool: a commanded thrust outside [0, u_max]
    torque_saturated: jnp.ndarray  # bool: a commanded arm torque beyond its limit
    limit_excess: jnp.ndarray  # () the largest applied actuator force outside its range (0 by construction)


def tool_contact_wrench(mx, d, h: Handles):
    """The contact wrench on the tool, body frame [torque; force] about the tool origin (zero without a wall).

    MuJoCo's contact force acts from geom1 (the wall) on geom2 (the tool sphere) along the contact
    normal; with a pyramidal cone it is decoded from the constraint forces (``contact_force``)."""
    dtype = d.qpos.dtype
    if h.wall < 0:
        return jnp.zeros(6, dtype)
    from mujoco.mjx._src import support  # contact_force is not exported by mjx (3.x/4.x)

    R, p = d.site_xmat[h.tool_site], d.site_xpos[h.tool_site]
    total = jnp.zeros(6, dtype)
    for i in range(d._impl.contact.pos.shape[0]):
        f = support.contact_force(mx, d, i, to_world_frame=True)  # [force; torque] in the world
        arm = d._impl.contact.pos[i] - p
        active = d._impl.contact.dist[i] <= 0.0
        torque = jnp.cross(arm, f[:3]) + f[3:]
        total = total + jnp.where(active, jnp.concatenate([R.T @ torque, R.T @ f[:3]]), 0.0)
    return total


@jax.custom_batching.custom_vmap
def _constraint_solve(mx, d):
    """``mjx.solve``: qacc, qfrc_constraint and the rows' forces from the constraint rows (one instance)."""
    return mjx.solve(mx, d)


def _idle_solve(mx, d):
    """What ``mjx.solve`` returns where every constraint row is inactive (MJX zeroes an inactive row's
    Jacobian): no constraint force, qacc = qacc_smooth (the solver's start, where its gradient is zero)."""
    return d.tree_replace({"qacc": d.qacc_smooth, "qfrc_constraint": jnp.zeros_like(d.qfrc_constraint),
                           "_impl.efc_force": jnp.zeros_like(d._impl.efc_force)})


@_constraint_solve.def_vmap
def _batch_solve(axis_size, in_batched, mx, d):
    """A batch runs the solver only if some instance has an active row (one ``lax.cond`` for the batch: a
    per-instance cond under ``vmap`` is a select, which runs the solver everywhere)."""
    axes = jax.tree.map(lambda batched: 0 if batched else None, in_batched)
    solve, idle = (jax.vmap(f, in_axes=tuple(axes)) for f in (mjx.solve, _idle_solve))
    out = jax.lax.cond(jnp.any(d._impl.efc_J != 0), solve, idle, mx, d)
    return out, jax.tree.map(lambda _: True, out)


def mjx_step(mx, d):
    """``mjx.step`` of the plant (MJX's forward stages, then its Euler integrator), except that a batch in
    which no instance has an active constraint row (the arm inside its joint ranges, the tool off the
    wall, no joint friction) skips MuJoCo's constraint solver, whose answer there is qacc_smooth: the same
    Data bit for bit (tests/test_sam_physics.py; on a GPU XLA may fuse around the branch differently, so
    float32 results can move by rounding), the step 1.9-2.0x faster on an H100 at 65536 states where no row
    is active and no slower where one is (bench/RESULTS.md, session 35). MJX builds every row a model can
    have in every step and runs the solver's set-up (three cost evaluations and a factorisation) even when
    none is active. Differentiable in forward mode as ``mjx.step`` is (reverse mode, which the
    solver's while loop never had, neither). Written for the plant models ``build_model`` makes, which
    have no capstan tendon friction: MJX's refresh of its reference tensions is left out on the idle
    branch (the test compares every leaf of Data with ``mjx.step``'s on such a model)."""
    if mx.opt.integrator != mjx.IntegratorType.EULER:
        raise ValueError("physics.mjx_step: the plant model integrates with MuJoCo's Euler (build_model)")
    d = mjx.fwd_position(mx, d)
    d = mjx.sensor_pos(mx, d)
    d = mjx.fwd_velocity(mx, d)
    d = mjx.sensor_vel(mx, d)
    d = mjx.fwd_actuation(mx, d)
    d = mjx.fwd_acceleration(mx, d)
    d = _constraint_solve(mx, d) if d._impl.efc_J.size else d.replace(qacc=d.qacc_smooth)
    d = mjx.sensor_acc(mx, d)
    return mjx.euler(mx, d)


def step(mx, h: Handles, state: PhysicsState, tau, J_platform, B_pinv):
    """One ``mjx_step`` with the controller's generalized forces ``tau`` (13,) realised by the actuators.

    The suspension force the controller knows (``state.suspension_force``) is subtracted first; the
    base part becomes thrusts u = B^+ F_b (4.11) with J_platform^T F_b = tau_1-6, the arm part the
    motors' torques; MuJoCo clamps both to their ranges. Returns (state, Actuation, contact wrench)."""
    d = state.data
    command = tau - state.suspension_force
    u = thrust.thrusts(B_pinv, thrust.base_wrench(J_platform, command))
    arm = command[N_BASE:]
    ctrl = jnp.zeros(mx.nu, d.qpos.dtype).at[jnp.array(h.arm)].set(arm).at[jnp.array(h.rotors)].set(u)
    qd = d.qvel
    d = mjx_step(mx, d.replace(ctrl=ctrl))
    # fwd_actuation ran at the step's start state: actuator_force is what acted during the step
    force = d.actuator_force
    lo, hi = mx.actuator_ctrlrange[:, 0], mx.actuator_ctrlrange[:, 1]
    excess = jnp.max(jnp.maximum(jnp.maximum(lo - force, force - hi), 0.0))
    u_max = mx.actuator_ctrlrange[h.rotors[0], 1]
    arm_limits = mx.actuator_ctrlrange[jnp.array(h.arm), 1]
    actuation = Actuation(
        thrust_commanded=u, thrust_applied=force[jnp.array(h.rotors)], torque_applied=force[jnp.array(h.arm)],
        thrust_saturated=~thrust.feasible(u, u_max), torque_saturated=jnp.any(jnp.abs(arm) > arm_limits),
        limit_excess=excess)
    wrench = tool_contact_wrench(mx, d, h)
    # d.qfrc_passive is from the step's start state: the cables' part (joint damping removed) is the
    # tension measurement the controller uses in the next step
    return PhysicsState(d, d.qfrc_passive + mx.dof_damping * qd), actuation, wrench


def no_actuation(tau, u, torque_limits, u_max) -> Actuation:
    """The controller-model plant's flags: nothing is clamped, so the excess is what was applied beyond the limits."""
    arm = tau[N_BASE:]
    thrust_out = jnp.maximum(jnp.max(-u), jnp.max(u - u_max))
    torque_out = jnp.max(jnp.abs(arm) - torque_limits[N_BASE:])
    return Actuation(u, u, arm, ~thrust.feasible(u, u_max), jnp.any(jnp.abs(arm) > torque_limits[N_BASE:]),
                     jnp.maximum(jnp.maximum(thrust_out, torque_out), 0.0))


class SamModels(NamedTuple):
    """The controller's model and the plant's (None: the controller-model plant integrates the former), and
    how the controller factorises off the CPU (``wbc.whole_body``'s ``unrolled_factorisations``)."""

    controller: mujoco.MjModel
    physics: mujoco.MjModel | None = None
    unrolled_factorisations: bool = False


class OnDevice(NamedTuple):
    """``SamModels`` put on the device: what a trace needs."""

    mx: object  # the controller's mjx.Model
    sites: plant.Sites
    physics_mx: object | None  # the plant's mjx.Model (nominal; ``apply_physics`` per scenario)
    handles: Handles | None
    unrolled_factorisations: bool = False  # a Python bool, read while tracing (``wbc.whole_body``)


def put(models: SamModels) -> OnDevice:
    mx, sites = plant.put(models.controller)
    if models.physics is None:
        return OnDevice(mx, sites, None, None, models.unrolled_factorisations)
    return OnDevice(mx, sites, mjx.put_model(models.physics), handles(models.physics), models.unrolled_factorisations)


class SamPlantState(NamedTuple):
    q: jnp.ndarray
    qd: jnp.ndarray
    physics: PhysicsState | None  # the MuJoCo plant's data (None: the controller-model plant)


def init_plant(physics_mx, q0, qd0) -> SamPlantState:
    """The plant at rest state (q0, qd0); ``physics_mx`` has the scenario's parameters applied (or is None)."""
    return SamPlantState(q0, qd0, None if physics_mx is None else init_state(physics_mx, q0, qd0))


def advance(physics_mx, h, state: SamPlantState, wb, tau, wrench_env, damping, B_pinv, u_max, torque_limits, dt):
    """One plant step with the controller's generalized forces ``tau`` (13,) computed on ``wb``.

    ``physics_mx`` None: the controller-model plant (``plant.semi_implicit_euler`` from the controller's
    M and bias with tau + J^T ``wrench_env``; nothing limited, the flags say what would have been).
    Otherwise ``mjx.step`` of the MuJoCo plant (``step``; ``wrench_env`` must be zero: MuJoCo's contact
    is the environment). Returns (state, Actuation, the environment wrench on the tool)."""
    if physics_mx is None:
        u = thrust.thrusts(B_pinv, thrust.base_wrench(wb.J_platform, tau))
        q, qd, _ = plant.semi_implicit_euler(wb.M, wb.bias, damping, state.q, state.qd, tau + wb.J_tool.T @ wrench_env, dt)
        return SamPlantState(q, qd, None), no_actuation(tau, u, torque_limits, u_max), wrench_env
    physics_state, actuation, wrench = step(physics_mx, h, state.physics, tau, wb.J_platform, B_pinv)
    return SamPlantState(physics_state.data.qpos, physics_state.data.qvel, physics_state), actuation, wrench


def batched_step_fn(mx, h: Handles):
    """A jitted (params, data) -> data of raw ``mjx.step`` on the plant, vmapped: the speed baseline."""
    def one(p, d):
        return mjx.step(apply_physics(mx, h, p), d)

    return jax.jit(jax.vmap(one))

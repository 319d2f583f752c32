"""The SAM plant: the dynamics quantities of the whole-body controller, and its integration.

For the 13 generalized coordinates of ``models/sam.xml`` beside this module (base rx, ry, rz hinges, base x, y, z
slides, LWR joints 1-7; see the model file for frames):

- ``dynamics``: M, the bias, G, the tool pose and Jacobian from ``rigid_tree`` (the controller's own
  computation); ``mjx_dynamics`` the same from MJX's passes below (the tests' second oracle).
- ``position_pass(mx, q)``: one MJX kinematics + composite-rigid-body pass (what M(q) and the
  Jacobians need); ``velocity_bias(mx, d, qd)`` adds the velocity pass and RNE: the bias
  c(q, qd) + G(q) (2.27), and G(q) alone at qd = 0.
- ``site_jacobian``: the body Jacobian of a site frame, twists [omega; v] in that frame (2.25).
- ``PlantParams``: what a scenario may randomise (body masses and inertias by a common scale,
  joint damping, armature); ``apply_params`` puts them into the MJX model, so a batch of plants
  shares one compilation.
- ``semi_implicit_euler``: the 1 kHz closed-loop integration reusing M and the bias of the
  controller's pass (MuJoCo's Euler: damping implicit, velocity first, then position): the
  controller-model plant. The MuJoCo plant, apart from the controller's model, is ``physics``.

Names carry frames: ``R_world_tool``, ``p_world_tool``, ``J_tool``.
"""
from __future__ import annotations

from importlib.resources import files
from pathlib import Path
from typing import NamedTuple

import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from ...core import products
from . import rigid_tree

# package data (pyproject's package-data): found in a wheel or any install, not only in the source tree
DEFAULT_MODEL = Path(str(files("tdpa_jax.slaves.sam").joinpath("models", "sam.xml")))
N_DOF = 13


class ModelError(ValueError):
    """The model file is missing, invalid, or not a 13-DoF SAM with 'tool' and 'platform' sites."""


def load_model(path: str | Path = DEFAULT_MODEL) -> mujoco.MjModel:
    """Compile an MJCF file with MuJoCo; failures name the path and carry MuJoCo's message."""
    path = Path(path)
    if not path.exists():
        raise ModelError(f"model file not found: {path}")
    try:
        model = mujoco.MjModel.from_xml_path(str(path))
    except ValueError as err:
        raise ModelError(f"{path}: MuJoCo could not compile the model: {err}") from None
    if model.nv != N_DOF:
        raise ModelError(f"{path}: the whole-body controller needs {N_DOF} joints, the model has {model.nv}")
    if np.any(~np.isin(model.jnt_type, [mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE])):
        raise ModelError(f"{path}: every joint must be a hinge or a slide (q integrates as a vector)")
    for name in ("tool", "platform"):
        if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, name) < 0:
            raise ModelError(f"{path}: the model needs a site named '{name}'")
    return model


def torque_limits(model: mujoco.MjModel) -> np.ndarray:
    """|tau_i| (nv,) from the joint motors' ctrlrange (inf where unlimited: the base)."""
    limits = np.full(model.nv, np.inf)
    for a in range(model.nu):
        if model.actuator_ctrllimited[a] and model.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT:
            limits[model.jnt_dofadr[model.actuator_trnid[a, 0]]] = np.max(np.abs(model.actuator_ctrlrange[a]))
    return limits


class Sites(NamedTuple):
    tool: int
    platform: int


def put(model: mujoco.MjModel):
    """(mjx.Model, Sites): the model on the device and the site ids the controller uses."""
    sites = Sites(*(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, n) for n in ("tool", "platform")))
    return mjx.put_model(model), sites


class PlantParams(NamedTuple):
    """Physical parameters a scenario may batch over (arrays; nominal = the model file's)."""

    mass_scale: jnp.ndarray  # (nbody,) scales body_mass and body_inertia together
    damping: jnp.ndarray  # (nv,) joint damping [N m s/rad or N s/m]
    armature: jnp.ndarray  # (nv,) reflected rotor inertia [kg m^2]


def nominal_params(model: mujoco.MjModel) -> PlantParams:
    return PlantParams(np.ones(model.nbody), np.array(model.dof_damping), np.array(model.dof_armature))


def apply_params(mx, params: PlantParams):
    """The MJX model with ``params`` in place (differentiable in them)."""
    scale = jnp.asarray(params.mass_scale, mx.body_mass.dtype)
    return mx.replace(body_mass=mx.body_mass * scale, body_inertia=mx.body_inertia * scale[:, None],
                      dof_damping=jnp.asarray(params.damping, mx.dof_damping.dtype),
                      dof_armature=jnp.asarray(params.armature, mx.dof_armature.dtype))


def position_pass(mx, q):
    """Kinematics, centres of mass and composite inertias at q: all that M(q) and J(q) need."""
    d = mjx.make_data(mx).replace(qpos=q)
    d = mjx.kinematics(mx, d)
    d = mjx.com_pos(mx, d)
    return mjx.crb(mx, d)


def velocity_bias(mx, d, qd):
    """c(q, qd) + G(q) from a position pass ``d``: the velocity pass and recursive Newton-Euler."""
    d = mjx.com_vel(mx, d.replace(qvel=qd))
    return mjx.rne(mx, d).qfrc_bias


def site_jacobian(mx, d, site: int):
    """The body Jacobian (6, nv) of a site: [R^T jacr; R^T jacp], twists [omega; v] in the site frame."""
    R = d.site_xmat[site]
    jacp, jacr = mjx.jac(mx, d, d.site_xpos[site], mx.site_bodyid[site])
    return jnp.concatenate([R.T @ jacr.T, R.T @ jacp.T], axis=0)


class Dynamics(NamedTuple):
    M: jnp.ndarray  # (13, 13), armature included
    bias: jnp.ndarray  # (13,) c(q, qd) + G(q)
    gravity: jnp.ndarray  # (13,) G(q)
    R_world_tool: jnp.ndarray  # (3, 3)
    p_world_tool: jnp.ndarray  # (3,)
    J_tool: jnp.ndarray  # (6, 13) body Jacobian, twists [omega; v] in the tool frame


def dynamics(mx, sites: Sites, q, qd) -> Dynamics:
    """The plant quantities at (q, qd) from ``rigid_tree`` (what ``wbc.whole_body`` computes them with; without
    derivatives)."""
    kin = rigid_tree.kinematics(mx, q)
    terms = rigid_tree.body_terms(mx, kin)
    return Dynamics(
        M=rigid_tree.mass_matrix(mx, terms),
        bias=rigid_tree.bias(mx, kin, terms, qd),
        gravity=rigid_tree.bias(mx, kin, terms, jnp.zeros_like(qd)),
        R_world_tool=kin.site_rot[sites.tool],
        p_world_tool=kin.site_pos[sites.tool],
        J_tool=rigid_tree.site_jacobian(mx, kin, sites.tool),
    )


def mjx_dynamics(mx, sites: Sites, q, qd) -> Dynamics:
    """``dynamics`` from MJX's general passes: the second oracle of the tests and the benchmarks' baseline."""
    d = position_pass(mx, q)
    return Dynamics(
        M=mjx.full_m(mx, d),
        bias=velocity_bias(mx, d, qd),
        gravity=velocity_bias(mx, d, jnp.zeros_like(qd)),
        R_world_tool=d.site_xmat[sites.tool],
        p_world_tool=d.site_xpos[sites.tool],
        J_tool=site_jacobian(mx, d, sites.tool),
    )


def c_api_dynamics(model: mujoco.MjModel, q, qd):
    """(M, c + G, J_tool) from MuJoCo's C functions in NumPy: checks without compiling, and the
    independent reference of the tests."""
    d = mujoco.MjData(model)
    d.qpos[:], d.qvel[:] = q, qd
    mujoco.mj_forward(model, d)
    M = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, d, M)
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "tool")
    jacp, jacr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
    mujoco.mj_jacSite(model, d, jacp, jacr, site)
    R = d.site_xmat[site].reshape(3, 3)
    return M, d.qfrc_bias.copy(), np.vstack([R.T @ jacr, R.T @ jacp])


def c_api_tool_pose(model: mujoco.MjModel, q):
    """(R_world_tool, p_world_tool) at q from MuJoCo's C kinematics."""
    d = mujoco.MjData(model)
    d.qpos[:] = q
    mujoco.mj_kinematics(model, d)
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "tool")
    return d.site_xmat[site].reshape(3, 3).copy(), d.site_xpos[site].copy()


def semi_implicit_euler(M, bias, damping, q, qd, tau, dt):
    """One step of MuJoCo's Euler integrator for hinge/slide joints, from the controller's M and bias.

    qdd = (M + dt D)^-1 (tau - bias - D qd) (damping D implicit), qd+ = qd + dt qdd, q+ = q + dt qd+.
    Returns (q+, qd+, qdd). M + dt D is symmetric positive definite: off the CPU it is solved by an elementwise
    Cholesky (``products.solve_off_cpu``; on the CPU by LAPACK as before).
    """
    qdd = products.solve_off_cpu(M + dt * jnp.diag(damping), tau - bias - damping * qd, positive_definite=True)
    qd_next = qd + dt * qdd
    return q + dt * qd_next, qd_next, qdd

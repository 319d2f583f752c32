"""The SAM plant in MJX: dynamics quantities for the whole-body controller from one pass per step.

``dynamics(model, q, qd)`` returns, for the 13 generalized coordinates of ``models/sam.xml``:
M(q) (2.27) (armature included), the bias c(q, qd) + G(q) and G(q) alone, the tool pose
g_world_tool = (R, p) and the tool-frame body Jacobian J_tool (6, 13) with twists [omega; v]
(omega and the tool point's velocity, both expressed in the tool frame, as in (2.25)).

Names carry frames: ``R_world_tool``, ``p_world_tool``, ``J_tool``.
"""
from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import jax.numpy as jnp
import mujoco
from mujoco import mjx

DEFAULT_MODEL = Path(__file__).resolve().parents[2] / "models" / "sam.xml"
N_DOF = 13


class ModelError(ValueError):
    """The model file is missing, invalid, or not a 13-DoF SAM with a 'tool' site."""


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
    if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "tool") < 0:
        raise ModelError(f"{path}: the model needs a site named 'tool' (the end-effector frame)")
    return model


class Dynamics(NamedTuple):
    M: jnp.ndarray  # (13, 13)
    bias: jnp.ndarray  # (13,) c(q, qd) + G(q)
    gravity: jnp.ndarray  # (13,) G(q)
    R_world_tool: jnp.ndarray  # (3, 3)
    p_world_tool: jnp.ndarray  # (3,)
    J_tool: jnp.ndarray  # (6, 13) body Jacobian, twists [omega; v] in the tool frame


def put(model: mujoco.MjModel):
    """(mjx.Model, tool site id): the model on the device."""
    return mjx.put_model(model), mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "tool")


def _pass(mx, q, qd):
    d = mjx.make_data(mx).replace(qpos=q, qvel=qd)
    d = mjx.kinematics(mx, d)
    d = mjx.com_pos(mx, d)
    d = mjx.crb(mx, d)
    d = mjx.com_vel(mx, d)
    return mjx.rne(mx, d)


def tool_jacobian(mx, d, site: int):
    """J_tool (6, nv): [R^T jacr^T; R^T jacp^T] at the tool site."""
    R = d.site_xmat[site]
    jacp, jacr = mjx.jac(mx, d, d.site_xpos[site], mx.site_bodyid[site])
    return jnp.concatenate([R.T @ jacr.T, R.T @ jacp.T], axis=0)


def dynamics(mx, site: int, q, qd) -> Dynamics:
    """All controller quantities at (q, qd); G(q) from a second rne at zero velocity."""
    d = _pass(mx, q, qd)
    gravity = mjx.rne(mx, d.replace(cvel=jnp.zeros_like(d.cvel), cdof_dot=jnp.zeros_like(d.cdof_dot),
                                    qvel=jnp.zeros_like(d.qvel))).qfrc_bias
    return Dynamics(
        M=mjx.full_m(mx, d),
        bias=d.qfrc_bias,
        gravity=gravity,
        R_world_tool=d.site_xmat[site],
        p_world_tool=d.site_xpos[site],
        J_tool=tool_jacobian(mx, d, site),
    )

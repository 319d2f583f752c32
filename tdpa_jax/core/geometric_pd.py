"""The Cartesian PD controller on SE(3) in the tool frame (thesis (4.12)-(4.16), after section 2.4.2).

Poses are ``lie.SE3`` (R, p) of a frame in the base (world) frame; twists are body twists
[omega; v] in their own frame; wrenches pair with them as [torque; force].
"""
from __future__ import annotations

import jax.numpy as jnp

from . import lie


def pose_error(g_base_desired: lie.SE3, g_base_tool: lie.SE3) -> lie.SE3:
    """g_DT = g_BD^-1 g_BT (4.14): the tool frame seen from the desired frame."""
    return lie.compose(lie.inverse(g_base_desired), g_base_tool)


def twist_error(g_DT: lie.SE3, V_tool, V_desired):
    """T V_DT = T V_BT - Ad_{g_DT^-1} D V_BD (4.15)."""
    Ad = lie.adjoint(lie.inverse(g_DT))
    return V_tool - (Ad @ V_desired[..., None])[..., 0]


def pd_wrench(g_base_desired: lie.SE3, V_desired, g_base_tool: lie.SE3, V_tool, k_v, k_w, K_D):
    """T F_x = -[k_w log(R_DT); k_v R_DT^T p_DT] - K_D T V_DT (4.16), a tool-frame wrench [torque; force].

    k_v, k_w > 0 are the position and orientation stiffnesses, K_D (6, 6) the positive-definite damping
    acting on [omega; v].
    """
    g_DT = pose_error(g_base_desired, g_base_tool)
    position_in_tool = (jnp.swapaxes(g_DT.R, -1, -2) @ g_DT.p[..., None])[..., 0]
    stiffness = jnp.concatenate([k_w * lie.so3_log(g_DT.R), k_v * position_in_tool], axis=-1)
    return -stiffness - (K_D @ twist_error(g_DT, V_tool, V_desired)[..., None])[..., 0]


def spring_energy(g_base_desired: lie.SE3, g_base_tool: lie.SE3, k_v, k_w):
    """The potential k_v |p_DT|^2 / 2 + k_w |log R_DT|^2 / 2 of the PD's spring (4.16) (J).

    Exact for the translational part; for the rotational part it is the potential whose gradient is
    k_w log(R_DT) up to the right Jacobian of SO(3) (equal near the identity): the energy audit's
    storage term (``verdicts``), not a term of the control law."""
    g_DT = pose_error(g_base_desired, g_base_tool)
    log_R = lie.so3_log(g_DT.R)
    return 0.5 * k_v * jnp.sum(g_DT.p * g_DT.p, axis=-1) + 0.5 * k_w * jnp.sum(log_R * log_R, axis=-1)


"""Six-DoF Cartesian devices on SE(3): a haptic master (or a Cartesian slave), an operator that
commands SE(3) poses through an impedance, and a plane wall for a tool.

A device is a rigid frame g = (R, p) with body twist V = [omega; v] and the rendered dynamics
Lambda V-dot + D V = F (constant Cartesian inertia Lambda, damping D; F a body wrench [torque;
force]). This is what an impedance-controlled haptic device with compensated arm dynamics
presents to the loop; it is passive: d/dt (V^T Lambda V / 2) = V^T F - V^T D V.
Discrete time: damping implicit, V(k+1) = (Lambda + dT D)^-1 (Lambda V(k) + dT F), then
g(k+1) = g(k) exp(V(k+1) dT) (2.23), which keeps R on SO(3).
"""
from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from ..core import geometric_pd, lie, trajectory
from ..core.products import spd_solve_elementwise
from ..core.numerics import safe_norm


class CartesianDeviceParams(NamedTuple):
    inertia: jnp.ndarray  # (6, 6) Lambda on [omega; v], symmetric positive definite
    damping: jnp.ndarray  # (6, 6) D, symmetric positive semi-definite
    force_limit: jnp.ndarray = np.inf  # () [N] the actuators' peak |force part| of a commanded wrench (inf: none)
    torque_limit: jnp.ndarray = np.inf  # () [N m] the peak |torque part|


def saturate(wrench, params: CartesianDeviceParams):
    """(applied wrench, saturated): the force and torque parts of a commanded body wrench [torque; force]
    each scaled back to its limit's norm where it exceeds it (direction kept, as a device's Cartesian
    current limit does). The where-guards keep gradients finite with unlimited (inf) devices."""
    def part(x, limit):
        norm = safe_norm(x)
        over = norm > limit
        scale = jnp.where(over, jnp.where(over, limit, 1.0) / jnp.where(over, norm, 1.0), 1.0)
        return scale * x, over

    torque, torque_over = part(wrench[:3], params.torque_limit)
    force, force_over = part(wrench[3:], params.force_limit)
    return jnp.concatenate([torque, force]), torque_over | force_over


class CartesianState(NamedTuple):
    pose: lie.SE3
    twist: jnp.ndarray  # (6,) body twist [omega; v]


def cartesian_step(state: CartesianState, wrench, params: CartesianDeviceParams, dt) -> CartesianState:
    """One step of Lambda V-dot + D V = F (implicit damping), then the pose on SE(3). Lambda + dT D is
    symmetric positive definite: solved by Cholesky as elementwise work (``spd_solve_elementwise``: no LAPACK
    call, which could stall a CPU batch)."""
    lhs = params.inertia + dt * params.damping
    twist = spd_solve_elementwise(lhs, params.inertia @ state.twist + dt * wrench)
    return CartesianState(lie.integrate_body(state.pose, twist, dt), twist)


class PoseOperatorParams(NamedTuple):
    """An operator as an SE(3) impedance (4.16) pulling the device to a scripted pose reference."""

    k_v: jnp.ndarray  # () [N/m]
    k_w: jnp.ndarray  # () [N m/rad]
    K_D: jnp.ndarray  # (6, 6)
    reference: trajectory.PoseWaypoints  # offsets from the device's initial pose


def operator_wrench(t, g0: lie.SE3, state: CartesianState, op: PoseOperatorParams):
    """The operator's body wrench on the device at time t (reference offsets from g0)."""
    g_ref, V_ref = trajectory.reference_pose_and_twist(g0, op.reference, t)
    return geometric_pd.pd_wrench(g_ref, V_ref, state.pose, state.twist, op.k_v, op.k_w, op.K_D)


class PlaneWallParams(NamedTuple):
    """A unilateral spring-damper plane in the world frame: contact where (p - point) . normal < 0."""

    point: jnp.ndarray  # (3,)
    normal: jnp.ndarray  # (3,) unit, pointing out of the wall
    stiffness: jnp.ndarray  # () [N/m], 0 disables the wall
    damping: jnp.ndarray  # () [N s/m]


def plane_wall_wrench(g_tool: lie.SE3, V_tool, wall: PlaneWallParams):
    """The wall's body wrench [0; R^T f] on the tool point: f = n max(k depth - d n.v, 0) while in contact
    (never pulling), depth = -(p - point) . n."""
    depth = -jnp.dot(g_tool.p - wall.point, wall.normal)
    v_world = g_tool.R @ V_tool[3:]
    magnitude = jnp.where(depth > 0.0, jnp.maximum(wall.stiffness * depth - wall.damping * jnp.dot(v_world, wall.normal), 0.0), 0.0)
    force_tool = g_tool.R.T @ (magnitude * wall.normal)
    return jnp.concatenate([jnp.zeros(3, force_tool.dtype), force_tool])

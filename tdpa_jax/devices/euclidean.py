"""Haptic devices, the operator and the environment for Euclidean (1-DoF rotary, 3-DoF translational)
teleoperation.

A device of n DoF is a mass/inertia with viscous damping, m dV/dt = F - b V, integrated by
semi-implicit Euler with the damping taken implicitly (stable for any b dt / m). The 1-DoF rotary
device of section 3.6.1 (inertia [kg m^2], damping [N m s/rad]) and the 3-DoF translational device
of section 3.6.2 (mass [kg], damping [N s/m]) are the same model with n = 1 and n = 3.
"""
from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from ..core.numerics import vdot


class DeviceParams(NamedTuple):
    mass: jnp.ndarray  # (n,) inertia or mass per axis
    damping: jnp.ndarray  # (n,) viscous damping per axis
    force_limit: jnp.ndarray  # (n,) the actuator's peak force/torque per axis (inf: unlimited)


def saturate(force, params: DeviceParams):
    """(applied force, saturated): the command clipped to the actuator's +-force_limit per axis, and
    whether any axis was clipped this step."""
    applied = jnp.clip(force, -params.force_limit, params.force_limit)
    return applied, jnp.any(jnp.abs(force) > params.force_limit)


class DeviceState(NamedTuple):
    position: jnp.ndarray  # (n,)
    velocity: jnp.ndarray  # (n,)


def device_step(state: DeviceState, force, params: DeviceParams, dt) -> DeviceState:
    """One semi-implicit Euler step: V+ = (V + dt F / m) / (1 + dt b / m), x+ = x + dt V+."""
    velocity = (state.velocity + dt * force / params.mass) / (1.0 + dt * params.damping / params.mass)
    return DeviceState(state.position + dt * velocity, velocity)


def device_metric(params: DeviceParams):
    """The device's (constant) Cartesian inertia Lambda (n, n), used by the coupled PC (3.17)."""
    return jnp.diag(params.mass)


class OperatorParams(NamedTuple):
    """An operator as an impedance pulling the master to a scripted reference x_ref(t).

    x_ref(t) = offset + amplitude sin(2 pi frequency t + phase) + interp(t, waypoint_times,
    waypoint_positions): sinusoids, and holds and ramps as piecewise-linear waypoints.
    """

    stiffness: jnp.ndarray  # (n,)
    damping: jnp.ndarray  # (n,)
    offset: jnp.ndarray  # (n,)
    amplitude: jnp.ndarray  # (n,)
    frequency: jnp.ndarray  # (n,) Hz
    phase: jnp.ndarray  # (n,) rad
    waypoint_times: jnp.ndarray  # (W,) s, increasing
    waypoint_positions: jnp.ndarray  # (W, n)


def operator_reference(t, params: OperatorParams):
    """x_ref(t) (n,)."""
    sine = params.amplitude * jnp.sin(2.0 * jnp.pi * params.frequency * t + params.phase)
    ramps = jnp.stack(
        [jnp.interp(t, params.waypoint_times, params.waypoint_positions[:, i]) for i in range(params.offset.shape[0])]
    )
    return params.offset + sine + ramps


def operator_force(t, master: DeviceState, params: OperatorParams):
    """F_h = K_h (x_ref(t) - x_m) - B_h V_m."""
    return params.stiffness * (operator_reference(t, params) - master.position) - params.damping * master.velocity


class WallParams(NamedTuple):
    """A unilateral wall: the half-space normal . x > position is penetrated."""

    position: jnp.ndarray  # () along the normal
    normal: jnp.ndarray  # (n,) unit
    stiffness: jnp.ndarray  # () N/m or N m/rad; 0 disables the wall
    damping: jnp.ndarray  # ()


def wall_penetration(state: DeviceState, params: WallParams):
    """How far the device is inside the wall along its normal (< 0: outside)."""
    return vdot(params.normal, state.position) - params.position


def wall_force(state: DeviceState, params: WallParams):
    """F_e = -normal max(0, k pen + b pen_rate) while pen > 0: a spring-damper that only pushes."""
    pen = wall_penetration(state, params)
    pen_rate = vdot(params.normal, state.velocity)
    push = jnp.where(pen > 0, jnp.maximum(params.stiffness * pen + params.damping * pen_rate, 0.0), 0.0)
    return -push * params.normal


class PDParams(NamedTuple):
    stiffness: jnp.ndarray  # (n,)
    damping: jnp.ndarray  # (n,)
    feedforward: jnp.ndarray  # () c in [0, 1]: the reference velocity's weight in the damping term


def pd_force(x_ref, v_ref, state: DeviceState, params: PDParams):
    """Slave local controller F_s = K_p (x_sd - x_s) + K_d (c V_sd - V_s) (Fig. 3.5 with c = 1).

    The loop hands the PD the reference of the previous step (V_sd(k-1)): with c = 1 the damper sees
    the PC-corrected reference velocity one step late, and the slave port's power contains
    c K_d V_sd(k-1) . V_sd(k), negative wherever the admittance PC makes V_sd chatter, so the slave
    termination can become ACTIVE (found: a 3-DoF concatenated case emitted 2e11 J from the slave
    port while every PO margin looked fine; the same mechanism as the SE(3) loop's
    ``twist_feedforward``, see ``se3_teleop``). The default c = 0 damps the measured velocity: spring
    to the reference + damper to ground + the passive device is a passive termination (up to the
    spring's K_p dT^2 |V_sd|^2 / 2 a step). The loops' termination audit flags an active one."""
    damping_velocity = params.feedforward * v_ref - state.velocity
    return params.stiffness * (x_ref - state.position) + params.damping * damping_velocity

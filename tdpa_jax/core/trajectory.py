"""Scripted SE(3) references: poses through waypoints with minimum-jerk blends and holds.

A reference is an offset from a start pose g_0: p(t) = p_0 + dp(t) (world frame) and
R(t) = exp([dr(t)]) R_0 (dr a world-frame rotation vector), where dp and dr pass through the
waypoints with quintic (minimum-jerk) blends, so velocity and acceleration are zero at every
waypoint; before the first and after the last waypoint the reference holds. The body twist of the
reference comes from forward-mode differentiation in t, so it is exact and consistent with the pose.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from . import lie


class PoseWaypoints(NamedTuple):
    times: jnp.ndarray  # (W,) strictly increasing [s], W >= 2
    translations: jnp.ndarray  # (W, 3) dp at each time [m], world frame
    rotations: jnp.ndarray  # (W, 3) dr at each time [rad], world-frame rotation vector


def min_jerk_blend(times, values, t):
    """Piecewise quintic through (times, values) with zero velocity/acceleration at the knots; holds outside."""
    times, values = jnp.asarray(times), jnp.asarray(values)
    segment = jnp.clip(jnp.searchsorted(times, t, side="right") - 1, 0, times.shape[0] - 2)
    t0, t1 = times[segment], times[segment + 1]
    s = jnp.clip((t - t0) / (t1 - t0), 0.0, 1.0)
    blend = s * s * s * (10.0 + s * (-15.0 + 6.0 * s))
    return values[segment] + (values[segment + 1] - values[segment]) * blend


def reference_pose(g0: lie.SE3, waypoints: PoseWaypoints, t) -> lie.SE3:
    """g_D(t): the start pose offset by the blended translation and rotation."""
    dp = min_jerk_blend(waypoints.times, waypoints.translations, t)
    dr = min_jerk_blend(waypoints.times, waypoints.rotations, t)
    return lie.SE3(lie.so3_exp(dr) @ g0.R, g0.p + dp)


def reference_pose_and_twist(g0: lie.SE3, waypoints: PoseWaypoints, t):
    """(g_D(t), D V_BD(t)): the pose and its body twist [omega; v] = [vee(R^T R-dot); R^T p-dot]."""
    t = jnp.asarray(t, g0.p.dtype)
    g, g_dot = jax.jvp(lambda s: reference_pose(g0, waypoints, s), (t,), (jnp.ones_like(t),))
    omega = lie.vee(g.R.T @ g_dot.R)
    return g, jnp.concatenate([omega, g.R.T @ g_dot.p])

"""Closed-loop whole-body control of the SAM in MJX: tracking of a scripted tool pose (section 4.5).

One control step: ``wbc.whole_body`` (one MJX position pass, one linearised velocity pass) -> Cartesian
PD (4.16) -> secondary task (4.19) -> torques (4.6)-(4.9) -> the plant (``physics.advance``): thrust allocation (4.11) and
either semi-implicit Euler from the same M and bias (the controller-model plant) or ``mjx.step`` of the
MuJoCo plant with saturating rotors and motors and the scenario's model error. Metrics are accumulated on the fly (means and extremes of Table 4.3's
quantities); a decimated trajectory is recorded for figures.

``rollout(models, config, params)`` is one scenario (``models``: ``physics.OnDevice``); ``batched_rollout``
vmaps it over any leaves of ``TrackingParams`` (gains, reference, plant parameters, initial state), so
the three controllers of Table 4.2 and randomised plants share one compilation.
"""
from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from ...core import geometric_pd, lie, trajectory
from ...core.numerics import safe_norm
from ...core.scanning import batched_from_start, recorded_scan
from . import physics, plant, rigid_tree, wbc


class TrackingConfig(NamedTuple):
    """Static structure: one compilation per distinct config."""

    steps: int
    dt: float = 0.001
    record_every: int = 10
    record_envelope: bool = False  # also each window's min and max (scanning.Envelope)


class TrackingParams(NamedTuple):
    gains: wbc.WbcGains
    reference: trajectory.PoseWaypoints  # offsets from the initial tool pose
    plant: plant.PlantParams  # the controller-model plant's parameters (its own model)
    physics: physics.PhysicsParams  # the MuJoCo plant's (used when it is the plant)
    q0: jnp.ndarray  # (13,)
    qd0: jnp.ndarray  # (13,)
    thrust_pinv: jnp.ndarray  # (8, 6) B^+
    u_max: jnp.ndarray  # () [N]
    torque_limits: jnp.ndarray  # (13,) |tau_i| limits (inf for the base)


class Sums(NamedTuple):
    abs_position_error: jnp.ndarray  # (3,) world frame [m]
    abs_rpy_error: jnp.ndarray  # (3,) RPY of R_D^T R_T [rad]
    base_sq: jnp.ndarray  # ||q_1-6||^2
    manipulability: jnp.ndarray
    tau_x: jnp.ndarray  # norms
    tau_n: jnp.ndarray
    tau_mu: jnp.ndarray
    thrust_feasible: jnp.ndarray  # steps with 0 <= u <= u_max
    torque_saturated: jnp.ndarray  # steps with a commanded arm torque beyond its limit


class Extremes(NamedTuple):
    position_error: jnp.ndarray  # max ||p_T - p_D||
    rotation_error: jnp.ndarray  # max geodesic angle of R_D^T R_T
    thrust_max: jnp.ndarray
    thrust_min_neg: jnp.ndarray  # max of -min(u): the most negative thrust, negated
    torque_ratio: jnp.ndarray  # max |tau_i| / limit_i over the arm joints (commanded)
    limit_excess: jnp.ndarray  # max applied actuator force outside its range (the MuJoCo plant: 0)
    finite: jnp.ndarray  # bool: every state finite so far


class TrackingState(NamedTuple):
    plant: physics.SamPlantState
    k: jnp.ndarray  # step index
    g0: lie.SE3  # initial tool pose, the origin of the reference
    sums: Sums
    extremes: Extremes


class TrackingRecord(NamedTuple):
    t: jnp.ndarray
    p_tool: jnp.ndarray
    p_desired: jnp.ndarray
    rpy_tool: jnp.ndarray
    rpy_desired: jnp.ndarray
    tau_x: jnp.ndarray  # norms
    tau_n: jnp.ndarray
    tau_mu: jnp.ndarray
    base_sq: jnp.ndarray
    manipulability: jnp.ndarray
    thrusts: jnp.ndarray  # (8,) commanded by the allocation
    thrusts_applied: jnp.ndarray  # (8,) what the rotors gave (= commanded for the controller-model plant)


class TrackingSummary(NamedTuple):
    mean_abs_position_error: jnp.ndarray  # (3,) x_e, y_e, z_e of Table 4.3
    mean_abs_rpy_error: jnp.ndarray  # (3,) phi_e, theta_e, psi_e
    mean_base_sq: jnp.ndarray  # q_1-6
    mean_manipulability: jnp.ndarray  # w(q)
    mean_tau_x: jnp.ndarray
    mean_tau_n: jnp.ndarray
    mean_tau_mu: jnp.ndarray
    max_position_error: jnp.ndarray
    max_rotation_error: jnp.ndarray
    thrust_feasible_fraction: jnp.ndarray
    max_thrust: jnp.ndarray
    min_thrust: jnp.ndarray
    peak_torque_ratio: jnp.ndarray
    thrust_saturated_fraction: jnp.ndarray
    torque_saturated_fraction: jnp.ndarray
    actuator_limit_excess: jnp.ndarray  # the largest applied actuator force outside its range (MuJoCo: 0)
    finite: jnp.ndarray


def init(models: physics.OnDevice, params: TrackingParams) -> TrackingState:
    """The initial state; ``models`` carry the scenario's parameters (``_with_params``, as in ``step``)."""
    kin = rigid_tree.kinematics(models.mx, params.q0)
    dtype = params.q0.dtype
    zero = jnp.zeros((), dtype)
    return TrackingState(
        plant=physics.init_plant(models.physics_mx, params.q0, params.qd0), k=jnp.zeros((), jnp.int32),
        g0=lie.SE3(kin.site_rot[models.sites.tool], kin.site_pos[models.sites.tool]),
        sums=Sums(jnp.zeros(3, dtype), jnp.zeros(3, dtype), *([zero] * 7)),
        extremes=Extremes(zero, zero, jnp.array(-jnp.inf, dtype), jnp.array(-jnp.inf, dtype), zero, zero, jnp.array(True)),
    )


def _with_params(models: physics.OnDevice, params: TrackingParams) -> physics.OnDevice:
    """The models with a scenario's parameters applied (once per rollout, outside the scan)."""
    mx = plant.apply_params(models.mx, params.plant)
    physics_mx = None if models.physics_mx is None else physics.apply_physics(models.physics_mx, models.handles, params.physics)
    return models._replace(mx=mx, physics_mx=physics_mx)


def step(models: physics.OnDevice, config: TrackingConfig, params: TrackingParams, state: TrackingState):
    """One 1 kHz control and integration step; returns (state, TrackingRecord).

    ``models`` must already carry the scenario's parameters (``rollout`` applies them once, outside the scan)."""
    mx, sites = models.mx, models.sites
    q, qd = state.plant.q, state.plant.qd
    t = state.k.astype(q.dtype) * config.dt
    wb = wbc.whole_body(mx, sites, q, qd, unrolled_factorisations=models.unrolled_factorisations)
    g_tool = lie.SE3(wb.R_world_tool, wb.p_world_tool)
    g_des, V_des = trajectory.reference_pose_and_twist(state.g0, params.reference, t)
    g = params.gains
    F_x = geometric_pd.pd_wrench(g_des, V_des, g_tool, wb.V, g.k_v, g.k_w, g.K_D)
    F_n = wbc.secondary_force(q, qd, wb.manipulability_gradient, g)
    tau = wbc.torques(wb, F_x, F_n, g)
    zero_wrench = jnp.zeros(6, q.dtype)
    plant_state, actuation, _ = physics.advance(models.physics_mx, models.handles, state.plant, wb, tau.tau, zero_wrench,
                                                params.plant.damping, params.thrust_pinv, params.u_max,
                                                params.torque_limits, config.dt)
    u = actuation.thrust_commanded
    q_next, qd_next = plant_state.q, plant_state.qd

    position_error = wb.p_world_tool - g_des.p
    R_err = g_des.R.T @ wb.R_world_tool
    norms = [safe_norm(x) for x in (tau.tau_x, tau.tau_n, tau.tau_mu)]
    base_sq = jnp.sum(q[:6] ** 2)
    sums = Sums(jnp.abs(position_error), jnp.abs(lie.rpy(R_err)), base_sq, wb.manipulability, *norms,
                (~actuation.thrust_saturated).astype(q.dtype), actuation.torque_saturated.astype(q.dtype))
    sums = jax.tree.map(jnp.add, state.sums, sums)
    e = state.extremes
    extremes = Extremes(
        position_error=jnp.maximum(e.position_error, safe_norm(position_error)),
        rotation_error=jnp.maximum(e.rotation_error, lie.so3_distance(R_err)),
        thrust_max=jnp.maximum(e.thrust_max, jnp.max(u)),
        thrust_min_neg=jnp.maximum(e.thrust_min_neg, -jnp.min(u)),
        torque_ratio=jnp.maximum(e.torque_ratio, jnp.max(jnp.abs(tau.tau) / params.torque_limits)),
        limit_excess=jnp.maximum(e.limit_excess, actuation.limit_excess),
        finite=e.finite & jnp.all(jnp.isfinite(q_next)) & jnp.all(jnp.isfinite(qd_next)),
    )
    record = TrackingRecord(t, wb.p_world_tool, g_des.p, lie.rpy(wb.R_world_tool), lie.rpy(g_des.R), *norms,
                            base_sq, wb.manipulability, u, actuation.thrust_applied)
    return TrackingState(plant_state, state.k + 1, state.g0, sums, extremes), record


def summarize(state: TrackingState, steps: int) -> TrackingSummary:
    s, e, n = state.sums, state.extremes, float(max(steps, 1))
    return TrackingSummary(
        mean_abs_position_error=s.abs_position_error / n, mean_abs_rpy_error=s.abs_rpy_error / n,
        mean_base_sq=s.base_sq / n, mean_manipulability=s.manipulability / n,
        mean_tau_x=s.tau_x / n, mean_tau_n=s.tau_n / n, mean_tau_mu=s.tau_mu / n,
        max_position_error=e.position_error, max_rotation_error=e.rotation_error,
        thrust_feasible_fraction=s.thrust_feasible / n, max_thrust=e.thrust_max, min_thrust=-e.thrust_min_neg,
        peak_torque_ratio=e.torque_ratio, thrust_saturated_fraction=1.0 - s.thrust_feasible / n,
        torque_saturated_fraction=s.torque_saturated / n, actuator_limit_excess=e.limit_excess, finite=e.finite,
    )


def rollout(models: physics.OnDevice, config: TrackingConfig, params: TrackingParams, state: TrackingState | None = None):
    """(final state, TrackingSummary, TrackingRecord trajectory or None; a ``scanning.Envelope`` of them with
    record_envelope), from ``state`` (default: ``init``)."""
    models = _with_params(models, params)
    body = functools.partial(step, models, config, params)
    state = init(models, params) if state is None else state
    state, records = recorded_scan(body, state, config.steps, config.record_every, config.record_envelope)
    return state, summarize(state, config.steps), records


def batched_rollout(models: physics.OnDevice, config: TrackingConfig, in_axes: TrackingParams):
    """A jitted function params -> (TrackingSummary, trajectory), vmapped over ``in_axes`` (0 / None leaves)."""
    def start(params):
        return init(_with_params(models, params), params)

    def run_from(params, state):
        _, summary, records = rollout(models, config, params, state)
        return summary, records

    return jax.jit(batched_from_start(start, run_from, in_axes))

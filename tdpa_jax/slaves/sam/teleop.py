"""The SAM as the slave of the SE(3) P-F loop (thesis chapter 5): ``se3_teleop`` with the whole-body
controller of chapter 4 driving the tool.

Per step the slave model computes everything of (4.1)-(4.9) from one MJX position pass and one
linearised velocity pass on the controller's model (``wbc.whole_body``): the tool pose and twist, Lambda_x(q)^-1 for the coupled
admittance PC (3.21), and tau = (4.6)-(4.9) with the loop's tool wrench F_s and the secondary task
(4.19). The plant (``physics.advance``) realises tau: the controller-model plant integrates
semi-implicit Euler with tau + J^T F_env from the same pass (the loop's plane wall); the MuJoCo plant
allocates the thrusts (4.11), saturates rotors and motors and steps ``mjx.step`` on the plant model,
whose contact with the wall gives F_env. The scenario's parameters are applied to both models once per
rollout (``make_slave``), not per step.
"""
from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from ...core import lie
from ...loops import se3_teleop
from . import physics, plant, wbc


class SamSlaveParams(NamedTuple):
    wbc: wbc.WbcGains
    plant: plant.PlantParams  # the controller-model plant's (its own model)
    physics: physics.PhysicsParams  # the MuJoCo plant's
    q0: jnp.ndarray  # (13,) the initial configuration; the master starts at its tool pose
    thrust_pinv: jnp.ndarray  # (8, 6)
    u_max: jnp.ndarray  # ()
    torque_limits: jnp.ndarray  # (13,) |tau_i| limits (inf for the base)


# jitted so the loop's init and its step share one trace of it (the whole-body pass is most of a SAM
# step's tracing time: ch5-sam-teleop's second compile 33 -> 26 s with recorded_scan's jit, bench/RESULTS.md)
_whole_body = jax.jit(wbc.whole_body, static_argnums=1, static_argnames="unrolled_factorisations")


class SamSlave(NamedTuple):
    models: physics.OnDevice  # with the case's parameters applied

    def init(self, params: SamSlaveParams) -> physics.SamPlantState:
        return physics.init_plant(self.models.physics_mx, params.q0, jnp.zeros_like(params.q0))

    def sense(self, params: SamSlaveParams, state: physics.SamPlantState) -> se3_teleop.SlaveSense:
        wb = _whole_body(self.models.mx, self.models.sites, state.q, state.qd,
                         unrolled_factorisations=self.models.unrolled_factorisations)
        return se3_teleop.SlaveSense(lie.SE3(wb.R_world_tool, wb.p_world_tool), wb.V, wb.Lambda_x_inv, wb.Lambda_x, wb)

    def limit(self, params: SamSlaveParams, wrench):
        """The PD's command as it is: the SAM's limits are its rotors' and joints' (``advance`` reports them)."""
        return wrench, jnp.array(False)

    def advance(self, params: SamSlaveParams, state: physics.SamPlantState, sense, wrench_control, wrench_env, dt):
        wb = sense.cache
        F_n = wbc.secondary_force(state.q, state.qd, wb.manipulability_gradient, params.wbc)
        tau = wbc.torques(wb, wrench_control, F_n, params.wbc).tau
        m = self.models
        state, act, wrench = physics.advance(m.physics_mx, m.handles, state, wb, tau, wrench_env, params.plant.damping,
                                             params.thrust_pinv, params.u_max, params.torque_limits, dt)
        report = se3_teleop.SlaveReport(~act.thrust_saturated, act.torque_saturated, act.limit_excess, wrench)
        return state, report


def make_slave(models: physics.OnDevice):
    """params -> SamSlave with the case's parameters applied to both models (once, outside the scan)."""
    def slave(params):
        p = params.slave
        physics_mx = None if models.physics_mx is None else physics.apply_physics(models.physics_mx, models.handles, p.physics)
        return SamSlave(models._replace(mx=plant.apply_params(models.mx, p.plant), physics_mx=physics_mx))

    return slave


def rollout(models: physics.OnDevice, config: se3_teleop.SE3TeleopConfig, params: se3_teleop.SE3TeleopParams):
    """(final state, se3_teleop.Summary, se3_teleop.Output trajectory or None)."""
    return se3_teleop.rollout(make_slave(models)(params), config, params)


def batched_rollout(models: physics.OnDevice, config: se3_teleop.SE3TeleopConfig, in_axes: se3_teleop.SE3TeleopParams):
    """A jitted function params -> (Summary, trajectory), vmapped over ``in_axes`` (0 / None leaves)."""
    return se3_teleop.batched_rollout(make_slave(models), config, in_axes)

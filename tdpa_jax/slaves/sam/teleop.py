"""The SAM as the slave of the SE(3) P-F loop (thesis chapter 5): ``se3_teleop`` with the whole-body
controller of chapter 4 driving the tool.

Per step the slave model computes everything of (4.1)-(4.9) from one linearised MJX pass
(``wbc.whole_body``): the tool pose and twist, Lambda_x(q)^-1 for the coupled admittance PC (3.21),
and, for the physics, tau = (4.6)-(4.9) with the loop's tool wrench F_s, the secondary task (4.19),
the thrusts (4.11) (their feasibility is the slave's check), and semi-implicit Euler with
tau + J^T F_env. The plant parameters are applied to the MJX model once per rollout (``make_slave``),
not per step.
"""
from __future__ import annotations

from typing import Any, NamedTuple

import jax.numpy as jnp

from ...core import lie
from ...loops import se3_teleop
from . import plant, thrust, wbc


class SamSlaveParams(NamedTuple):
    wbc: wbc.WbcGains
    plant: plant.PlantParams
    q0: jnp.ndarray  # (13,) the initial configuration; the master starts at its tool pose
    thrust_pinv: jnp.ndarray  # (8, 6)
    u_max: jnp.ndarray  # ()


class SamSlaveState(NamedTuple):
    q: jnp.ndarray
    qd: jnp.ndarray


class SamSlave(NamedTuple):
    mx: Any  # the MJX model with the case's plant parameters applied
    sites: plant.Sites

    def init(self, params: SamSlaveParams) -> SamSlaveState:
        return SamSlaveState(params.q0, jnp.zeros_like(params.q0))

    def sense(self, params: SamSlaveParams, state: SamSlaveState) -> se3_teleop.SlaveSense:
        wb = wbc.whole_body(self.mx, self.sites, state.q, state.qd)
        return se3_teleop.SlaveSense(lie.SE3(wb.R_world_tool, wb.p_world_tool), wb.V, wb.Lambda_x_inv, wb.Lambda_x, wb)

    def advance(self, params: SamSlaveParams, state: SamSlaveState, sense, wrench_control, wrench_env, dt):
        wb = sense.cache
        F_n = wbc.secondary_force(state.q, state.qd, wb.manipulability_gradient, params.wbc)
        tau = wbc.torques(wb, wrench_control, F_n, params.wbc).tau
        u = thrust.thrusts(params.thrust_pinv, thrust.base_wrench(wb.J_platform, tau))
        q, qd, _ = plant.semi_implicit_euler(wb.M, wb.bias, params.plant.damping, state.q, state.qd,
                                             tau + wb.J_tool.T @ wrench_env, dt)
        return SamSlaveState(q, qd), thrust.feasible(u, params.u_max)


def make_slave(mx, sites):
    """params -> SamSlave with the case's plant parameters applied (once, outside the scan)."""
    return lambda params: SamSlave(plant.apply_params(mx, params.slave.plant), sites)


def rollout(mx, sites, config: se3_teleop.SE3TeleopConfig, params: se3_teleop.SE3TeleopParams):
    """(final state, se3_teleop.Summary, se3_teleop.Output trajectory or None)."""
    return se3_teleop.rollout(make_slave(mx, sites)(params), config, params)


def batched_rollout(mx, sites, config: se3_teleop.SE3TeleopConfig, in_axes: se3_teleop.SE3TeleopParams):
    """A jitted function params -> (Summary, trajectory), vmapped over ``in_axes`` (0 / None leaves)."""
    return se3_teleop.batched_rollout(make_slave(mx, sites), config, in_axes)

"""Time-delayed bilateral teleoperation of the SAM's Cartesian space (thesis chapter 5), one scan step.

P-F architecture on SE(3): a 6-DoF Cartesian master (``cartesian``) driven by an SE(3) operator
impedance; master body twist V_m and its input energy go through the forward channel; on the slave
side the SE(3) compensator twist V_ad (3.39)-(3.40) is added to the delayed twist V~_sd (frame D~,
the delayed master frame), the sum is mapped to the slave reference frame D by Ad_{g_E}^-1 (3.37),
the coupled admittance PC (3.21)-(3.24) with the slave's Cartesian inertia Lambda_x(q) removes what
the PO requires, and the slave reference g_D integrates V_sd (3.34); the whole-body controller's
tool wrench F_s (the SE(3) PD (4.16) toward g_D) and its energy go back; the coupled impedance PC
(3.17)-(3.20) with the master inertia acts on the master. Drift g_E = g_D~^-1 g_D (3.36).

Frames: each port uses its own coordinates consistently (master port: F^ . V_m in the master body
frame; slave port: F_s . V_sd in D, the tool's reference frame), which is all the energy
bookkeeping of the TDPN needs. g_E of step k-1 gives Ad in (3.37), as V_ad (3.39) uses it.

The slave's local controller: F_s = -[k_w log R_DT; k_v R_DT^T p_DT] - K_D (V_tool - c Ad V_sd(k-1)),
(4.16) with the desired twist scaled by ``twist_feedforward`` c. Default c = 0 (damping on the tool
twist, the desired pose carries the motion): the slave port (spring + damper to ground + the
decoupled task dynamics) is then passive in discrete time up to the spring's k dT^2 |V_sd|^2 / 2 a
step. With c = 1 ((4.16) verbatim) the damper sees the PC-corrected twist one step late, and
sum_k F_s(k) . V_sd(k) contains c K_D V_sd(k-1) . V_sd(k), which is negative wherever the PC makes
V_sd chatter: the slave port becomes ACTIVE. Measured at 700 ms RTT (ch5-sam-teleop, float64):
c = 1 emitted E_in^S = 75 J against 16 J received, both PCs removed ~300 J, and master and slave
kept oscillating (0.1 m) after the motion; c = 0 emitted 0.1 J and settled. Solving the PD and the
PC in the same step (an exact feedthrough admittance PC) was tried and dropped: the damper's power
K_D V_sd . V_sd then has to come from the master's energy and the slave locked (PC active 90 %).

Order within step k as in ``teleop`` (two-phase packets): samples, ports, energies, PCs, references,
physics (master device; SAM with tau (4.6)-(4.9) + J^T F_env, semi-implicit Euler).
"""
from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from .. import cartesian, channel, drift, geometric_pd, lie, passivity
from ..scanning import recorded_scan
from ..teleop import passivity_tolerance
from . import plant, thrust, wbc


class SamTeleopConfig(NamedTuple):
    steps: int
    dt: float = 0.001
    max_delay_steps: int = 512
    record_every: int = 10


class SamTeleopParams(NamedTuple):
    master: cartesian.CartesianDeviceParams
    operator: cartesian.PoseOperatorParams
    wbc: wbc.WbcGains
    plant: plant.PlantParams
    q0: jnp.ndarray  # (13,) the slave's initial configuration; the master starts at its tool pose
    k_rot: jnp.ndarray  # () k_R of (3.39), in (0, 2); 0 disables
    K_trans: jnp.ndarray  # (3, 3) K_T of (3.40), eigenvalues in (0, 2); 0 disables
    twist_feedforward: jnp.ndarray  # () c in [0, 1]: the slave PD damps V_tool - c Ad V_sd(k-1); see the module docstring
    wall: cartesian.PlaneWallParams
    forward: channel.ChannelParams
    backward: channel.ChannelParams
    thrust_pinv: jnp.ndarray  # (8, 6)
    u_max: jnp.ndarray  # ()


class SamMetrics(NamedTuple):
    min_passivity_margin: jnp.ndarray
    pos_drift_max: jnp.ndarray
    rot_drift_max: jnp.ndarray
    peak_force_master: jnp.ndarray  # |force part| of the wrench on the master [N]
    peak_torque_master: jnp.ndarray  # [N m]
    peak_force_slave: jnp.ndarray  # of F_s, tool frame
    peak_torque_slave: jnp.ndarray
    pc_steps_master: jnp.ndarray
    pc_steps_slave: jnp.ndarray
    thrust_feasible_steps: jnp.ndarray
    finite: jnp.ndarray


class SamTeleopState(NamedTuple):
    k: jnp.ndarray
    master: cartesian.CartesianState
    master_pose0: lie.SE3
    q: jnp.ndarray
    qd: jnp.ndarray
    g_ref: lie.SE3  # g_D, the slave reference
    V_ref: jnp.ndarray  # D V_sd of the last step
    g_delayed: lie.SE3  # g_D~, the delayed master pose
    forward: channel.ChannelState
    backward: channel.ChannelState
    port_master: passivity.PortEnergy
    port_slave: passivity.PortEnergy
    metrics: SamMetrics


class SamTeleopOutput(NamedTuple):
    t: jnp.ndarray
    p_master: jnp.ndarray
    rpy_master: jnp.ndarray
    p_slave: jnp.ndarray
    rpy_slave: jnp.ndarray
    p_ref: jnp.ndarray
    rpy_ref: jnp.ndarray
    wrench_master: jnp.ndarray  # F_m on the master (6,)
    wrench_slave: jnp.ndarray  # F_s (6,)
    wrench_env: jnp.ndarray  # F_env on the tool (6,)
    energy_in_master: jnp.ndarray
    energy_out_master: jnp.ndarray
    energy_pc_master: jnp.ndarray
    energy_in_slave: jnp.ndarray
    energy_out_slave: jnp.ndarray
    energy_pc_slave: jnp.ndarray
    pos_drift: jnp.ndarray
    rot_drift: jnp.ndarray
    drift_prev: lie.SE3  # g_E(k-1): for checking the contraction (3.46)/(3.48)
    drift_now: lie.SE3  # g_E(k)
    v_delayed: jnp.ndarray  # D~ V~_sd(k)
    v_drift_comp: jnp.ndarray  # D~ V_ad(k)
    pc_active_master: jnp.ndarray
    pc_active_slave: jnp.ndarray


class SamSummary(NamedTuple):
    pos_drift_final: jnp.ndarray
    rot_drift_final: jnp.ndarray
    pos_drift_max: jnp.ndarray
    rot_drift_max: jnp.ndarray
    peak_force_master: jnp.ndarray
    peak_torque_master: jnp.ndarray
    peak_force_slave: jnp.ndarray
    peak_torque_slave: jnp.ndarray
    min_passivity_margin: jnp.ndarray
    energy_throughput: jnp.ndarray
    pc_fraction_master: jnp.ndarray
    pc_fraction_slave: jnp.ndarray
    thrust_feasible_fraction: jnp.ndarray
    finite: jnp.ndarray


def _tool_pose(mx, sites, q) -> lie.SE3:
    d = plant.position_pass(mx, q)
    return lie.SE3(d.site_xmat[sites.tool], d.site_xpos[sites.tool])


def init(mx, sites, config: SamTeleopConfig, params: SamTeleopParams) -> SamTeleopState:
    """The initial state; ``mx`` has ``params.plant`` applied (as in ``step``)."""
    dtype = params.q0.dtype
    g0 = _tool_pose(mx, sites, params.q0)
    zero, izero = jnp.zeros((), dtype), jnp.array(0, jnp.int32)
    ch = functools.partial(channel.init, 6, 1, config.max_delay_steps, dtype)
    return SamTeleopState(
        k=izero, master=cartesian.CartesianState(g0, jnp.zeros(6, dtype)), master_pose0=g0,
        q=params.q0, qd=jnp.zeros_like(params.q0), g_ref=g0, V_ref=jnp.zeros(6, dtype), g_delayed=g0,
        forward=ch(), backward=ch(), port_master=passivity.init_port(1, dtype), port_slave=passivity.init_port(1, dtype),
        metrics=SamMetrics(jnp.array(jnp.inf, dtype), zero, zero, zero, zero, zero, zero, izero, izero, izero, jnp.array(True)),
    )


def step(mx, sites, config: SamTeleopConfig, params: SamTeleopParams, state: SamTeleopState):
    """One P-F step on SE(3) (module docstring). Returns (state, SamTeleopOutput).

    ``mx`` must already carry ``params.plant`` (``rollout`` applies it once, outside the scan)."""
    k, dt = state.k, jnp.asarray(config.dt, state.q.dtype)
    wb = wbc.whole_body(mx, sites, state.q, state.qd)
    g_tool = lie.SE3(wb.R_world_tool, wb.p_world_tool)
    # 1. samples: F_s toward the reference of step k-1, the master twist
    force_slave = geometric_pd.pd_wrench(state.g_ref, params.twist_feedforward * state.V_ref, g_tool, wb.V,
                                         params.wbc.k_v, params.wbc.k_w, params.wbc.K_D)
    v_master = state.master.twist
    fwd = channel.send_sample(state.forward, v_master, k, params.forward)
    bwd = channel.send_sample(state.backward, force_slave, k, params.backward)
    fwd, v_delayed = channel.receive_sample(fwd, k)
    bwd, force_hat = channel.receive_sample(bwd, k)
    # 2. ports; the compensator twist (D~ frame) mapped into D by Ad_{g_E}^-1 (3.37)
    g_drift = drift.se3_drift(state.g_delayed, state.g_ref)
    port_m = passivity.update_port(state.port_master, passivity.port_power(force_hat, v_master, True), dt)
    v_drift_comp = drift.se3_velocity(g_drift, params.k_rot, params.K_trans, dt)
    v_in = lie.adjoint(lie.inverse(g_drift)) @ (v_delayed + v_drift_comp)
    port_s = passivity.update_port(state.port_slave, -passivity.port_power(force_slave, v_in, True), dt)
    # 3. energies
    fwd = channel.send_energy(fwd, port_m.energy_in)
    bwd = channel.send_energy(bwd, port_s.energy_in)
    fwd, energy_in_master_rx = channel.receive_energy(fwd)
    bwd, energy_in_slave_rx = channel.receive_energy(bwd)
    # 4. coupled PCs: impedance with the master inertia, admittance with Lambda_x(q)^-1 (3.21)
    # rounding-level deficits pass (see passivity.pc_gain): a quarter of the verdict's tolerance
    rounding = 0.25 * passivity_tolerance(energy_in_master_rx + energy_in_slave_rx, dt.dtype)
    observed_m = passivity.observe(port_m, energy_in_slave_rx)
    pc_m = passivity.pc_correction(observed_m, v_master, params.master.inertia, dt, True, rounding)
    wrench_master = -force_hat - pc_m.correction
    observed_s = passivity.observe(port_s, energy_in_master_rx)
    pc_s = passivity.pc_correction(observed_s, force_slave, wb.Lambda_x_inv, dt, True, rounding)
    V_ref = v_in - pc_s.correction
    port_m = port_m._replace(energy_pc=port_m.energy_pc + pc_m.dissipated)
    port_s = port_s._replace(energy_pc=port_s.energy_pc + pc_s.dissipated)
    margin = jnp.minimum((observed_m + pc_m.dissipated).min(), (observed_s + pc_s.dissipated).min())
    # 5. references (3.34)-(3.36)
    g_ref = lie.integrate_body(state.g_ref, V_ref, dt)
    g_delayed = lie.integrate_body(state.g_delayed, v_delayed, dt)
    g_drift_now = drift.se3_drift(g_delayed, g_ref)
    # 6. physics
    t = k.astype(dt.dtype) * dt
    wrench_operator = cartesian.operator_wrench(t, state.master_pose0, state.master, params.operator)
    master = cartesian.cartesian_step(state.master, wrench_operator + wrench_master, params.master, dt)
    wrench_env = cartesian.plane_wall_wrench(g_tool, wb.V, params.wall)
    F_n = wbc.secondary_force(state.q, state.qd, wb.manipulability_gradient, params.wbc)
    tau = wbc.torques(wb, force_slave, F_n, params.wbc).tau
    u = thrust.thrusts(params.thrust_pinv, thrust.base_wrench(wb.J_platform, tau))
    q, qd, _ = plant.semi_implicit_euler(wb.M, wb.bias, params.plant.damping, state.q, state.qd,
                                         tau + wb.J_tool.T @ wrench_env, dt)

    pos_drift, rot_drift = jnp.linalg.norm(g_drift_now.p), lie.so3_distance(g_drift_now.R)
    m = state.metrics
    metrics = SamMetrics(
        min_passivity_margin=jnp.minimum(m.min_passivity_margin, margin),
        pos_drift_max=jnp.maximum(m.pos_drift_max, pos_drift), rot_drift_max=jnp.maximum(m.rot_drift_max, rot_drift),
        peak_force_master=jnp.maximum(m.peak_force_master, jnp.linalg.norm(wrench_master[3:])),
        peak_torque_master=jnp.maximum(m.peak_torque_master, jnp.linalg.norm(wrench_master[:3])),
        peak_force_slave=jnp.maximum(m.peak_force_slave, jnp.linalg.norm(force_slave[3:])),
        peak_torque_slave=jnp.maximum(m.peak_torque_slave, jnp.linalg.norm(force_slave[:3])),
        pc_steps_master=m.pc_steps_master + jnp.any(pc_m.active).astype(jnp.int32),
        pc_steps_slave=m.pc_steps_slave + jnp.any(pc_s.active).astype(jnp.int32),
        thrust_feasible_steps=m.thrust_feasible_steps + thrust.feasible(u, params.u_max).astype(jnp.int32),
        finite=m.finite & jnp.all(jnp.isfinite(q)) & jnp.all(jnp.isfinite(master.twist)),
    )
    new_state = SamTeleopState(k + 1, master, state.master_pose0, q, qd, g_ref, V_ref, g_delayed, fwd, bwd, port_m, port_s, metrics)
    out = SamTeleopOutput(
        t=t + dt, p_master=master.pose.p, rpy_master=lie.rpy(master.pose.R), p_slave=wb.p_world_tool,
        rpy_slave=lie.rpy(wb.R_world_tool), p_ref=g_ref.p, rpy_ref=lie.rpy(g_ref.R), wrench_master=wrench_master,
        wrench_slave=force_slave, wrench_env=wrench_env,
        energy_in_master=port_m.energy_in[0], energy_out_master=port_m.energy_out[0], energy_pc_master=port_m.energy_pc[0],
        energy_in_slave=port_s.energy_in[0], energy_out_slave=port_s.energy_out[0], energy_pc_slave=port_s.energy_pc[0],
        pos_drift=pos_drift, rot_drift=rot_drift, drift_prev=g_drift, drift_now=g_drift_now,
        v_delayed=v_delayed, v_drift_comp=v_drift_comp,
        pc_active_master=jnp.any(pc_m.active), pc_active_slave=jnp.any(pc_s.active),
    )
    return new_state, out


def summarize(state: SamTeleopState, steps: int) -> SamSummary:
    m, n = state.metrics, float(max(steps, 1))
    g_E = drift.se3_drift(state.g_delayed, state.g_ref)
    return SamSummary(
        pos_drift_final=jnp.linalg.norm(g_E.p), rot_drift_final=lie.so3_distance(g_E.R),
        pos_drift_max=m.pos_drift_max, rot_drift_max=m.rot_drift_max,
        peak_force_master=m.peak_force_master, peak_torque_master=m.peak_torque_master,
        peak_force_slave=m.peak_force_slave, peak_torque_slave=m.peak_torque_slave,
        min_passivity_margin=m.min_passivity_margin,
        energy_throughput=state.port_master.energy_in[0] + state.port_slave.energy_in[0],
        pc_fraction_master=m.pc_steps_master / n, pc_fraction_slave=m.pc_steps_slave / n,
        thrust_feasible_fraction=m.thrust_feasible_steps / n, finite=m.finite,
    )


def rollout(mx, sites, config: SamTeleopConfig, params: SamTeleopParams):
    """(final state, SamSummary, SamTeleopOutput trajectory or None)."""
    mx = plant.apply_params(mx, params.plant)
    body = functools.partial(step, mx, sites, config, params)
    state, records = recorded_scan(body, init(mx, sites, config, params), config.steps, config.record_every)
    return state, summarize(state, config.steps), records


def batched_rollout(mx, sites, config: SamTeleopConfig, in_axes: SamTeleopParams):
    """A jitted function params -> (SamSummary, trajectory), vmapped over ``in_axes`` (0 / None leaves)."""
    def run(params):
        _, summary, records = rollout(mx, sites, config, params)
        return summary, records

    return jax.jit(jax.vmap(run, in_axes=(in_axes,)))

"""Time-delayed bilateral teleoperation on SE(3), one scan step, for any 6-DoF Cartesian slave.

P-F architecture: a 6-DoF Cartesian master (``cartesian``) driven by an SE(3) operator impedance;
master body twist V_m and its input energy go through the forward channel; on the slave side the
SE(3) compensator twist V_ad (3.39)-(3.40) is added to the delayed twist V~_sd (frame D~, the
delayed master frame), the sum is mapped to the slave reference frame D by Ad_{g_E}^-1 (3.37), the
admittance PC removes what the PO requires, and the slave reference g_D integrates V_sd (3.34); the
slave's Cartesian PD wrench F_s toward g_D (4.16) and its energy go back; the impedance PC acts on
the master. Drift g_E = g_D~^-1 g_D (3.36). PO-PC coupled (3.17)-(3.24), with the master inertia
and the slave's Lambda^-1, or concatenated (3.13)-(3.16), one per DoF of [omega; v]
(``SE3TeleopConfig.coupled``).

The slave is a model object: the SAM under its whole-body controller (``sam.teleop.SamSlave``) or a
Cartesian device (``DeviceSlave``, the HUG-like slave of section 3.6.3), with ``init(params)``,
``sense(params, state) -> SlaveSense``, ``limit(params, F_s) -> (applied F_s, saturated)`` (a device's
force and torque limits; the SAM's are its actuators') and ``advance(...) -> (state, SlaveReport)``;
a slave whose step is cheap sets ``unroll_off_cpu`` (``scanning.recorded_scan``: the rollout's scan unrolled
that many steps on a GPU when it records nothing; absent: 1, as the SAM's MJX step needs).
The master device's limits (``cartesian.saturate``) clip the wrench it is commanded: the port's, or
with the master filter the coupling's; where the port's is clipped, the PO counts what the applied
wrench dissipated, as in ``teleop``.

Frames (``port_maps``): each port's power is a wrench times a twist of one frame. Master port:
F^ . V_m in the master body frame (= D~ on the slave side). Slave port: wrench_D . V_sd in D, the
tool's reference frame, with wrench_D = Ad_{g_DT}^-T F_s the PD's tool-frame wrench F_s as the wrench
on D (its spring part is k_v p_DT in D, not the tool-frame k_v R_DT^T p_DT). The twist goes D~ -> D
by Ad_{g_E}^-1 (3.37) and the returned wrench D -> D~ by its dual Ad_{g_E}^-T, so at zero delay the
channel delivers at one port exactly the power it takes at the other, drift or not (before, with
F_s sent unmapped, the channel gained or lost energy under drift by construction and the POs absorbed
it). The admittance PC acts in D too, along Ad_{g_DT} Lambda^-1 Ad_{g_DT}^T. g_E of step k-1 gives
Ad in (3.37), as V_ad (3.39) uses it.

The slave's PD: F_s = -[k_w log R_DT; k_v R_DT^T p_DT] - K_D (V_tool - c Ad V_sd(k-1)), (4.16) with the
desired twist scaled by ``twist_feedforward`` c. Default c = 0 (damping on the tool twist, the
desired pose carries the motion): the slave port (spring + damper to ground + passive slave
dynamics) is then passive in discrete time up to the spring's k dT^2 |V_sd|^2 / 2 a step. With c = 1
((4.16) verbatim) the damper sees the PC-corrected twist one step late, and sum_k F_s(k) . V_sd(k)
contains c K_D V_sd(k-1) . V_sd(k), negative wherever the PC makes V_sd chatter: the slave port
becomes ACTIVE. Measured on the SAM at 700 ms RTT (ch5-sam-teleop, float64): c = 1 emitted
E_in^S = 75 J against 16 J received, both PCs removed ~300 J, and master and slave kept oscillating
(0.1 m) after the motion; c = 0 emitted 0.1 J and settled. Solving the PD and the PC in the same step
(an exact feedthrough admittance PC) was tried and dropped: the damper's power K_D V_sd . V_sd then
has to come from the master's energy and the slave locked (PC active 90 % of the steps).

Master filter (``SE3TeleopConfig.master_filter``): the passive filter the thesis suggests for the
impedance PC's high-frequency master forces (section 3.6.3). The network's master port is a virtual
proxy (inertia Lambda_p) instead of the device; the PC acts on the proxy, and the device is coupled
to it by an SE(3) spring-damper (4.16) with the exact reaction on the proxy. Mass, spring and damper
are passive, so the loop's passivity argument is unchanged; the device feels the PC's chatter
through a second-order low-pass.

Order within step k as in ``teleop`` (two-phase packets): samples, ports, energies, PCs, references,
physics (master device and proxy; the slave model with F_s + F_env).
"""
from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from ..devices import cartesian
from ..core import channel, drift, geometric_pd, lie, passivity, schedule, verdicts
from ..core.numerics import safe_norm, safe_sqrt, step_fraction
from ..core.products import spd_solve_elementwise
from ..core.scanning import batched_from_start, recorded_scan
from .teleop import UNROLL_OFF_CPU


class SE3TeleopConfig(NamedTuple):
    steps: int
    dt: float = 0.001
    max_delay_steps: int = 512
    record_every: int = 10
    record_envelope: bool = False  # also each window's min and max (scanning.Envelope)
    coupled: bool = True  # coupled PO-PC (3.17)-(3.24); False: concatenated per DoF (3.13)-(3.16)
    master_filter: bool = False  # the proxy + spring-damper between the network and the master
    random_channel: bool = True  # False: no loss/jitter anywhere in the batch, skip the per-packet draws
    schedule_rot: bool = False  # k_R(k) from core.schedule with params.schedule_rot (else the constant k_rot)
    schedule_trans: bool = False  # K_T(k) I from core.schedule with params.schedule_trans


class SlavePD(NamedTuple):
    """The slave's Cartesian PD (4.16) toward the reference g_D."""

    k_v: jnp.ndarray  # () [N/m]
    k_w: jnp.ndarray  # () [N m/rad]
    K_D: jnp.ndarray  # (6, 6) on [omega; v]
    twist_feedforward: jnp.ndarray  # () c in [0, 1], see the module docstring


class MasterFilterParams(NamedTuple):
    proxy: cartesian.CartesianDeviceParams  # the proxy's inertia (and damping)
    coupling: SlavePD  # the device-proxy spring-damper (its twist_feedforward is 1: a relative damper)


class SE3TeleopParams(NamedTuple):
    master: cartesian.CartesianDeviceParams
    operator: cartesian.PoseOperatorParams
    slave_pd: SlavePD
    slave: Any  # the slave model's parameters
    k_rot: jnp.ndarray  # () k_R of (3.39), in (0, 2); 0 disables
    K_trans: jnp.ndarray  # (3, 3) K_T of (3.40), eigenvalues in (0, 2); 0 disables
    wall: cartesian.PlaneWallParams
    forward: channel.ChannelParams
    backward: channel.ChannelParams
    master_filter: MasterFilterParams  # used when SE3TeleopConfig.master_filter
    schedule_rot: Any = None  # (schedule.size(),) learned k_R(k), used when SE3TeleopConfig.schedule_rot
    schedule_trans: Any = None  # (schedule.size(),) learned K_T(k), used when SE3TeleopConfig.schedule_trans


class SlaveSense(NamedTuple):
    """What the loop needs from the slave at the start of a step."""

    pose: lie.SE3  # tool frame in the world
    twist: jnp.ndarray  # (6,) tool body twist
    inertia_inv: jnp.ndarray  # (6, 6) Lambda^-1 of the tool, the admittance PC's metric (3.21)
    inertia: jnp.ndarray  # (6, 6) Lambda of the tool (the energy audit's kinetic energy)
    cache: Any  # model-specific (the SAM's WholeBody), handed back to ``advance``


class SlaveReport(NamedTuple):
    """What a slave model reports of one step (``advance``)."""

    feasible: jnp.ndarray  # bool: the slave's own check (the SAM: the allocation's thrusts in [0, u_max]);
    # its complement is the first actuator group's saturation (the SAM: a rotor)
    torque_saturated: jnp.ndarray  # bool: an actuator of the second group saturated (the SAM: an arm joint)
    limit_excess: jnp.ndarray  # () the largest applied actuator force outside its range (0 where clamped)
    wrench_env: jnp.ndarray  # (6,) the environment's wrench on the tool this step (body frame)


def unlimited_report(wrench_env) -> SlaveReport:
    """A slave without actuator limits (a device): always feasible, never saturated."""
    false = jnp.array(False)
    return SlaveReport(jnp.array(True), false, jnp.zeros((), wrench_env.dtype), wrench_env)


class DeviceSlave(NamedTuple):
    """A Cartesian device as slave (``cartesian``): params are DeviceSlaveParams; built by ``make_device_slave``."""

    inertia_inv: jnp.ndarray  # Lambda^-1 of the (constant) device inertia, computed once per rollout
    # a few 6x6 products a step, bound by kernel launches on a GPU: mc-6dof-hug (65536 x 5 s, H200) ran
    # 4.5 -> 4.0 s unrolled 2, every verdict the same, float32 metrics moved by rounding (bench/RESULTS.md, session 31)
    unroll_off_cpu = UNROLL_OFF_CPU

    def init(self, params):
        return cartesian.CartesianState(params.pose0, jnp.zeros(6, params.pose0.p.dtype))

    def sense(self, params, state) -> SlaveSense:
        return SlaveSense(state.pose, state.twist, self.inertia_inv, params.device.inertia, None)

    def limit(self, params, wrench):
        """(applied, saturated): the PD's command within the device's force and torque limits."""
        return cartesian.saturate(wrench, params.device)

    def advance(self, params, state, sense, wrench_control, wrench_env, dt):
        return cartesian.cartesian_step(state, wrench_control + wrench_env, params.device, dt), unlimited_report(wrench_env)


class DeviceSlaveParams(NamedTuple):
    device: cartesian.CartesianDeviceParams
    pose0: lie.SE3


def make_device_slave(params: SE3TeleopParams) -> DeviceSlave:
    """The device slave of one case (its inverse inertia outside the scan)."""
    inertia = params.slave.device.inertia
    return DeviceSlave(spd_solve_elementwise(inertia, jnp.eye(6, dtype=inertia.dtype)))  # as cartesian_step solves


class Metrics(NamedTuple):
    min_passivity_margin: jnp.ndarray
    pos_drift_max: jnp.ndarray
    rot_drift_max: jnp.ndarray
    peak_force_master: jnp.ndarray  # |force part| of the wrench the master device feels [N]
    peak_torque_master: jnp.ndarray  # [N m]
    peak_force_slave: jnp.ndarray  # of F_s, tool frame
    peak_torque_slave: jnp.ndarray
    pc_steps_master: jnp.ndarray
    pc_steps_slave: jnp.ndarray
    pc_onsets_master: jnp.ndarray  # steps where the master PC switches on: its activation rate
    master_wrench_rate_sq: jnp.ndarray  # sum |F_m(k) - F_m(k-1)|^2: high-frequency content of the master wrench
    slave_feasible_steps: jnp.ndarray  # the slave model's own check (the SAM: thrusts in range)
    torque_saturated_steps: jnp.ndarray  # SlaveReport's second actuator group (the first: not feasible)
    limit_excess: jnp.ndarray
    peak_force_env: jnp.ndarray  # |force part| of the environment's wrench on the tool [N]
    saturated_steps_master: jnp.ndarray  # steps the master device's actuators clipped (force/torque_limit)
    saturated_steps_slave: jnp.ndarray  # steps the slave's ``limit`` clipped the PD's command (a device slave)
    finite: jnp.ndarray
    audit: verdicts.EnergyAudit  # E_mech is ``stored_energy``


class State(NamedTuple):
    k: jnp.ndarray
    master: cartesian.CartesianState
    proxy: cartesian.CartesianState  # the master filter's proxy (follows the master when unused)
    master_pose0: lie.SE3
    slave: Any
    g_ref: lie.SE3  # g_D, the slave reference
    V_ref: jnp.ndarray  # D V_sd of the last step
    g_delayed: lie.SE3  # g_D~, the delayed master pose
    forward: channel.ChannelState
    backward: channel.ChannelState
    port_master: passivity.PortEnergy
    port_slave: passivity.PortEnergy
    wrench_master: jnp.ndarray  # what the master device felt last step
    pc_active_master: jnp.ndarray
    metrics: Metrics


class Output(NamedTuple):
    t: jnp.ndarray
    p_master: jnp.ndarray
    rpy_master: jnp.ndarray
    p_slave: jnp.ndarray
    rpy_slave: jnp.ndarray
    p_ref: jnp.ndarray
    rpy_ref: jnp.ndarray
    wrench_master: jnp.ndarray  # F_m the master device feels (6,)
    wrench_slave: jnp.ndarray  # F_s (6,)
    wrench_env: jnp.ndarray  # F_env on the tool (6,)
    energy_in_master: jnp.ndarray  # summed over DoFs for the concatenated PO-PC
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
    v_port_master: jnp.ndarray  # the twist at the network's master port (device or proxy), this step
    wrench_port: jnp.ndarray  # the wrench the network applies there, after the impedance PC
    v_ref: jnp.ndarray  # D V_sd, the slave termination's flow after the admittance PC
    wrench_port_slave: jnp.ndarray  # wrench_D, the slave port's effort in D (``port_maps``), paired with v_ref
    stored_energy: jnp.ndarray  # E_mech at the start of this step
    comp_gains: jnp.ndarray  # (2,) k_R and K_T[0, 0] of this step's V_ad (a learned schedule's values)
    margin_slave: jnp.ndarray  # the slave PO's W + dissipated after this step (summed over DoFs)


class Summary(NamedTuple):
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
    energy_pc_master: jnp.ndarray
    energy_pc_slave: jnp.ndarray
    pc_fraction_master: jnp.ndarray
    pc_fraction_slave: jnp.ndarray
    pc_onset_rate_master: jnp.ndarray  # master PC activations per second
    master_wrench_rate_rms: jnp.ndarray  # rms |dF_m/dt| [N/s (and N m/s)]
    slave_feasible_fraction: jnp.ndarray
    thrust_saturated_fraction: jnp.ndarray  # steps with a saturated actuator of the slave's first group (SAM: rotors)
    torque_saturated_fraction: jnp.ndarray  # of its second group (SAM: arm joints)
    actuator_limit_excess: jnp.ndarray  # the largest applied actuator force outside its range
    peak_force_env: jnp.ndarray
    saturation_fraction_master: jnp.ndarray  # steps the master device's force/torque limit clipped its wrench
    saturation_fraction_slave: jnp.ndarray  # steps a device slave's limit clipped F_s (0 for the SAM: its own actuators above)
    energy_budget: jnp.ndarray  # E_mech(0) + the operator's work + spring_sampling_energy (``verdicts``)
    peak_stored_energy: jnp.ndarray
    slave_termination_margin: jnp.ndarray
    slave_termination_received: jnp.ndarray
    spring_sampling_energy: jnp.ndarray
    finite: jnp.ndarray


def _energy_dim(config: SE3TeleopConfig) -> int:
    return 1 if config.coupled else 6


def _kinetic(inertia, twist):
    return 0.5 * jnp.dot(twist, inertia @ twist)


def stored_energy(config: SE3TeleopConfig, params: SE3TeleopParams, master, proxy, sense: SlaveSense, g_ref):
    """E_mech: kinetic energies of the master (and proxy), of the slave tool (V^T Lambda V / 2, with
    the slave's Lambda), the slave PD's and the filter coupling's springs, and the wall's (J)."""
    pd = params.slave_pd
    energy = _kinetic(params.master.inertia, master.twist)
    energy += _kinetic(sense.inertia, sense.twist)
    energy += geometric_pd.spring_energy(g_ref, sense.pose, pd.k_v, pd.k_w)
    if config.master_filter:
        coupling = params.master_filter.coupling
        energy += _kinetic(params.master_filter.proxy.inertia, proxy.twist)
        energy += geometric_pd.spring_energy(proxy.pose, master.pose, coupling.k_v, coupling.k_w)
    depth = jnp.maximum(-jnp.dot(sense.pose.p - params.wall.point, params.wall.normal), 0.0)
    return energy + 0.5 * params.wall.stiffness * depth * depth


def init(slave, config: SE3TeleopConfig, params: SE3TeleopParams) -> State:
    """The initial state: the master (and the proxy) start at the slave's tool pose, at rest."""
    slave_state = slave.init(params.slave)
    sense0 = slave.sense(params.slave, slave_state)
    g0 = sense0.pose
    dtype = g0.p.dtype
    zero, izero = jnp.zeros((), dtype), jnp.array(0, jnp.int32)
    ch = functools.partial(channel.init, 6, passivity.payload_dim(_energy_dim(config), dtype), config.max_delay_steps,
                           dtype, config.steps)
    port = functools.partial(passivity.init_port, _energy_dim(config), dtype)
    at_rest = cartesian.CartesianState(g0, jnp.zeros(6, dtype))
    return State(
        k=izero, master=at_rest, proxy=at_rest, master_pose0=g0, slave=slave_state, g_ref=g0, V_ref=jnp.zeros(6, dtype),
        g_delayed=g0, forward=ch(), backward=ch(), port_master=port(), port_slave=port(), wrench_master=jnp.zeros(6, dtype),
        pc_active_master=jnp.array(False),
        metrics=Metrics(jnp.array(jnp.inf, dtype), zero, zero, zero, zero, zero, zero, izero, izero, izero, zero, izero,
                        izero, zero, zero, izero, izero, jnp.array(True), verdicts.init_audit(stored_energy(config, params, at_rest, at_rest, sense0, g0))),
    )


class PortMaps(NamedTuple):
    """The frame maps of the two ports (section 3.5.1), each twist map with its dual for wrenches, so that
    every port's power is a wrench times a twist of one frame and the channel carries power unchanged."""

    tool_to_ref_twist: jnp.ndarray  # Ad_{g_DT}: a tool twist (T) in the reference frame D
    tool_to_ref_wrench: jnp.ndarray  # Ad_{g_DT}^-T: the PD's tool wrench as the wrench on D
    delayed_to_ref_twist: jnp.ndarray  # Ad_{g_E}^-1 (3.37): D~ twists into D
    ref_to_delayed_wrench: jnp.ndarray  # its dual Ad_{g_E}^-T, D wrenches into D~ (the master's frame)


def port_maps(g_ref: lie.SE3, g_tool: lie.SE3, g_drift: lie.SE3) -> PortMaps:
    """With these maps the slave port's power is wrench_D . V_sd = F_s . (Ad_{g_DT}^-1 V_sd), and at zero
    delay the master's F^ . V_m equals it exactly (F^ = Ad_{g_E}^-T wrench_D, V_sd = Ad_{g_E}^-1 V_m)."""
    g_DT = geometric_pd.pose_error(g_ref, g_tool)
    delayed_to_ref = lie.adjoint(lie.inverse(g_drift))
    return PortMaps(lie.adjoint(g_DT), lie.adjoint(lie.inverse(g_DT)).T, delayed_to_ref, delayed_to_ref.T)


def _coupling_wrenches(proxy: cartesian.CartesianState, master: cartesian.CartesianState, coupling: SlavePD):
    """The device-proxy spring-damper (4.16): (wrench on the master, its exact reaction on the proxy),
    each in its own body frame: F_P = -Ad_{g_MP}^T F_M (power-consistent, so the element is passive)."""
    on_master = geometric_pd.pd_wrench(proxy.pose, proxy.twist, master.pose, master.twist, coupling.k_v, coupling.k_w,
                                       coupling.K_D)
    g_master_proxy = lie.compose(lie.inverse(master.pose), proxy.pose)
    return on_master, -(lie.adjoint(g_master_proxy).T @ on_master)


def step(slave, config: SE3TeleopConfig, params: SE3TeleopParams, state: State):
    """One P-F step on SE(3) (module docstring). Returns (state, Output)."""
    k, dt = state.k, jnp.asarray(config.dt, state.g_ref.p.dtype)
    coupled = config.coupled
    sense = slave.sense(params.slave, state.slave)
    pd = params.slave_pd
    # the network's master port: the proxy when the filter is on, else the device
    port_node = state.proxy if config.master_filter else state.master
    port_inertia = params.master_filter.proxy.inertia if config.master_filter else params.master.inertia
    # 1. samples: F_s toward the reference of step k-1 (tool frame T), the master twist
    # the slave's actuators apply (and the channel carries) the PD's command within their limits
    force_slave, saturated_slave = slave.limit(params.slave, geometric_pd.pd_wrench(
        state.g_ref, pd.twist_feedforward * state.V_ref, sense.pose, sense.twist, pd.k_v, pd.k_w, pd.K_D))
    g_drift = drift.se3_drift(state.g_delayed, state.g_ref)
    ports = port_maps(state.g_ref, sense.pose, g_drift)
    wrench_ref = ports.tool_to_ref_wrench @ force_slave  # the slave port's effort, in D like its flow V_sd
    v_master = port_node.twist
    random = config.random_channel
    fwd, fwd_packet, v_delayed = channel.sample_phase(state.forward, v_master, k, params.forward, random)
    bwd, bwd_packet, force_hat = channel.sample_phase(state.backward, ports.ref_to_delayed_wrench @ wrench_ref, k,
                                                      params.backward, random)
    # 2. ports; the compensator twist (D~ frame) mapped into D by Ad_{g_E}^-1 (3.37)
    port_m = passivity.update_port(state.port_master, passivity.port_power(force_hat, v_master, coupled), dt)
    k_rot, K_trans = compensator_gains(config, params, state, g_drift)
    v_drift_comp = drift.se3_velocity(g_drift, k_rot, K_trans, dt)
    v_in = ports.delayed_to_ref_twist @ (v_delayed + v_drift_comp)
    port_s = passivity.update_port(state.port_slave, -passivity.port_power(wrench_ref, v_in, coupled), dt)
    # 3. energies
    fwd, energy_in_master_rx = channel.energy_phase(fwd, fwd_packet, passivity.payload(port_m), k)
    bwd, energy_in_slave_rx = channel.energy_phase(bwd, bwd_packet, passivity.payload(port_s), k)
    # 4. PCs: impedance with the master-port inertia, admittance with the slave's Lambda^-1 (3.21)
    # rounding-level deficits pass (see passivity.pc_gain), on the scale of this step's energies at each port
    rounding_m = verdicts.pc_allowance(passivity.rounding_scale(port_m), dt.dtype)
    rounding_s = verdicts.pc_allowance(passivity.rounding_scale(port_s), dt.dtype)
    observed_m = passivity.observe(port_m, energy_in_slave_rx)
    pc_m = passivity.pc_correction(observed_m, v_master, port_inertia, dt, coupled, rounding_m)
    wrench_port = -force_hat - pc_m.correction
    dissipated_m = pc_m.dissipated
    if not config.master_filter:  # the port is the device: its actuators apply the port's wrench within their limits
        wrench_port, saturated_master = cartesian.saturate(wrench_port, params.master)
        # where they clipped, the PC dissipated what the applied wrench did, not what it asked for (as in
        # ``teleop``: a limited device cannot always passivate)
        dissipated_m = jnp.where(saturated_master,
                                 dt * passivity.port_power(-wrench_port - force_hat, v_master, coupled), dissipated_m)
    observed_s = passivity.observe(port_s, energy_in_master_rx)
    # the tool's Lambda^-1 seen from D (Ad_{g_DT} Lambda^-1 Ad_{g_DT}^T), so V_pc is a twist of D
    inertia_inv_ref = ports.tool_to_ref_twist @ sense.inertia_inv @ ports.tool_to_ref_twist.T
    pc_s = passivity.pc_correction(observed_s, wrench_ref, inertia_inv_ref, dt, coupled, rounding_s)
    V_ref = v_in - pc_s.correction
    port_m = passivity.after_pc(port_m, observed_m, dissipated_m, energy_in_slave_rx)
    port_s = passivity.after_pc(port_s, observed_s, pc_s.dissipated, energy_in_master_rx)
    margin = jnp.minimum(port_m.residual.min(), port_s.residual.min())
    # 5. references (3.34)-(3.36)
    g_ref = lie.integrate_body(state.g_ref, V_ref, dt)
    g_delayed = lie.integrate_body(state.g_delayed, v_delayed, dt)
    g_drift_now = drift.se3_drift(g_delayed, g_ref)
    # 6. physics
    t = k.astype(dt.dtype) * dt
    wrench_operator = cartesian.operator_wrench(t, state.master_pose0, state.master, params.operator)
    if config.master_filter:
        wrench_master, on_proxy = _coupling_wrenches(state.proxy, state.master, params.master_filter.coupling)
        proxy = cartesian.cartesian_step(state.proxy, wrench_port + on_proxy, params.master_filter.proxy, dt)
        # the device's actuators clip the coupling's wrench on it; the proxy, a body in the controller,
        # feels the coupling as computed
        wrench_master, saturated_master = cartesian.saturate(wrench_master, params.master)
    else:
        wrench_master = wrench_port
    master = cartesian.cartesian_step(state.master, wrench_operator + wrench_master, params.master, dt)
    if not config.master_filter:
        proxy = master
    wrench_wall = cartesian.plane_wall_wrench(sense.pose, sense.twist, params.wall)
    slave_state, report = slave.advance(params.slave, state.slave, sense, force_slave, wrench_wall, dt)
    wrench_env = report.wrench_env

    pos_drift, rot_drift = safe_norm(g_drift_now.p), lie.so3_distance(g_drift_now.R)
    pc_on_m = jnp.any(pc_m.active)
    m = state.metrics
    e_stored = stored_energy(config, params, state.master, state.proxy, sense, state.g_ref)
    # the sampled spring's own injection, dT^2 (k_w |omega_sd|^2 + k_v |v_sd|^2) / 2 (teleop, devices.pd_force)
    spring_sampling = 0.5 * dt * dt * (pd.k_w * jnp.dot(V_ref[:3], V_ref[:3]) + pd.k_v * jnp.dot(V_ref[3:], V_ref[3:]))
    audit = verdicts.update_audit(m.audit, dt, jnp.dot(wrench_operator, master.twist), e_stored,
                                  jnp.dot(wrench_ref, V_ref), spring_sampling)  # slave port: post-PC
    metrics = Metrics(
        min_passivity_margin=jnp.minimum(m.min_passivity_margin, margin),
        pos_drift_max=jnp.maximum(m.pos_drift_max, pos_drift), rot_drift_max=jnp.maximum(m.rot_drift_max, rot_drift),
        peak_force_master=jnp.maximum(m.peak_force_master, safe_norm(wrench_master[3:])),
        peak_torque_master=jnp.maximum(m.peak_torque_master, safe_norm(wrench_master[:3])),
        peak_force_slave=jnp.maximum(m.peak_force_slave, safe_norm(force_slave[3:])),
        peak_torque_slave=jnp.maximum(m.peak_torque_slave, safe_norm(force_slave[:3])),
        pc_steps_master=m.pc_steps_master + pc_on_m.astype(jnp.int32),
        pc_steps_slave=m.pc_steps_slave + jnp.any(pc_s.active).astype(jnp.int32),
        pc_onsets_master=m.pc_onsets_master + (pc_on_m & ~state.pc_active_master).astype(jnp.int32),
        master_wrench_rate_sq=m.master_wrench_rate_sq + jnp.sum((wrench_master - state.wrench_master) ** 2),
        slave_feasible_steps=m.slave_feasible_steps + report.feasible.astype(jnp.int32),
        torque_saturated_steps=m.torque_saturated_steps + report.torque_saturated.astype(jnp.int32),
        limit_excess=jnp.maximum(m.limit_excess, report.limit_excess),
        peak_force_env=jnp.maximum(m.peak_force_env, safe_norm(wrench_env[3:])),
        saturated_steps_master=m.saturated_steps_master + saturated_master.astype(jnp.int32),
        saturated_steps_slave=m.saturated_steps_slave + saturated_slave.astype(jnp.int32),
        finite=m.finite & jnp.all(jnp.isfinite(sense.twist)) & jnp.all(jnp.isfinite(master.twist)),
        audit=audit,
    )
    new_state = State(k + 1, master, proxy, state.master_pose0, slave_state, g_ref, V_ref, g_delayed, fwd, bwd, port_m,
                      port_s, wrench_master, pc_on_m, metrics)
    out = Output(
        t=t + dt, p_master=master.pose.p, rpy_master=lie.rpy(master.pose.R), p_slave=sense.pose.p,
        rpy_slave=lie.rpy(sense.pose.R), p_ref=g_ref.p, rpy_ref=lie.rpy(g_ref.R), wrench_master=wrench_master,
        wrench_slave=force_slave, wrench_env=wrench_env,
        energy_in_master=port_m.energy_in.sum(), energy_out_master=port_m.energy_out.sum(),
        energy_pc_master=port_m.energy_pc.sum(), energy_in_slave=port_s.energy_in.sum(),
        energy_out_slave=port_s.energy_out.sum(), energy_pc_slave=port_s.energy_pc.sum(),
        pos_drift=pos_drift, rot_drift=rot_drift, drift_prev=g_drift, drift_now=g_drift_now,
        v_delayed=v_delayed, v_drift_comp=v_drift_comp, pc_active_master=pc_on_m, pc_active_slave=jnp.any(pc_s.active),
        v_port_master=v_master, wrench_port=wrench_port, v_ref=V_ref, wrench_port_slave=wrench_ref, stored_energy=e_stored,
        comp_gains=jnp.stack([k_rot, K_trans[0, 0]]), margin_slave=port_s.residual.sum(),
    )
    return new_state, out


def compensator_gains(config: SE3TeleopConfig, params: SE3TeleopParams, state: State, g_drift: lie.SE3):
    """k_R and K_T of (3.39)-(3.40) this step: the params' constants, or where the config says so the
    learned core.schedule gains (inside (3.49) for any parameters), each from its own part of the last
    g_E (|phi_E| for k_R, |p_E| for K_T), the slave PO's residual, the master wrench the operator felt
    and the received sample's age."""
    k_rot, K_trans = params.k_rot, params.K_trans
    if not (config.schedule_rot or config.schedule_trans):
        return k_rot, K_trans
    dtype = K_trans.dtype
    age = (state.k - state.forward.held_stamp).astype(dtype)
    residual, force = state.port_slave.residual, state.wrench_master[3:]
    if config.schedule_rot:
        inputs = schedule.features(lie.so3_log(g_drift.R), residual, force, age)
        k_rot = schedule.gain(params.schedule_rot, inputs)
    if config.schedule_trans:
        inputs = schedule.features(g_drift.p, residual, force, age)
        K_trans = schedule.gain(params.schedule_trans, inputs) * jnp.eye(3, dtype=dtype)
    return k_rot, K_trans


def summarize(state: State, config: SE3TeleopConfig) -> Summary:
    m, n = state.metrics, float(max(config.steps, 1))
    fraction = lambda count: step_fraction(count, n, m.min_passivity_margin)
    g_E = drift.se3_drift(state.g_delayed, state.g_ref)
    return Summary(
        pos_drift_final=safe_norm(g_E.p), rot_drift_final=lie.so3_distance(g_E.R),
        pos_drift_max=m.pos_drift_max, rot_drift_max=m.rot_drift_max,
        peak_force_master=m.peak_force_master, peak_torque_master=m.peak_torque_master,
        peak_force_slave=m.peak_force_slave, peak_torque_slave=m.peak_torque_slave,
        min_passivity_margin=m.min_passivity_margin,
        energy_throughput=state.port_master.energy_in.sum() + state.port_slave.energy_in.sum(),
        energy_pc_master=state.port_master.energy_pc.sum(), energy_pc_slave=state.port_slave.energy_pc.sum(),
        pc_fraction_master=fraction(m.pc_steps_master), pc_fraction_slave=fraction(m.pc_steps_slave),
        pc_onset_rate_master=fraction(m.pc_onsets_master) / config.dt,
        master_wrench_rate_rms=safe_sqrt(m.master_wrench_rate_sq / n) / config.dt,
        slave_feasible_fraction=fraction(m.slave_feasible_steps),
        thrust_saturated_fraction=1.0 - fraction(m.slave_feasible_steps), torque_saturated_fraction=fraction(m.torque_saturated_steps),
        actuator_limit_excess=m.limit_excess, peak_force_env=m.peak_force_env,
        saturation_fraction_master=fraction(m.saturated_steps_master), saturation_fraction_slave=fraction(m.saturated_steps_slave),
        **verdicts.audit_summary(m.audit), finite=m.finite,
    )


def rollout(slave, config: SE3TeleopConfig, params: SE3TeleopParams, state: State | None = None):
    """(final state, Summary, Output trajectory or None; a ``scanning.Envelope`` of them with record_envelope),
    from ``state`` (default: ``init``)."""
    body = functools.partial(step, slave, config, params)
    state = init(slave, config, params) if state is None else state
    state, records = recorded_scan(body, state, config.steps, config.record_every, config.record_envelope,
                                   unroll_off_cpu=slave_unroll(slave))
    return state, summarize(state, config), records


def slave_unroll(slave) -> int:
    """How many steps the rollout's scan of this slave (or slave class) unrolls off the CPU: its
    ``unroll_off_cpu``, else 1 (a costly step such as the SAM's MJX step stays rolled)."""
    return getattr(slave, "unroll_off_cpu", 1)


def batched_rollout(make_slave, config: SE3TeleopConfig, in_axes: SE3TeleopParams):
    """A jitted function params -> (Summary, trajectory), vmapped over ``in_axes`` (0 / None leaves);
    ``make_slave(params)`` builds the slave model inside the trace (e.g. with per-case plant parameters)."""
    def start(params):
        return init(make_slave(params), config, params)

    def run_from(params, state):
        _, summary, records = rollout(make_slave(params), config, params, state)
        return summary, records

    return jax.jit(batched_from_start(start, run_from, in_axes))

"""The position-force (P-F) architecture (Figs. 3.1, 3.4, 3.5) for Euclidean devices, as one scan step.

One step k, in this order (see ``channel`` for why samples and energies travel in two phases):

1. samples: the slave controller force F_s(k) from the slave state and the reference of step
   k-1; the master velocity V_m(k); both sent, both received (V~_sd, F_hat);
2. ports: the master port power F_hat . V_m flows into the channel; the compensator adds
   V_ad = K x_err(k-1)/dT; the slave port power F_s . (V~_sd + V_ad) flows out of it (3.6)-(3.8);
3. energies: each side's E_in travels with its sample; the POs (3.11)-(3.12) read the delayed one;
4. PCs: impedance on the master, F_m = -F_hat - F_pc (3.25)-(3.26); admittance on the slave,
   V_sd = V~_sd + V_ad - V_pc (3.27)-(3.28);
5. references: x_sd += dT V_sd (3.29), x~_sd += dT V~_sd, x_err += dT (V~_sd - V_sd) (3.30);
6. physics: the operator force and F_m drive the master, F_s and the wall force drive the slave.

Symbols -> names: V_m ``master.velocity``, F_h ``force_operator``, F_m ``force_master`` (acting on
the master), F_s ``force_slave``, F_e ``force_env``, V~_sd ``v_delayed``, V_sd ``v_ref``,
x_sd ``x_ref``, x~_sd ``x_delayed``, x_err ``drift``, V_ad ``v_drift_comp``, E_ad
``energy_drift_comp`` (energy the V_ad source delivered: dT sum max(F_s . V_ad, 0)).

Everything that can be swept is in ``Params`` (arrays); ``LoopConfig`` holds the static structure.
"""
from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from ..core.scanning import recorded_scan
from ..core import channel, contacts, drift, passivity, schedule, verdicts
from ..devices import euclidean, human
from ..core.numerics import safe_norm, safe_sqrt, step_fraction, vdot

# the rollout's scan unrolled 2 steps on a GPU when nothing is recorded (a sweep): on an H100 the 10^6-scenario
# 1-DoF sweep's run 10.6 -> 8.0 s with every metric and verdict the same (bench/RESULTS.md, session 30); 4 steps
# gained 3-11 % more for 1.6-2.2x the loop's compile
UNROLL_OFF_CPU = 2


class LoopConfig(NamedTuple):
    """Static structure of a rollout: one compilation per distinct LoopConfig."""

    dof: int = 1
    coupled: bool = True  # coupled (3.17)-(3.24) or concatenated (3.13)-(3.16) PO-PC
    max_delay_steps: int = 512
    steps: int = 1000
    record_every: int = 10  # trajectory decimation; 0 records nothing
    record_envelope: bool = False  # also each window's min and max (scanning.Envelope), for figures that show peaks
    drift_from_slave_velocity: bool = False  # (3.32) as printed (V_s) instead of (3.30) (V_sd)
    pc_temperature: float = 0.0  # > 0: the smooth PC relaxation for training (passivity.pc_gain); 0: exact
    random_channel: bool = True  # False: no loss/jitter anywhere in the batch, skip the per-packet draws
    human_operator: bool = True  # False: no case enables operator.human, the scripted operator alone each step
    gain_schedule: bool = False  # True: the gain-K compensator's K(k) from core.schedule (params.comp_schedule)

    @property
    def energy_dim(self) -> int:
        return 1 if self.coupled else self.dof


class Params(NamedTuple):
    dt: jnp.ndarray  # () s
    x0: jnp.ndarray  # (n,) initial position of both devices
    master: euclidean.DeviceParams
    slave: euclidean.DeviceParams
    operator: euclidean.OperatorParams
    human: human.HumanParams  # the human-like operator on top of ``operator`` (enabled = 0: the scripted one)
    wall: euclidean.WallParams
    slave_pd: euclidean.PDParams
    comp_gain: jnp.ndarray  # (n, n) K of V_ad = K x_err / dT: 0 none, I accumulator, k I gain-K
    forward: channel.ChannelParams  # master -> slave (T_f)
    backward: channel.ChannelParams  # slave -> master (T_b)
    # with LoopConfig.gain_schedule: the flat parameters of core.schedule.gain, K(k) replacing comp_gain's
    comp_schedule: jnp.ndarray | None = None


class Metrics(NamedTuple):
    """Summary metrics, accumulated on the fly (no trajectory needed)."""

    min_passivity_margin: jnp.ndarray  # min over time, sides and DoFs of W + dissipated (J)
    drift_max: jnp.ndarray  # max |x_err|
    drift_sq_sum: jnp.ndarray  # sum |x_err|^2
    tracking_sq_sum: jnp.ndarray  # sum |x~_sd - x_s|^2
    peak_slave_force: jnp.ndarray
    peak_master_force: jnp.ndarray
    energy_drift_comp: jnp.ndarray
    pc_steps_master: jnp.ndarray  # number of steps the master PC acted
    pc_steps_slave: jnp.ndarray
    finite: jnp.ndarray  # bool, the state stayed finite
    audit: verdicts.EnergyAudit  # E_mech is ``stored_energy``
    contacts: contacts.ContactLog  # the slave's wall contacts (section 3.6.1's quantities)
    slave_accel_sq_sum: jnp.ndarray  # sum |dV_s/dt|^2: the slave's vibration (Fig. 3.8a)
    saturated_steps_master: jnp.ndarray  # steps the master actuator clipped its command (force_limit)
    saturated_steps_slave: jnp.ndarray


class LoopState(NamedTuple):
    k: jnp.ndarray
    master: euclidean.DeviceState
    slave: euclidean.DeviceState
    x_ref: jnp.ndarray
    v_ref: jnp.ndarray
    x_delayed: jnp.ndarray
    drift: jnp.ndarray
    forward: channel.ChannelState
    backward: channel.ChannelState
    port_master: passivity.PortEnergy
    port_slave: passivity.PortEnergy
    operator: human.HumanState
    force_master: jnp.ndarray  # F_m of the last step: what the operator's hand felt
    metrics: Metrics


class StepOutput(NamedTuple):
    t: jnp.ndarray
    x_master: jnp.ndarray
    x_slave: jnp.ndarray
    x_ref: jnp.ndarray
    x_delayed: jnp.ndarray
    v_master: jnp.ndarray
    v_slave: jnp.ndarray
    force_operator: jnp.ndarray
    force_master: jnp.ndarray
    force_slave: jnp.ndarray
    force_env: jnp.ndarray
    energy_in_master: jnp.ndarray
    energy_out_master: jnp.ndarray
    energy_pc_master: jnp.ndarray
    energy_in_slave: jnp.ndarray
    energy_out_slave: jnp.ndarray
    energy_pc_slave: jnp.ndarray
    margin_master: jnp.ndarray
    margin_slave: jnp.ndarray
    drift: jnp.ndarray
    v_drift_comp: jnp.ndarray
    pc_active_master: jnp.ndarray
    pc_active_slave: jnp.ndarray
    energy_drift_comp: jnp.ndarray
    v_port_master: jnp.ndarray  # V_m at the master port this step (the flow the channel sent)
    v_delayed: jnp.ndarray  # V~_sd, the delayed master velocity the slave side received
    v_ref: jnp.ndarray  # V_sd, the flow the slave termination received (after the PC)
    stored_energy: jnp.ndarray  # E_mech after the step
    drift_gain: jnp.ndarray  # K of V_ad = K x_err / dT this step (comp_gain[0, 0]; the schedule's K(k))


def stored_energy(master: euclidean.DeviceState, slave: euclidean.DeviceState, x_ref, params: Params):
    """E_mech: kinetic energy of both devices + the slave PD's spring + the wall's spring (J).

    With the channel passivated (the compensator's V_ad is inside the network the POs observe) and
    passive terminations, E_mech(k) stays below what the sources put in (E_mech(0) + the operator's
    work), up to the integrator's bounded energy error; a blow-up does not (``verdicts``)."""
    kinetic = 0.5 * (vdot(params.master.mass * master.velocity, master.velocity)
                     + vdot(params.slave.mass * slave.velocity, slave.velocity))
    spring = x_ref - slave.position
    pen = jnp.maximum(euclidean.wall_penetration(slave, params.wall), 0.0)
    return kinetic + 0.5 * vdot(params.slave_pd.stiffness * spring, spring) + 0.5 * params.wall.stiffness * pen * pen


def init(config: LoopConfig, params: Params) -> LoopState:
    n, dtype = config.dof, params.x0.dtype
    zero = jnp.zeros((), dtype)
    at_rest = euclidean.DeviceState(params.x0, jnp.zeros_like(params.x0))
    ch = functools.partial(channel.init, n, passivity.payload_dim(config.energy_dim, dtype), config.max_delay_steps, dtype,
                           config.steps)
    return LoopState(
        k=jnp.array(0, jnp.int32),
        master=at_rest,
        slave=at_rest,
        x_ref=params.x0,
        v_ref=jnp.zeros_like(params.x0),
        x_delayed=params.x0,
        drift=jnp.zeros_like(params.x0),
        forward=ch(),
        backward=ch(),
        port_master=passivity.init_port(config.energy_dim, dtype),
        port_slave=passivity.init_port(config.energy_dim, dtype),
        operator=human.init(params.human, n, config.steps * params.dt, dtype),
        force_master=jnp.zeros_like(params.x0),
        metrics=Metrics(
            jnp.array(jnp.inf, dtype), zero, zero, zero, zero, zero, zero,
            jnp.array(0, jnp.int32), jnp.array(0, jnp.int32), jnp.array(True),
            verdicts.init_audit(stored_energy(at_rest, at_rest, params.x0, params)),
            contacts.init(dtype), zero, jnp.array(0, jnp.int32), jnp.array(0, jnp.int32),
        ),
    )


def step(config: LoopConfig, state: LoopState, params: Params):
    """One P-F step (see the module docstring). Returns (state, StepOutput)."""
    k, dt, coupled = state.k, params.dt, config.coupled
    # 1. samples
    # the slave actuator applies (and the channel carries) the PD's command within its limit
    force_slave, saturated_slave = euclidean.saturate(
        euclidean.pd_force(state.x_ref, state.v_ref, state.slave, params.slave_pd), params.slave)
    v_master = state.master.velocity
    random = config.random_channel
    fwd, fwd_packet, v_delayed = channel.sample_phase(state.forward, v_master, k, params.forward, random)
    bwd, bwd_packet, force_hat = channel.sample_phase(state.backward, force_slave, k, params.backward, random)
    # 2. ports
    port_m = passivity.update_port(state.port_master, passivity.port_power(force_hat, v_master, coupled), dt)
    comp_gain = drift_gain(config, state, params)
    v_drift_comp = drift.euclidean_velocity(state.drift, comp_gain, dt)
    v_in = v_delayed + v_drift_comp
    port_s = passivity.update_port(state.port_slave, -passivity.port_power(force_slave, v_in, coupled), dt)
    # 3. energies
    fwd, energy_in_master_rx = channel.energy_phase(fwd, fwd_packet, passivity.payload(port_m), k)
    bwd, energy_in_slave_rx = channel.energy_phase(bwd, bwd_packet, passivity.payload(port_s), k)
    # 4. passivity observers and controllers
    observed_m = passivity.observe(port_m, energy_in_slave_rx)
    tau = config.pc_temperature
    # rounding-level deficits pass (see passivity.pc_gain), on the scale of this step's energies at each port
    rounding_m = verdicts.pc_allowance(passivity.rounding_scale(port_m), dt.dtype)
    rounding_s = verdicts.pc_allowance(passivity.rounding_scale(port_s), dt.dtype)
    pc_m = passivity.pc_correction(observed_m, v_master, euclidean.device_metric(params.master), dt, coupled,
                                   rounding_m, tau)
    force_master, saturated_master = euclidean.saturate(-force_hat - pc_m.correction, params.master)
    # where the master actuator clipped, the PC dissipated what the applied force did, not what it asked
    # for (this can leave W + dissipated < 0 for the step: a limited motor cannot always passivate)
    dissipated_m = jnp.where(saturated_master,
                             dt * passivity.port_power(-force_master - force_hat, v_master, coupled), pc_m.dissipated)
    observed_s = passivity.observe(port_s, energy_in_master_rx)
    metric_s_inv = jnp.diag(1.0 / params.slave.mass)
    pc_s = passivity.pc_correction(observed_s, force_slave, metric_s_inv, dt, coupled, rounding_s, tau)
    v_ref = v_in - pc_s.correction
    port_m = passivity.after_pc(port_m, observed_m, dissipated_m, energy_in_slave_rx)
    port_s = passivity.after_pc(port_s, observed_s, pc_s.dissipated, energy_in_master_rx)
    margin_m, margin_s = port_m.residual, port_s.residual
    # 5. references and drift
    x_ref = state.x_ref + dt * v_ref
    x_delayed = state.x_delayed + dt * v_delayed
    v_used = state.slave.velocity if config.drift_from_slave_velocity else v_ref
    new_drift = drift.update_drift(state.drift, v_delayed, v_used, dt)
    # 6. physics
    t = k.astype(dt.dtype) * dt
    if config.human_operator:
        force_operator, operator = human.force(t, state.master, params.operator, params.human, state.operator,
                                               state.force_master, dt)
    else:  # what human.force gives with enabled = 0, without its per-step terms
        force_operator, operator = euclidean.operator_force(t, state.master, params.operator), state.operator
    master = euclidean.device_step(state.master, force_operator + force_master, params.master, dt)
    force_env = euclidean.wall_force(state.slave, params.wall)
    slave = euclidean.device_step(state.slave, force_slave + force_env, params.slave, dt)

    m = state.metrics
    energy_drift_comp = m.energy_drift_comp + dt * jnp.maximum(vdot(force_slave, v_drift_comp), 0.0)
    tracking = x_delayed - slave.position
    e_stored = stored_energy(master, slave, x_ref, params)
    spring_sampling = 0.5 * dt * dt * vdot(params.slave_pd.stiffness * v_ref, v_ref)  # euclidean.pd_force
    # the slave termination's power from the applied (post-PC) variables
    audit = verdicts.update_audit(m.audit, dt, vdot(force_operator, master.velocity), e_stored,
                                  vdot(force_slave, v_ref), spring_sampling)
    metrics = Metrics(
        min_passivity_margin=jnp.minimum(m.min_passivity_margin, jnp.minimum(margin_m.min(), margin_s.min())),
        drift_max=jnp.maximum(m.drift_max, safe_norm(new_drift)),
        drift_sq_sum=m.drift_sq_sum + vdot(new_drift, new_drift),
        tracking_sq_sum=m.tracking_sq_sum + vdot(tracking, tracking),
        peak_slave_force=jnp.maximum(m.peak_slave_force, jnp.max(jnp.abs(force_slave))),
        peak_master_force=jnp.maximum(m.peak_master_force, jnp.max(jnp.abs(force_master))),
        energy_drift_comp=energy_drift_comp,
        pc_steps_master=m.pc_steps_master + jnp.any(pc_m.active).astype(jnp.int32),
        pc_steps_slave=m.pc_steps_slave + jnp.any(pc_s.active).astype(jnp.int32),
        finite=m.finite & jnp.all(jnp.isfinite(master.position)) & jnp.all(jnp.isfinite(slave.position)),
        audit=audit,
        contacts=contacts.update(
            m.contacts, (params.wall.stiffness > 0) & (euclidean.wall_penetration(state.slave, params.wall) > 0), dt,
            vdot(params.wall.normal, state.master.position), safe_norm(state.drift), safe_norm(force_env),
            safe_norm(force_operator)),
        slave_accel_sq_sum=m.slave_accel_sq_sum + vdot(slave.velocity - state.slave.velocity,
                                                       slave.velocity - state.slave.velocity) / (dt * dt),
        saturated_steps_master=m.saturated_steps_master + saturated_master.astype(jnp.int32),
        saturated_steps_slave=m.saturated_steps_slave + saturated_slave.astype(jnp.int32),
    )
    new_state = LoopState(
        k=k + 1, master=master, slave=slave, x_ref=x_ref, v_ref=v_ref, x_delayed=x_delayed, drift=new_drift,
        forward=fwd, backward=bwd, port_master=port_m, port_slave=port_s, operator=operator,
        force_master=force_master, metrics=metrics,
    )
    out = StepOutput(
        t=t + dt, x_master=master.position, x_slave=slave.position, x_ref=x_ref, x_delayed=x_delayed,
        v_master=master.velocity, v_slave=slave.velocity, force_operator=force_operator,
        force_master=force_master, force_slave=force_slave, force_env=force_env,
        energy_in_master=port_m.energy_in, energy_out_master=port_m.energy_out, energy_pc_master=port_m.energy_pc,
        energy_in_slave=port_s.energy_in, energy_out_slave=port_s.energy_out, energy_pc_slave=port_s.energy_pc,
        margin_master=margin_m, margin_slave=margin_s, drift=new_drift, v_drift_comp=v_drift_comp,
        pc_active_master=jnp.any(pc_m.active), pc_active_slave=jnp.any(pc_s.active),
        energy_drift_comp=energy_drift_comp, v_port_master=v_master, v_delayed=v_delayed, v_ref=v_ref,
        stored_energy=e_stored, drift_gain=comp_gain[0, 0],
    )
    return new_state, out


class Summary(NamedTuple):
    drift_final: jnp.ndarray
    drift_max: jnp.ndarray
    drift_rms: jnp.ndarray
    tracking_rms: jnp.ndarray
    peak_slave_force: jnp.ndarray
    peak_master_force: jnp.ndarray
    energy_injected: jnp.ndarray
    min_passivity_margin: jnp.ndarray
    pc_fraction_master: jnp.ndarray
    pc_fraction_slave: jnp.ndarray
    energy_throughput: jnp.ndarray  # E_in^M + E_in^S at the end: the scale of rounding in the margin
    energy_budget: jnp.ndarray  # E_mech(0) + the operator's work + spring_sampling_energy: what the sources put in
    peak_stored_energy: jnp.ndarray  # max_k E_mech(k)
    slave_termination_margin: jnp.ndarray  # min_k of the net energy into the slave termination + E_mech(0)
    slave_termination_received: jnp.ndarray  # the energy it received (the audit's scale)
    spring_sampling_energy: jnp.ndarray  # the sampled PD spring's injection, credited in the margin
    finite: jnp.ndarray
    # section 3.6.1's quantities (``contacts``): the first MAX_CONTACTS wall contacts
    contact_count: jnp.ndarray
    contact_onset_master: jnp.ndarray  # (MAX_CONTACTS,) master position along the wall normal at onset; 0 unused
    contact_onset_drift: jnp.ndarray  # (MAX_CONTACTS,) |x_err| at onset
    contact_peak_force_env: jnp.ndarray  # (MAX_CONTACTS,)
    contact_peak_force_operator: jnp.ndarray  # (MAX_CONTACTS,)
    contact_onset_trend: jnp.ndarray  # slope of onset_master per contact (< 0: earlier each time)
    contact_operator_force_trend: jnp.ndarray  # slope of the operator's peak force per contact
    slave_vibration_rms: jnp.ndarray  # rms |dV_s/dt|
    saturation_fraction_master: jnp.ndarray  # fraction of steps the actuator clipped (force_limit)
    saturation_fraction_slave: jnp.ndarray


def summarize(state: LoopState, steps: int) -> Summary:
    """Summary metrics of a finished run of ``steps`` steps.

    ``steps`` is static: dividing by a traced scalar let XLA compile the means differently (to the
    last bit) in sharded and unsharded programs."""
    m, steps = state.metrics, float(max(steps, 1))
    fraction = lambda count: step_fraction(count, steps, m.drift_max)
    return Summary(
        drift_final=safe_norm(state.drift),
        drift_max=m.drift_max,
        drift_rms=safe_sqrt(m.drift_sq_sum / steps),
        tracking_rms=safe_sqrt(m.tracking_sq_sum / steps),
        peak_slave_force=m.peak_slave_force,
        peak_master_force=m.peak_master_force,
        energy_injected=m.energy_drift_comp,
        min_passivity_margin=m.min_passivity_margin,
        pc_fraction_master=fraction(m.pc_steps_master),
        pc_fraction_slave=fraction(m.pc_steps_slave),
        energy_throughput=jnp.sum(state.port_master.energy_in) + jnp.sum(state.port_slave.energy_in),
        **verdicts.audit_summary(m.audit),
        finite=m.finite,
        **contact_summary(m.contacts),
        slave_vibration_rms=safe_sqrt(m.slave_accel_sq_sum / steps),
        saturation_fraction_master=fraction(m.saturated_steps_master),
        saturation_fraction_slave=fraction(m.saturated_steps_slave),
    )


def contact_summary(log: contacts.ContactLog) -> dict:
    """The Summary's contact_* fields from a ContactLog."""
    return dict(
        contact_count=log.count, contact_onset_master=log.onset_master, contact_onset_drift=log.onset_drift,
        contact_peak_force_env=log.peak_force_env, contact_peak_force_operator=log.peak_force_operator,
        contact_onset_trend=contacts.trend(log.onset_master, log.count),
        contact_operator_force_trend=contacts.trend(log.peak_force_operator, log.count),
    )


def drift_gain(config: LoopConfig, state: LoopState, params: Params):
    """The compensator's gain matrix this step: params.comp_gain, or with ``config.gain_schedule`` the
    learned K(k) I of core.schedule from the previous step's drift, slave PO residual, operator-felt force
    and the received sample's age (inside (3.49) for any parameters)."""
    if not config.gain_schedule:
        return params.comp_gain
    age = (state.k - state.forward.held_stamp).astype(params.dt.dtype)
    # the slave PO's W + dissipated after the last step (3.12), as the recursive observer keeps it
    inputs = schedule.features(state.drift, state.port_slave.residual, state.force_master, age)
    return schedule.gain(params.comp_schedule, inputs) * jnp.eye(config.dof, dtype=params.dt.dtype)


def rollout(config: LoopConfig, params: Params):
    """The whole run as one lax.scan. Returns (final LoopState, Summary, trajectory).

    The trajectory is a StepOutput with a leading time axis of steps // record_every samples
    (every record_every-th step), or None when record_every == 0; with record_envelope a
    ``scanning.Envelope`` of three such StepOutputs (sample, window min, window max).
    """
    state, trajectory = recorded_scan(lambda state: step(config, state, params), init(config, params),
                                      config.steps, config.record_every, config.record_envelope,
                                      unroll_off_cpu=UNROLL_OFF_CPU)
    return state, summarize(state, config.steps), trajectory


@functools.partial(jax.jit, static_argnums=(0, 2))
def batched_rollout(config: LoopConfig, params: Params, in_axes: Params):
    """``rollout`` vmapped over the leaves whose ``in_axes`` entry is 0; returns (Summary, trajectory).

    ``in_axes`` is a Params tree of 0 / None (hashable, so static), as made by ``scenario.stack``.
    """
    _, summary, trajectory = jax.vmap(functools.partial(rollout, config), in_axes=(in_axes,))(params)
    return summary, trajectory

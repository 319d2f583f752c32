"""Passivity observers and controllers of the Time Domain Passivity Approach (section 3.3).

Symbols -> code names:
  E_in, E_out (3.6)-(3.8)      -> ``PortEnergy.energy_in``, ``.energy_out``
  E_PC (3.15)/(3.16)/(3.20)/(3.24) -> ``PortEnergy.energy_pc`` (here with the factor Delta T, so
                                   that it is an energy in J; the thesis drops it in (3.15)-(3.16))
  W_M, W_S (3.11)-(3.12)       -> ``observed``; after the PC acts, ``observed + dissipated`` >= 0
  alpha, beta (3.13)-(3.14)    -> per-DoF gains (concatenated); d_x, d_f (3.18), (3.22) (coupled)

Port conventions (see ``teleop``): the master port has flow V_m and effort F_hat = -F_m (the slave
force as the master feels it); the slave port has flow V_sd and effort F_s. Power into the channel
at the master is F_hat . V_m; power out of the channel at the slave is F_s . V_sd.

Constructions:
- concatenated (3.13)-(3.16): one PO/PC per DoF, energies of shape (n,);
- coupled (3.17)-(3.24): one PO, energies of shape (1,), the PC acts along the inertia metric:
  impedance F_pc = d_x Lambda V_m, admittance V_pc = d_f Lambda^-1 F_s.
For one DoF the two coincide. Both are one function, ``pc_correction``.

Float32 (``compensated``): E_in is a sum over the whole run, so each step's increment loses
ulp(E_in) ~ 6e-7 J at 10 J, and the received increment E_in(k) - E_in(k-1) that the observer (3.11)
uses is off by as much (~0.05 % of a 1 W step's 1 mJ), and a deficit of that size had to pass as
rounding (the PC allowance), which made the float32 PC act later and in larger bursts than the float64
one (pc_fraction 0.45 against 0.65 on ch5-sam-teleop, bench/RESULTS.md). So in float32 E_in is carried
as an unevaluated sum hi + lo (a two-sum per step: lo keeps what hi's addition rounded away) and the
channel carries both; the received increment (hi - hi') + (lo - lo') is then exact to ~ulp of the
increment, and the allowance can follow this step's energies (``rounding_scale``). Float64 keeps one
term: its rounding (2e-15 J at 10 J) is far below the PCs' 2.5e-10 J floor.
"""
from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from .numerics import matvec, safe_div, tiny, vdot


class PortEnergy(NamedTuple):
    """Cumulative energies at one port of the TDPN (each (energy_dim,)), and the observer's state."""

    energy_in: jnp.ndarray  # into the channel from this side
    energy_out: jnp.ndarray  # out of the channel into this side (before the PC)
    energy_pc: jnp.ndarray  # dissipated by this side's PC
    residual: jnp.ndarray  # W + dissipated after the last step: E_in^remote - E_out + E_PC then (>= 0)
    received: jnp.ndarray  # the remote side's ``payload`` as received at the last step (payload_dim,)
    out_step: jnp.ndarray  # this step's E_out increment (``update_port``)
    energy_in_low: jnp.ndarray  # compensated: what energy_in's additions rounded away (E_in = hi + lo); else (0,)


def compensated(dtype) -> bool:
    """Whether ports of this dtype carry E_in as hi + lo (below float64; see the module docstring)."""
    return jnp.finfo(dtype).bits < 64


def payload_dim(energy_dim: int, dtype) -> int:
    """The energy values a packet carries: E_in, and in float32 its low part too."""
    return 2 * energy_dim if compensated(dtype) else energy_dim


def init_port(energy_dim: int, dtype=jnp.float64) -> PortEnergy:
    z = jnp.zeros((energy_dim,), dtype)
    low = z if compensated(dtype) else jnp.zeros((0,), dtype)
    return PortEnergy(z, z, z, z, jnp.zeros((payload_dim(energy_dim, dtype),), dtype), z, low)


def two_sum(a, b):
    """s = fl(a + b) and the error e with a + b = s + e exactly (Knuth's TwoSum, any magnitudes)."""
    s = a + b
    b_virtual = s - a
    return s, (a - (s - b_virtual)) + (b - b_virtual)


def payload(port: PortEnergy):
    """What the channel carries of this port's E_in: [hi | lo] in float32, E_in in float64."""
    if not compensated(port.energy_in.dtype):
        return port.energy_in
    return jnp.concatenate([port.energy_in, port.energy_in_low])


def received_increment(port: PortEnergy, energy_in_remote):
    """E_in^remote now minus as received at the last step, from the payloads: in float32 the high
    parts' difference (exact: Sterbenz) plus the low parts' difference."""
    change = energy_in_remote - port.received
    if not compensated(port.energy_in.dtype):
        return change
    half = port.energy_in.shape[0]
    return change[:half] + change[half:]


def port_power(effort, flow, coupled: bool):
    """Power effort . flow: the total (1,) for coupled, per DoF (n,) for concatenated."""
    prod = effort * flow
    return jnp.sum(prod, axis=-1, keepdims=True) if coupled else prod


def split_energy(power, dt):
    """Energy increments into and out of the channel over one step (3.6)-(3.8)."""
    return dt * jnp.maximum(power, 0.0), dt * jnp.maximum(-power, 0.0)


def update_port(port: PortEnergy, power_in, dt) -> PortEnergy:
    """Accumulate E_in and E_out from the power flowing into the channel at this port."""
    d_in, d_out = split_energy(power_in, dt)
    if not compensated(port.energy_in.dtype):
        energy_in, low = port.energy_in + d_in, port.energy_in_low
    else:
        high, rounded_away = two_sum(port.energy_in, d_in)
        energy_in, low = two_sum(high, port.energy_in_low + rounded_away)  # renormalised: |lo| <= ulp(hi) / 2
    return port._replace(energy_in=energy_in, energy_out=port.energy_out + d_out, out_step=d_out, energy_in_low=low)


def observe(port: PortEnergy, energy_in_remote):
    """Passivity observer (3.11)/(3.12): W = E_in^remote(k - T) - E_out(k) + E_PC(k-1), computed as
    the last step's W + dissipated, plus the energy received since, minus this step's output.
    ``energy_in_remote`` is the remote port's ``payload`` as received now.

    The same number in exact arithmetic, but not in its derivatives: differencing the cumulative sums
    cancels their tangents only to rounding, and where the PC acts at tiny forces (the slave before
    the first energy arrives: W ~ -1e-16 J at |F_s| ~ 1e-9 N) that rounding, divided by dT |F|^2,
    made float32 tuning gradients wrong by orders of magnitude and then NaN in reverse mode. After a
    PC action the residual is W + dissipated = W - W: zero, and its tangent zero, to the rounding of
    this step's W (not of the run's cumulative energies), so the PO's memory is cut in the derivatives
    as it is in the values."""
    return port.residual + received_increment(port, energy_in_remote) - port.out_step


def rounding_scale(port: PortEnergy):
    """The scale of W's rounding this step, |W + dissipated of the last step| + this step's output (float32:
    the received increment is exact, see the module docstring). W < 0 needs the output to exceed the
    other two terms, so wherever the PC could act this is at least half of all three. The PCs' allowance
    (``verdicts.pc_allowance``) follows it."""
    return jnp.abs(port.residual) + port.out_step


def after_pc(port: PortEnergy, observed, dissipated, energy_in_remote) -> PortEnergy:
    """The port after this step's PC: E_PC grows by what it dissipated; the observer keeps W +
    dissipated (the step's passivity margin) and the remote energy it was computed from."""
    return port._replace(energy_pc=port.energy_pc + dissipated, residual=observed + dissipated,
                         received=energy_in_remote)


def pc_gain(observed, norm_sq, dt, tolerance=0.0, temperature=0.0):
    """The PC damping (3.13)/(3.14)/(3.18)/(3.22): 0 if W >= -tolerance, else -W / (dT |x|^2).
    Returns (gain, active, the energy it dissipates: -W where active, else 0).

    Guarded by a double-where, so value and gradient are finite at |x| = 0 (where, in exact
    arithmetic, W < 0 cannot newly occur: the port power there is 0). ``tolerance`` (>= 0, default 0)
    lets rounding-level deficits pass: where two ports compute the same power in different
    floating-point ways (the SE(3) loop maps twists through Ad), W = -1e-17 would otherwise switch
    the PC on at zero delay; a run stays passive to within that tolerance.

    ``temperature`` tau > 0 (a static float, J): a smooth relaxation of the switch, the deficit
    max(-W, 0) times smoothstep(-W / tau) (C^1, zero for W >= 0, exactly -W for W <= -tau, so the PC
    never acts where the exact one would not and resets W to 0 beyond the band). In the band it
    removes too little (up to ~0.3 tau a step), so a relaxed run may miss passivity by that much.
    Measured on the 1-DoF wall task (``tune``): it does NOT make rollouts smoother to differentiate;
    the exact law does better (its W + dissipated = 0 reset cuts the energy state's memory, and its
    reverse-mode gradient matched central differences at 0.5-2 s horizons), while a residual deficit
    in the band keeps memory and the relaxed loss became rough (finite differences changing sign
    with the step). tau = 0 is the exact law.
    """
    if temperature > 0.0:
        u = jnp.clip(-observed / temperature, 0.0, 1.0)
        deficit = -observed * u * u * (3.0 - 2.0 * u)  # smoothstep activation: exact (-W) beyond W = -tau
        switched_on = deficit > 0.0
    else:
        deficit, switched_on = -observed, observed < -tolerance
    active = switched_on & (norm_sq > tiny(norm_sq.dtype))
    # (deficit / dT) / |x|^2, not deficit / (dT |x|^2): the derivative of a quotient carries the
    # denominator's inverse square, which overflowed float32 for dT |x|^2 < 5e-20 (a PC acting at a
    # force of 1e-9 N gave NaN tuning gradients); with |x|^2 > tiny it stays below 1 / tiny^2 < 1e38
    return jnp.where(active, safe_div(deficit / dt, norm_sq, threshold=tiny(norm_sq.dtype)), 0.0), active, \
        jnp.where(active, deficit, 0.0)


class PCResult(NamedTuple):
    correction: jnp.ndarray  # (n,) F_pc (3.25) or V_pc (3.27), to be subtracted
    dissipated: jnp.ndarray  # (energy_dim,) energy removed this step
    gain: jnp.ndarray  # (energy_dim,) alpha_i / beta_i or d_x / d_f
    active: jnp.ndarray  # (energy_dim,) bool


def pc_correction(observed, x, metric, dt, coupled: bool, tolerance=0.0, temperature=0.0) -> PCResult:
    """Impedance (x = V_m, metric = Lambda) or admittance (x = F_s, metric = Lambda^-1) PC.

    Coupled (3.17)-(3.24): correction = d metric x with d from W and |x|^2_metric = x^T metric x.
    Concatenated (3.13)-(3.16): per DoF, correction_i = g_i m_i x_i with g_i from W_i and
    m_i x_i^2 (m_i = metric_ii). This is (3.13)-(3.14) exactly (alpha_i = g_i m_i = -W_i/(dT x_i^2)),
    written so that for one DoF both constructions perform the same floating-point operations.
    The dissipated energy is exactly -W when the PC acts, so W + dissipated = max(W, 0) (with a
    ``temperature``, the relaxed deficit: W + dissipated >= 0).
    """
    if coupled:
        mx = matvec(metric, x)
        norm_sq = vdot(x, mx)[None]
        gain, active, dissipated = pc_gain(observed, norm_sq, dt, tolerance, temperature)
        correction = gain[0] * mx
    else:
        mx = jnp.diagonal(metric) * x
        norm_sq = x * mx
        gain, active, dissipated = pc_gain(observed, norm_sq, dt, tolerance, temperature)
        correction = gain * mx
    # the dissipated energy is the deficit itself (the correction's work dT x . correction is it to
    # rounding), so W + dissipated is exactly 0 after an action: no rounding-signed residual that would
    # switch the PC on again at the next step with nothing flowing
    return PCResult(correction, dissipated, gain, active)

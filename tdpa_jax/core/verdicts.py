"""The verdicts users publish: finite, passive, stable, and the slave termination's audit.

Every loop's ``Summary`` carries the same audit fields (``teleop``, ``se3_teleop``):

- ``min_passivity_margin``: min over time of the POs' W + dissipated (the channel after the PCs);
- ``energy_throughput``: E_in^M + E_in^S, the energies the POs handle (the scale of their rounding);
- ``energy_budget``: what the sources put in: the stored energy at k = 0, the operator's work
  dT sum max(F_h . V_m, 0) and the sampled PD spring's injection (below). The drift compensator's
  V_ad is a source inside the network, which the POs observe and the PCs passivate;
- ``peak_stored_energy``: max over time of the mechanical energy the loop stores (kinetic energies,
  the slave PD's spring, the wall);
- ``slave_termination_margin``: min over time of the net energy that flowed into the slave
  termination (PD + slave + environment) through the applied, post-PC port variables, dT sum
  F_s . V_sd (plus the sampled spring's injection, below), plus its initial storage; a passive
  termination keeps it >= 0;
- ``slave_termination_received``: dT sum max(F_s . V_sd, 0), the audit's scale;
- ``finite``: the state stayed finite.

Verdicts (``verdicts``):

- finite: the state and every summary value are finite (a float32 NaN in a metric counts);
- stable: finite and peak_stored_energy <= 10 x energy_budget + 1e-9 J. A passive loop with passive
  terminations stores at most what its sources put in (the semi-implicit integrator's energy error
  is bounded and small inside the explicit-stability bound, ``config.check_explicit_stability``); a
  diverging run exceeds it by orders of magnitude within a few time constants (measured: the
  random 1-DoF/3-DoF scenarios of the tests peak at 0.7 x their budget, a 1e6 N m/rad wall at
  dT = 1 ms at 234 x to 2e10 x: ``bench/experiments/verdict_figures.py audit`` / ``diverge``);
- passive: finite and min_passivity_margin >= -tolerance. The tolerance is 1e-9 J, widened to 64 ulp
  of the energies handled (the float32 case) only for a stable run: a blow-up, whose throughput
  grows without bound, cannot widen its own tolerance;
- slave_termination_active: the slave termination emitted more than it received and stored,
  slave_termination_margin < -(1e-9 J + 1e-3 x slave_termination_received). The margin credits the
  one activity that a sampled PD spring has by construction, dT^2 V_sd^T K_p V_sd / 2 a step (its
  reference end moves by dT V_sd while the force of the step is that of the old reference;
  ``spring_sampling_energy`` reports it): with damping on the measured velocity the termination
  passes (the tests' random scenarios: margin >= -2e-15 of the received energy), with the
  one-step-late reference velocity in the damper (``slave_pd.feedforward = 1``) it is flagged
  (8 of 24 random 1-DoF, 17 and 15 of 24 3-DoF coupled and concatenated scenarios). TDPA passivates the channel only:
  a run with an active termination is not covered by its passivity argument, whatever the PO
  margins say.
"""
from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

ENERGY_FLOOR = 1e-9  # J: absolute tolerance of every energy verdict
ROUNDING_ULPS = 64.0
STORED_ENERGY_RATIO = 10.0
TERMINATION_RTOL = 1e-3


class EnergyAudit(NamedTuple):
    """The loops' running energy audit (a field of their Metrics): sources, storage, and the slave
    termination's port energy from the applied, post-PC variables."""

    energy_operator: jnp.ndarray  # dT sum max(F_h . V_m, 0): the most the operator put in
    stored_energy_initial: jnp.ndarray  # E_mech at k = 0 (e.g. a wall penetrated at the start)
    peak_stored_energy: jnp.ndarray  # max_k E_mech(k)
    slave_termination_energy: jnp.ndarray  # dT sum F_s . V_sd + spring_sampling_energy
    slave_termination_min: jnp.ndarray  # its minimum over time (from 0)
    slave_termination_received: jnp.ndarray  # dT sum max(F_s . V_sd, 0)
    spring_sampling_energy: jnp.ndarray  # dT^2 sum (V_sd^T K_p V_sd) / 2: the sampled PD spring's injection


def init_audit(stored_energy_initial) -> EnergyAudit:
    zero = jnp.zeros_like(stored_energy_initial)
    return EnergyAudit(zero, stored_energy_initial, zero, zero, zero, zero, zero)


def update_audit(audit: EnergyAudit, dt, operator_power, stored_energy, termination_power, spring_sampling) -> EnergyAudit:
    """One step: ``operator_power`` F_h . V_m, ``stored_energy`` E_mech, ``termination_power`` F_s . V_sd
    (applied variables), ``spring_sampling`` this step's dT^2 V_sd^T K_p V_sd / 2."""
    termination = audit.slave_termination_energy + dt * termination_power + spring_sampling
    return EnergyAudit(
        energy_operator=audit.energy_operator + dt * jnp.maximum(operator_power, 0.0),
        stored_energy_initial=audit.stored_energy_initial,
        peak_stored_energy=jnp.maximum(audit.peak_stored_energy, stored_energy),
        slave_termination_energy=termination,
        slave_termination_min=jnp.minimum(audit.slave_termination_min, termination),
        slave_termination_received=audit.slave_termination_received + dt * jnp.maximum(termination_power, 0.0),
        spring_sampling_energy=audit.spring_sampling_energy + spring_sampling,
    )


AUDIT_FIELDS = ("energy_budget", "peak_stored_energy", "slave_termination_margin", "slave_termination_received",
                "spring_sampling_energy")


def audit_summary(audit: EnergyAudit) -> dict:
    """The Summary fields of the audit, AUDIT_FIELDS (module docstring)."""
    return dict(
        energy_budget=audit.stored_energy_initial + audit.energy_operator + audit.spring_sampling_energy,
        peak_stored_energy=audit.peak_stored_energy,
        slave_termination_margin=audit.slave_termination_min + audit.stored_energy_initial,
        slave_termination_received=audit.slave_termination_received,
        spring_sampling_energy=audit.spring_sampling_energy,
    )


def passivity_tolerance(energy_scale, dtype):
    """The margin below which a run counts as not passive: 1e-9 J, or 64 ulp of ``energy_scale``
    (the float32 case), whichever is larger."""
    return jnp.maximum(ENERGY_FLOOR, ROUNDING_ULPS * jnp.finfo(dtype).eps * energy_scale)


def pc_allowance(energy_scale, dtype):
    """The deficit the loops' PCs let pass as rounding (``passivity.pc_gain``'s tolerance): a quarter of
    ``passivity_tolerance``, so a run's margin stays well inside the verdict's. The loops pass the scale of
    this step's observer terms (``passivity.rounding_scale``), not the run's cumulative energies: in
    float32 the latter let deficits of ~1e-5 J pass at 10 J handled, and the PCs acted later and in bursts
    (bench/RESULTS.md, session 24). In float64 both give the 2.5e-10 J floor."""
    return 0.25 * passivity_tolerance(energy_scale, dtype)


def all_finite(summary):
    """The loop's own finite flag and every floating summary value finite, per run (a value with more
    axes than the flag, such as the contacts, must be finite in every entry)."""
    ok = jnp.asarray(summary.finite, bool)
    for value in summary:
        value = jnp.asarray(value)
        if jnp.issubdtype(value.dtype, jnp.floating):  # per-run arrays (the contacts) reduced over their own axes
            ok = ok & jnp.all(jnp.isfinite(value), axis=tuple(range(ok.ndim, value.ndim)))
    return ok


def verdicts(summary) -> dict:
    """Per run (arrays of the summary's batch shape): passivity_tolerance, finite, passive, stable,
    slave_termination_active. See the module docstring for each rule."""
    finite = all_finite(summary)
    stable = finite & (summary.peak_stored_energy <= STORED_ENERGY_RATIO * summary.energy_budget + ENERGY_FLOOR)
    # rounding is allowed for in proportion to the energies handled only where those are bounded
    scale = jnp.where(stable, summary.energy_throughput, 0.0)
    tol = passivity_tolerance(scale, jnp.result_type(summary.min_passivity_margin))
    passive = finite & (summary.min_passivity_margin >= -tol)
    allowance = ENERGY_FLOOR + TERMINATION_RTOL * summary.slave_termination_received
    # a NaN audit counts as active: `~(x >= -a)` rather than `x < -a`
    active = ~(summary.slave_termination_margin >= -allowance)
    return {"passivity_tolerance": tol, "finite": finite, "passive": passive, "stable": stable,
            "slave_termination_active": active}


VERDICTS = ("passivity_tolerance", "finite", "passive", "stable", "slave_termination_active")

"""The thesis's qualitative chapter-3 claims as tests on a study's metrics, and where in parameter
space they hold (``engines.sensitivity``, ``tdpa-jax claims``).

A claim reads the summary metrics of named cases (``ch3-1dof-wall``'s ``rtt100-none``, ...; any study
with those case names) and returns a signed margin: > 0 where it holds, in units that make margins of
different claims comparable (log ratios against the threshold, or a trend in units of its tolerance),
so the most robust parameter point is the one whose smallest margin is largest.

Section 3.6.1 (1-DoF wall, per round-trip delay r of 100, 200 and 500 ms):

- ``passive``: every case passive (the verdict of ``verdicts``);
- ``contacts_earlier@r`` (Fig. 3.7a): without compensation the slave meets the wall at least three
  times and each contact happens earlier in the master's stroke, the onset position falling by more
  than ``ONSET_TREND`` rad a contact;
- ``operator_pushes_harder@r`` (Fig. 3.7b): and the operator's peak force grows from contact to
  contact (by more than ``FORCE_TREND`` of its mean a contact);
- ``compensators_remove_drift@r`` (Figs. 3.8a/3.9a): at the wall contacts after the first, both
  compensators leave less than half the uncompensated drift (``later_contact_drift``; not the drift RMS
  over the run, which the drift built up *during* each contact dominates: while the slave is held by
  the wall its PC stops the reference and no compensator can act until the next passivity gap);
- ``accumulator_spikes@r`` (Fig. 3.8b): the accumulator's peak slave torque exceeds 3x the gain-K's;
- ``accumulator_injects_more@r`` (Figs. 3.8d/3.9d): its injected energy E_ad exceeds 10x the gain-K's;
- ``gain_forces_normal@r`` (Fig. 3.9b): the gain-K's peak slave torque stays within 1.5x the largest
  uncompensated one (the task's normal range);
- ``accumulator_vibrates@r`` (Fig. 3.8a): the slave's rms acceleration with the accumulator exceeds
  2x the gain-K's;
- ``pc_busier_at_500``: the slave PC acts in more steps at 500 ms than at 100 ms ("the system tends
  to become more active").

Reported but not used to choose defaults (``calibrate = False``): ``pc_almost_always@500``, the slave
PC acting in more than 80 % of the steps at 500 ms, which the thesis attributes to the human operator
adding "extra low amplitude movements" (a scripted sinusoid does not).

Section 3.6.2 (3-DoF, RTT 200 ms, cases ``none`` and ``gain``): ``passive``; ``pc_drift`` (the
admittance PC alone leaves a drift of more than 5 mm); ``impedance_pc_acts`` (the master PC acts in
more than 1 % of the steps); ``compensator_reduces_drift`` (gain-K below 0.7x the uncompensated drift
RMS); ``compensated_forces_normal`` (its peak slave force within 1.5x the uncompensated).
"""
from __future__ import annotations

import math
from typing import Callable, NamedTuple

import numpy as np

RTTS = (100, 200, 500)
ONSET_TREND = 0.01  # rad a contact: "earlier each time" by more than this
FORCE_TREND = 0.02  # of the mean peak operator force a contact
MIN_CONTACTS = 3


class Claim(NamedTuple):
    id: str
    text: str  # what the thesis says, with the figure
    cases: tuple[str, ...]  # the case names it reads
    margin: Callable[[dict], float]  # metrics by case name -> signed margin (> 0: holds)
    calibrate: bool = True  # used to choose the shipped defaults


def _log_ratio(a, b):
    """log(a / b), finite for zeros (a tiny floor): > 0 iff a > b."""
    floor = 1e-300
    return math.log(max(float(a), floor)) - math.log(max(float(b), floor))


def _passive(names):
    return lambda m: 1.0 if all(m[n]["passive"] for n in names) else -1.0


def _contacts_earlier(r):
    def margin(m):
        c = m[f"rtt{r}-none"]
        if c["contact_count"] < MIN_CONTACTS:
            return -1.0 - (MIN_CONTACTS - c["contact_count"])
        return _log_ratio(-c["contact_onset_trend"], ONSET_TREND)
    return margin


def _operator_pushes_harder(r):
    def margin(m):
        c = m[f"rtt{r}-none"]
        n = min(int(c["contact_count"]), len(c["contact_peak_force_operator"]))
        if n < MIN_CONTACTS:
            return -1.0 - (MIN_CONTACTS - n)
        mean = float(np.mean(c["contact_peak_force_operator"][:n]))
        return _log_ratio(c["contact_operator_force_trend"], FORCE_TREND * max(mean, 1e-12))
    return margin


def later_contact_drift(c) -> float:
    """The mean |x_err| at the onsets of a case's contacts after the first (what a compensator had the
    chance to remove), or its largest drift where it made fewer than two contacts (the slave stalled)."""
    n = min(int(c["contact_count"]), len(c["contact_onset_drift"]))
    return float(np.mean(c["contact_onset_drift"][1:n])) if n >= 2 else float(c["drift_max"])


def _removes_drift(none, accumulator, gain):
    return lambda m: _log_ratio(later_contact_drift(m[none]),
                                2.0 * max(later_contact_drift(m[accumulator]), later_contact_drift(m[gain])))


def _ratio_claim(numerator, denominator, factor):
    """margin = log(numerator(m) / (factor * denominator(m)))."""
    return lambda m: _log_ratio(numerator(m), factor * denominator(m))


def _wall_claims() -> list[Claim]:
    names = tuple(f"rtt{r}-{c}" for r in RTTS for c in ("none", "accumulator", "gain"))
    claims = [Claim("passive", "every case passive (TDPA passivates the channel)", names, _passive(names))]
    for r in RTTS:
        n, a, g = f"rtt{r}-none", f"rtt{r}-accumulator", f"rtt{r}-gain"
        claims += [
            Claim(f"contacts_earlier@{r}", "uncompensated, the wall contacts happen earlier at each time (Fig. 3.7a)",
                  (n,), _contacts_earlier(r)),
            Claim(f"operator_pushes_harder@{r}", "uncompensated, the operator exerts higher forces contact by contact (Fig. 3.7b)",
                  (n,), _operator_pushes_harder(r)),
            Claim(f"compensators_remove_drift@{r}", "both compensators eliminate the drift (Figs. 3.8a, 3.9a): at the "
                  "contacts after the first, < 0.5x the uncompensated drift", (n, a, g), _removes_drift(n, a, g)),
            Claim(f"accumulator_spikes@{r}", "the accumulator's torque spikes (Fig. 3.8b): peak > 3x gain-K's",
                  (a, g), _ratio_claim(lambda m, a=a: m[a]["peak_slave_force"], lambda m, g=g: m[g]["peak_slave_force"], 3.0)),
            Claim(f"accumulator_injects_more@{r}", "the accumulator injects much more energy E_ad (Figs. 3.8d, 3.9d): > 10x",
                  (a, g), _ratio_claim(lambda m, a=a: m[a]["energy_injected"], lambda m, g=g: m[g]["energy_injected"], 10.0)),
            Claim(f"gain_forces_normal@{r}", "gain-K keeps the forces within their normal range (Fig. 3.9b): < 1.5x none's largest",
                  (g,) + tuple(f"rtt{x}-none" for x in RTTS),
                  _ratio_claim(lambda m: 1.5 * max(m[f"rtt{x}-none"]["peak_slave_force"] for x in RTTS),
                               lambda m, g=g: m[g]["peak_slave_force"], 1.0)),
            Claim(f"accumulator_vibrates@{r}", "the accumulator's spikes make the slave oscillate (Fig. 3.8a): rms accel > 2x gain-K's",
                  (a, g), _ratio_claim(lambda m, a=a: m[a]["slave_vibration_rms"], lambda m, g=g: m[g]["slave_vibration_rms"], 2.0)),
        ]
    claims += [
        Claim("pc_busier_at_500", "at 500 ms the system is more active: the slave PC acts more often than at 100 ms",
              ("rtt100-none", "rtt500-none"),
              _ratio_claim(lambda m: m["rtt500-none"]["pc_fraction_slave"], lambda m: m["rtt100-none"]["pc_fraction_slave"], 1.0)),
        Claim("pc_almost_always@500", "at 500 ms the PC acts at almost all time steps (> 80 %; a human operator's doing)",
              ("rtt500-none",), _ratio_claim(lambda m: m["rtt500-none"]["pc_fraction_slave"], lambda m: 0.8, 1.0),
              calibrate=False),
    ]
    return claims


def _three_dof_claims() -> list[Claim]:
    return [
        Claim("passive", "both cases passive", ("none", "gain"), _passive(("none", "gain"))),
        Claim("pc_drift", "the admittance PC alone generates significant drift (Fig. 3.17): max > 5 mm",
              ("none",), _ratio_claim(lambda m: m["none"]["drift_max"], lambda m: 0.005, 1.0)),
        Claim("impedance_pc_acts", "the impedance PC intermittently reduces the forces (Fig. 3.18): > 1 % of steps",
              ("none",), _ratio_claim(lambda m: m["none"]["pc_fraction_master"], lambda m: 0.01, 1.0)),
        Claim("compensator_reduces_drift", "the compensator removes the drift (Fig. 3.20): RMS < 0.7x none",
              ("none", "gain"), _ratio_claim(lambda m: 0.7 * m["none"]["drift_rms"], lambda m: m["gain"]["drift_rms"], 1.0)),
        Claim("compensated_forces_normal", "with the compensator the forces stay in range (Fig. 3.21): peak < 1.5x none",
              ("none", "gain"), _ratio_claim(lambda m: 1.5 * m["none"]["peak_slave_force"], lambda m: m["gain"]["peak_slave_force"], 1.0)),
    ]


CLAIM_SETS = {"1-DoF wall (section 3.6.1)": _wall_claims(), "3-DoF (section 3.6.2)": _three_dof_claims()}


def claims_for(case_names) -> tuple[str, list[Claim]] | None:
    """The claim set whose cases are all among ``case_names`` (None if no set applies)."""
    names = set(case_names)
    for title, claims in CLAIM_SETS.items():
        if all(set(c.cases) <= names for c in claims):
            return title, claims
    return None


def evaluate(metrics_by_case: dict[str, dict]) -> list[dict]:
    """Every claim of the set that applies: [{claim, holds, margin, text, calibrate}], or [] if none applies."""
    found = claims_for(metrics_by_case)
    if found is None:
        return []
    return [{"claim": c.id, "holds": bool(margin > 0), "margin": float(margin), "text": c.text, "calibrate": c.calibrate}
            for c in found[1] for margin in [c.margin(metrics_by_case)]]

"""The SAM whole-body control kind (``kind = "sam-wbc"``): the controllers of section 4.5 on a scripted
tool-pose reference (ch4-wbc, Table 4.3). Spec and runner: ``sam_wbc_study``.

Sweeps (``tdpa-jax sweep``, ``check``): any case field (the controller structure ``projection`` and
``tau_mu`` are parameters, not compiled structure; the Cartesian and null-space gains, K_Pb, K_Db, the
mass scale, the initial posture, the reference waypoints) is sampled per scenario; each scenario is a
validated ``WbcCaseSpec`` converted by the study's own ``case_builder``, so a sweep's scenario and a
study's case with the same fields run the same numbers. The results table holds Table 4.3's quantities
per scenario; the verdicts are ``finite``, ``thrust_feasible`` (the allocation's thrusts inside
[0, u_max] at every step) and ``within_torque_limits`` (every arm torque inside its data-sheet limit).
The kind has no channel and no passivity, so ``tdpa-jax tune`` (whose objectives are drift, force and
passivity) does not take it.
"""
from __future__ import annotations

from typing import Any, NamedTuple

from . import sam_wbc_study
from .base import SAM_CPU_LAPACK_CALL, ChunkProgram, Loop, StudyKind, SweepReport, SweepSupport


class WbcSweepSummary(NamedTuple):
    """One scenario's row: Table 4.3's means (``sam_wbc_study.TABLE_COLUMNS``; q_1-6 is ``mean_base_sq``,
    w ``mean_manipulability``; the torque norms are ``mean_``, apart from the case field ``tau_mu``) and
    the extremes of ``simulate.TrackingSummary``."""

    x_e: Any  # mean |position error| per world axis [m]
    y_e: Any
    z_e: Any
    phi_e: Any  # mean |RPY error| of R_D^T R_T [rad]
    theta_e: Any
    psi_e: Any
    mean_base_sq: Any  # mean ||q_1-6||^2
    mean_manipulability: Any  # mean w(q)
    mean_tau_x: Any  # mean torque norms [N m]
    mean_tau_n: Any
    mean_tau_mu: Any
    max_position_error: Any  # [m]
    max_rotation_error: Any  # [rad]
    thrust_feasible_fraction: Any  # of the steps
    max_thrust: Any  # [N]
    min_thrust: Any
    peak_torque_ratio: Any  # max |tau_i| / limit_i over the arm joints (commanded)
    thrust_saturated_fraction: Any  # steps with a commanded thrust outside [0, u_max]
    torque_saturated_fraction: Any  # steps with a commanded arm torque beyond its limit
    actuator_limit_excess: Any  # the largest applied actuator force outside its range (MuJoCo plant: 0)
    finite: Any


def flat_summary(summary) -> WbcSweepSummary:
    """A ``TrackingSummary`` (batched) as scalar columns."""
    pos, rpy = summary.mean_abs_position_error, summary.mean_abs_rpy_error
    return WbcSweepSummary(
        pos[..., 0], pos[..., 1], pos[..., 2], rpy[..., 0], rpy[..., 1], rpy[..., 2], summary.mean_base_sq,
        summary.mean_manipulability, summary.mean_tau_x, summary.mean_tau_n, summary.mean_tau_mu,
        summary.max_position_error, summary.max_rotation_error, summary.thrust_feasible_fraction,
        summary.max_thrust, summary.min_thrust, summary.peak_torque_ratio, summary.thrust_saturated_fraction,
        summary.torque_saturated_fraction, summary.actuator_limit_excess, summary.finite)


VERDICTS = ("finite", "thrust_feasible", "within_torque_limits")


def wbc_verdicts(summary: WbcSweepSummary) -> dict:
    """finite (the state and every value), thrust_feasible, within_torque_limits (a NaN fails both)."""
    from ..core.verdicts import all_finite

    finite = all_finite(summary)
    return {"finite": finite, "thrust_feasible": finite & (summary.thrust_feasible_fraction >= 1.0),
            "within_torque_limits": finite & (summary.peak_torque_ratio <= 1.0)}


def _program(sweep, study) -> ChunkProgram:
    from ..slaves.sam import physics, simulate
    from .scenario import scenario_cases, stack

    per_case, models = sam_wbc_study.case_builder(study)
    config = sam_wbc_study.tracking_config(study, record_every=0)
    on_device = physics.put(models)

    def params(values, keys):
        cases = scenario_cases(sam_wbc_study.WbcCaseSpec, sweep.defaults, values, len(keys[0]))
        return stack([per_case(case) for case in cases])

    def rollout(axes):
        batched = simulate.batched_rollout(on_device, config, axes)
        return lambda p: flat_summary(batched(p)[0])

    def check_size(batch, itemsize):
        return None  # a scenario carries its state and running sums only (record_every = 0): no buffer to size

    from ..io.trace_cache import models_identity

    return ChunkProgram(params, rollout, config.steps, check_size, Loop(config), models_identity(models))


REPORT = SweepReport(
    quantiles=("max_position_error", "max_rotation_error", "x_e", "y_e", "z_e", "mean_base_sq", "mean_tau_x",
               "mean_tau_n", "thrust_feasible_fraction", "min_thrust", "max_thrust", "peak_torque_ratio"),
    worst=(("max_position_error", False), ("thrust_feasible_fraction", True), ("peak_torque_ratio", False)),
    maps={"tracking_map.png": (("max_position_error", "max tool position error [m]"),
                               ("max_rotation_error", "max tool rotation error [rad]")),
          "thrust_feasibility_map.png": (("thrust_feasible_fraction", "thrust-feasible fraction of the steps"),
                                         ("peak_torque_ratio", "peak arm torque / limit"))},
)

SWEEP = SweepSupport(
    program=_program, metrics=WbcSweepSummary._fields,
    check_metrics=("max_position_error", "max_rotation_error", "x_e", "y_e", "z_e", "phi_e", "theta_e", "psi_e",
                   "mean_base_sq", "mean_manipulability", "mean_tau_x", "mean_tau_n", "mean_tau_mu", "thrust_feasible_fraction",
                   "min_thrust", "max_thrust", "peak_torque_ratio", "finite", "thrust_feasible", "within_torque_limits"),
    report=REPORT, categorical={"projection": ("nullspace", "identity"), "tau_mu": (True, False)},
    verdicts=lambda: (wbc_verdicts, VERDICTS),
)


def _run(study, out_dir, figures=True, progress=print):
    return sam_wbc_study.run_wbc_study(study, out_dir, figures=figures, progress=progress)


KIND = StudyKind(
    name="sam-wbc",
    summary="whole-body control of the SAM (MJX) on a scripted tool-pose reference (section 4.5)",
    parse=sam_wbc_study.parse_wbc_study, run=_run, case_model=sam_wbc_study.WbcCaseSpec, sim_model=sam_wbc_study.WbcSimSpec, mjx=True, cpu_lapack_call=SAM_CPU_LAPACK_CALL,
    sweep=SWEEP, figures=sam_wbc_study.figures_of_study,
)

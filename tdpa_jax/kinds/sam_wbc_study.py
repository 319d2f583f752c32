"""Whole-body control studies of the SAM (``kind = "sam-wbc"``): thesis section 4.5, Tables 4.1-4.3.

A study is TOML like every other (defaults x cases x grid, see ``config``); each case is one
controller on one scripted tool-pose reference. All cases run as one vmapped batch (controller
structure and gains are arrays). Outputs: ``summary.json`` (Table 4.3 quantities per case plus
tracking extremes, thrust feasibility and torque-limit use), ``metrics.csv``, ``table.md`` (the
Table 4.3 layout), and per case a figure in the style of Figs. 4.4-4.15 (positions, RPY, torque
norms, base norm and manipulability, thrusts).

Checked before anything is compiled: ranges and shapes (naming the field), symmetric positive-
definite K_D (positive semi-definite K_Pb, K_Db), a rank-6 octarotor allocation, the model file, and
the explicit-damping stability bound dt * max eig(Lambda_x^-1 K_D) < 2 at the initial pose.
"""
from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import Field

from ..io.config import (Gain, NonNeg, Pos, ReferenceSpec, StudyError, _Strict, check_run_dir, check_reference,
                         expand_cases, symmetric_gain)
from ..io.storage import package_versions




class OctarotorSpec(_Strict):
    """Nominal geometry (see ``sam.thrust``); no public SAM propeller layout exists."""

    radius: Pos = 0.55  # m: rotor distance from the platform centre
    tilt: Annotated[float, Field(ge=0.0, lt=1.5707963267948966)] = 0.5236  # rad: alternating rotor tilt
    drag_ratio: NonNeg = 0.02  # m: rotor drag torque / thrust
    u_max: Pos = 150.0  # N: a rotor's largest thrust


class WbcSimSpec(_Strict):
    dt: Pos = 0.001  # s: the control and integration step
    duration: Pos = 10.0  # s
    record_every: Annotated[int, Field(ge=1)] = 10  # trajectory decimation for figures
    model: str | None = None  # MJCF path; default the packaged models/sam.xml (plant.DEFAULT_MODEL)
    octarotor: OctarotorSpec = OctarotorSpec()

    @property
    def steps(self) -> int:
        return int(round(self.duration / self.dt))


class WbcGainsSpec(_Strict):
    """The whole-body controller: structure and the gains of Tables 4.1 and 4.2."""

    projection: Literal["nullspace", "identity"] = "nullspace"  # N^T Z (4.8), or I_13 (controller no. 1)
    tau_mu: bool = True  # the decoupling torque (4.9)
    k_v: Pos = 500.0  # N/m: Cartesian stiffness, Table 4.1
    k_w: Pos = 300.0  # N m/rad
    K_D: Gain = [100.0, 100.0, 300.0, 230.0, 230.0, 230.0]  # on [omega; v]
    K_Pb: Gain = 100.0  # Table 4.2 (the thesis prints I_3 for the six base joints; used as 100 I_6)
    K_Db: Gain = 200.0
    K_m: NonNeg = 0.2  # manipulability ascent gain on q_10 (4.19)
    K_d10: NonNeg = 2.0  # N m s/rad: its damping
    mass_scale: Pos = 1.0  # every body's mass and inertia
    q0: list[float] | Literal["home"] = "home"  # initial joints (13), or the model's home key


class WbcCaseSpec(WbcGainsSpec):
    name: str = ""
    reference: ReferenceSpec = ReferenceSpec()


class WbcStudySpec(_Strict):
    name: str
    description: str = ""
    kind: Literal["sam-wbc"] = "sam-wbc"
    sim: WbcSimSpec = WbcSimSpec()
    cases: list[WbcCaseSpec]


def check_gains(case: WbcGainsSpec):
    symmetric_gain("K_D", case.K_D, definite=True)
    symmetric_gain("K_Pb", case.K_Pb, definite=False)
    symmetric_gain("K_Db", case.K_Db, definite=False)
    if case.q0 != "home" and len(case.q0) != 13:
        raise StudyError(f"field 'q0': needs 13 joint values (or \"home\"), got {len(case.q0)}")


def parse_wbc_study(raw: dict, file_names: bool = True) -> WbcStudySpec:
    """A validated sam-wbc study (``file_names``: see ``config.expand_cases``), the explicit-damping bound
    checked for every case at its initial posture."""
    cases, sim = expand_cases(raw, WbcCaseSpec, WbcSimSpec, file_names)
    for case in cases:
        try:
            check_gains(case)
            check_reference(case.reference)
        except StudyError as err:
            raise StudyError(f"case '{case.name}': {err}") from None
    study = WbcStudySpec(name=raw["name"], description=raw.get("description", ""), sim=sim, cases=cases)
    damping_step_ratios(study, model_of(study))
    return study


def damping_step_ratios(study: WbcStudySpec, model) -> list[float]:
    """Each case's dt * max eig(Lambda_x^-1 K_D) at q0, or StudyError naming the case where it is >= 2."""
    ratios = []
    for case in study.cases:
        ratio = damping_step_ratio(model, initial_q(model, case), symmetric_gain("K_D", case.K_D, True), study.sim.dt)
        if ratio >= 2.0:
            raise StudyError(f"case '{case.name}': field 'K_D': dt * max eig(Lambda_x^-1 K_D) = {ratio:.3g} at q0, "
                             f"must be < 2 for the explicit 1/dt loop to be stable; lower K_D or sim.dt")
        ratios.append(ratio)
    return ratios


def model_of(study):
    from ..slaves.sam import plant

    try:
        return plant.load_model(study.sim.model or plant.DEFAULT_MODEL)
    except plant.ModelError as err:
        raise StudyError(f"field 'sim.model': {err}") from None


def initial_q(model, case: WbcGainsSpec) -> np.ndarray:
    return np.array(model.key_qpos[0] if case.q0 == "home" else case.q0, dtype=float)


def damping_step_ratio(model, q, K_D, dt) -> float:
    """dt * max eig(Lambda_x^-1 K_D) at q (MuJoCo C, no compilation): explicit damping needs < 2."""
    from ..slaves.sam import plant

    M, _, J = plant.c_api_dynamics(model, q, np.zeros(model.nv))
    Lambda_inv = J @ np.linalg.solve(M, J.T)
    return float(dt * np.max(np.real(np.linalg.eigvals(Lambda_inv @ K_D))))


def case_builder(study: WbcStudySpec):
    """(per_case(case) -> TrackingParams, model) for the study's sim: every case of a batch, or every
    scenario of a sweep chunk (``kinds.sam_wbc``), becomes its parameters the same way."""
    from ..slaves.sam import plant, simulate
    from .scenario import pose_waypoints

    model = model_of(study)
    thrust_pinv = np.linalg.pinv(allocation(study))
    nominal = plant.nominal_params(model)
    limits = torque_limits(model)

    def per_case(case: WbcCaseSpec):
        return simulate.TrackingParams(
            gains=wbc_gains(case), reference=pose_waypoints(case.reference),
            plant=nominal._replace(mass_scale=nominal.mass_scale * case.mass_scale),
            q0=initial_q(model, case), qd0=np.zeros(model.nv), thrust_pinv=thrust_pinv,
            u_max=study.sim.octarotor.u_max, torque_limits=limits)

    return per_case, model


def tracking_config(study: WbcStudySpec, record_every: int | None = None):
    from ..slaves.sam import simulate

    return simulate.TrackingConfig(steps=study.sim.steps, dt=study.sim.dt,
                                   record_every=study.sim.record_every if record_every is None else record_every)


def build(study: WbcStudySpec):
    """(model, config, params, in_axes, stability ratios): everything checked, nothing compiled."""
    from .scenario import stack_cases

    per_case, model = case_builder(study)
    ratios = damping_step_ratios(study, model)
    params, in_axes = stack_cases([per_case(c) for c in study.cases])
    return model, tracking_config(study), params, in_axes, ratios


def wbc_gains(case: WbcGainsSpec):
    from ..slaves.sam import wbc

    return wbc.WbcGains(
        k_v=case.k_v, k_w=case.k_w, K_D=symmetric_gain("K_D", case.K_D, True), K_Pb=symmetric_gain("K_Pb", case.K_Pb, False),
        K_Db=symmetric_gain("K_Db", case.K_Db, False), K_m=case.K_m, K_d10=case.K_d10,
        null_space_projection=float(case.projection == "nullspace"), coriolis_decoupling=float(case.tau_mu))


def allocation(study) -> np.ndarray:
    """B of the study's octarotor, or StudyError."""
    from ..slaves.sam import thrust

    try:
        return thrust.allocation_matrix(thrust.OctarotorGeometry(**study.sim.octarotor.model_dump()))
    except thrust.AllocationError as err:
        raise StudyError(f"field 'sim.octarotor': {err}") from None


def torque_limits(model) -> np.ndarray:
    """|tau_i| limits from the actuators' ctrlrange (inf where unlimited: the base)."""
    limits = np.full(model.nv, np.inf)
    for a in range(model.nu):
        if model.actuator_ctrllimited[a]:
            limits[model.actuator_trnid[a, 0]] = np.max(np.abs(model.actuator_ctrlrange[a]))
    return limits


TABLE_COLUMNS = ["x_e", "y_e", "z_e", "phi_e", "theta_e", "psi_e", "q_1-6", "w", "tau_x", "tau_n", "tau_mu"]


def case_rows(study: WbcStudySpec, summary, ratios) -> list[dict]:
    s = {k: np.asarray(v) for k, v in summary._asdict().items()}
    rows = []
    for i, case in enumerate(study.cases):
        pos, rpy = s["mean_abs_position_error"][i], s["mean_abs_rpy_error"][i]
        rows.append({
            "name": case.name, "projection": case.projection, "tau_mu": case.tau_mu,
            **dict(zip(TABLE_COLUMNS, [*map(float, pos), *map(float, rpy), float(s["mean_base_sq"][i]),
                                       float(s["mean_manipulability"][i]), float(s["mean_tau_x"][i]),
                                       float(s["mean_tau_n"][i]), float(s["mean_tau_mu"][i])])),
            "max_position_error": float(s["max_position_error"][i]),
            "max_rotation_error": float(s["max_rotation_error"][i]),
            "thrust_feasible_fraction": float(s["thrust_feasible_fraction"][i]),
            "max_thrust": float(s["max_thrust"][i]), "min_thrust": float(s["min_thrust"][i]),
            "peak_torque_ratio": float(s["peak_torque_ratio"][i]),
            "damping_step_ratio": ratios[i],
            "finite": bool(s["finite"][i]),
        })
    return rows


def markdown_table(rows: list[dict]) -> str:
    """Table 4.3's layout: mean |errors| [m, rad], mean ||q_1-6||^2, mean w, mean torque norms."""
    head = "| case | " + " | ".join(TABLE_COLUMNS) + " | thrust feasible |\n"
    head += "|" + " --- |" * (len(TABLE_COLUMNS) + 2) + "\n"
    body = "".join("| " + r["name"] + " | " + " | ".join(f"{r[c]:.4g}" for c in TABLE_COLUMNS)
                   + f" | {100 * r['thrust_feasible_fraction']:.1f} % |\n" for r in rows)
    return head + body


def figures_of_study(study: WbcStudySpec, rows: list[dict], traj: dict) -> dict:
    """One figure per case in the style of Figs. 4.4-4.15."""
    from ..io import plots

    return {f"case-{case.name}.png": plots.wbc_case_figure({k: v[i] for k, v in traj.items()}, f"{study.name}: {case.name}")
            for i, case in enumerate(study.cases)}


def run_wbc_study(study: WbcStudySpec, out_dir: Path | None, figures: bool = True, progress=print) -> dict:
    """Run every case as one batch; write results to ``out_dir`` (if given)."""
    if out_dir is not None:
        check_run_dir(Path(out_dir), study.name)
    model, config, params, in_axes, ratios = build(study)
    from .euclidean_study import compile_and_run, table_files, trajectory_files, write_all
    from ..slaves.sam import plant, simulate

    mx, sites = plant.put(model)
    progress(f"study {study.name}: {len(study.cases)} cases x {config.steps} steps (SAM whole-body control, MJX)")
    (summary, records), timing = compile_and_run(simulate.batched_rollout(mx, sites, config, in_axes), params,
                                                 len(study.cases), config.steps, progress, mjx=True)
    rows = case_rows(study, summary, ratios)
    result = {"study": study.name, "kind": study.kind, "description": study.description, "cases": rows,
              "timing": timing, "versions": package_versions(("tdpa_jax", "jax", "jaxlib", "mujoco", "mujoco-mjx", "numpy"))}
    progress(f"compiled in {timing['compile_s']:.1f} s, ran in {timing['run_s']:.2f} s ({timing['instance_steps_per_s']:.3g} instance-steps/s)")
    progress(markdown_table(rows))
    if out_dir is None:
        return result
    files = {**table_files(result, rows), "table.md": markdown_table(rows).encode()}
    traj = {k: np.asarray(v) for k, v in records._asdict().items()}
    files.update(trajectory_files(study, rows, traj, figures_of_study if figures else None))
    write_all(out_dir, files, study)
    progress(f"wrote {len(files)} files to {out_dir}")
    return result

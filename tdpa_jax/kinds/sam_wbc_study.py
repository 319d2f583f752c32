"""Whole-body control studies of the SAM (``kind = "sam-wbc"``): thesis section 4.5, Tables 4.1-4.3.

A study is TOML like every other (defaults x cases x grid, see ``config``); each case is one
controller on one scripted tool-pose reference. All cases run as one vmapped batch (controller
structure and gains are arrays). Outputs: ``summary.json`` (Table 4.3 quantities per case plus
tracking extremes, thrust feasibility and torque-limit use), ``metrics.csv``, ``table.md`` (the
Table 4.3 layout), and per case a figure in the style of Figs. 4.4-4.15 (positions, RPY, torque
norms, base norm and manipulability, thrusts).

The plant (``sim.plant``): ``"mujoco"`` (default) steps MuJoCo physics on a plant model built from the
controller's MJCF (``slaves.sam.physics``: rotors as saturating unidirectional thrust actuators with an
optional lag, arm motors with their torque limits, the case's model error - payload, mass scale, centre-
of-mass offset, joint damping, friction, armature, ``suspension = "cables"`` -, contact); the
controller always computes from the nominal MJCF (``sim.model``, or ``sim.controller_model`` where it
differs). ``"controller-model"`` integrates the controller's own model (the thesis's free-flying runs:
exact decoupling, nothing saturates; fast, for comparisons, tests and tuning).

Checked before anything is compiled: ranges and shapes (naming the field), symmetric positive-
definite K_D (positive semi-definite K_Pb, K_Db), a rank-6 octarotor allocation, the model file, plant
fields that need the MuJoCo plant, and the explicit-damping stability bound dt * max eig(Lambda_x^-1 K_D)
< 2 at the initial pose.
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


class CableSpec(_Strict):
    """The cable suspension (``slaves.sam.physics.CableGeometry``: NOMINAL values and their reasoning)."""

    count: Annotated[int, Field(ge=3, le=8)] = 3  # cables from the hook, attached 360/count deg apart
    anchor_height: Pos = 2.0  # m above the platform origin, over the total centre of mass at q0
    attach_radius: Pos = 0.4  # m: attachment points on the platform, around its origin
    attach_height: float = 0.2  # m: the platform's top face
    stiffness: Pos = 5.0e4  # N/m per cable
    damping: NonNeg = 100.0  # N s/m per cable
    max_length: NonNeg = 0.0  # m: a length limit (a constraint); 0: none


class ContactSpec(_Strict):
    """MuJoCo soft contact of the tool sphere with the wall (the MuJoCo plant; its defaults)."""

    solref: Annotated[list[float], Field(min_length=2, max_length=2)] = [0.02, 1.0]  # time constant [s], damping ratio
    solimp: Annotated[list[float], Field(min_length=5, max_length=5)] = [0.9, 0.95, 0.001, 0.5, 2.0]  # MuJoCo impedance
    friction: NonNeg = 0.5  # sliding friction coefficient (condim 3)
    tool_radius: Pos = 0.03  # m: the contact sphere at the tool frame origin


class WbcSimSpec(_Strict):
    dt: Pos = 0.001  # s: the control and integration step
    duration: Pos = 10.0  # s
    record_every: Annotated[int, Field(ge=1)] = 10  # trajectory decimation for figures
    model: str | None = None  # MJCF path; default the packaged models/sam.xml (plant.DEFAULT_MODEL)
    octarotor: OctarotorSpec = OctarotorSpec()
    plant: Literal["mujoco", "controller-model"] = "mujoco"  # MuJoCo physics, or the controller's own model
    controller_model: str | None = None  # MJCF the controller uses; default: sim.model
    cables: CableSpec = CableSpec()  # the suspension of the cases with suspension = "cables"
    rotor_time_constant: NonNeg = 0.0  # s: first-order rotor lag; 0: none
    joint_friction: bool = False  # allocate the arm joints' friction rows (on when a case has joint_friction > 0)
    contact: ContactSpec = ContactSpec()
    # the MuJoCo plant's constraint solver (Newton): MuJoCo's line-search iteration cap; default the MJCF's
    ls_iterations: Annotated[int, Field(ge=1, le=1000)] | None = None
    # off the CPU, whole_body's Cholesky factorisations and triangular solves as cuSOLVER/cuBLAS calls, or unrolled
    # into column steps of elementwise work: the teleop step 1.14x on an H200, 1.07x on an H100, for 6-12 s more
    # compile, so for runs beyond ~5e8-1.5e9 instance-steps; float32 numbers change by rounding; a CPU uses LAPACK
    factorisations: Literal["library", "unrolled"] = "library"  # GPU: library calls or unrolled (long runs)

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
    mass_scale: Pos | list[Pos] = 1.0  # mass and inertia of every body, or of each (platform, links 1-7)
    # the plant's model error (the MuJoCo plant; the controller keeps the nominal model):
    payload_kg: Annotated[float, Field(ge=0.0, le=50.0)] = 0.0  # kg at the tool
    payload_com: list[float] = [0.0, 0.0, 0.0]  # m: its centre of mass, tool frame
    payload_inertia: list[NonNeg] = [0.0, 0.0, 0.0]  # kg m^2: principal, tool-frame axes
    com_offset: list[float] = [0.0, 0.0, 0.0]  # m: added to every body's centre of mass (body frames)
    joint_damping: NonNeg | None = None  # N m s/rad on the arm joints; default the model's
    joint_friction: NonNeg = 0.0  # N m: dry friction of the arm joints (MuJoCo frictionloss)
    armature_scale: Pos = 1.0  # the arm joints' armature against the model's
    suspension: Literal["free", "cables"] = "free"  # the thesis's free-flying model, or hanging by cables (sim.cables)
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


MUJOCO_ONLY = ("payload_kg", "payload_com", "payload_inertia", "com_offset", "joint_friction", "suspension")


def check_controller_model_case(case: WbcGainsSpec, prefix: str = ""):
    """StudyError where a case asks for a plant error that only the MuJoCo plant has."""
    nominal = WbcGainsSpec()
    for name in MUJOCO_ONLY:
        if getattr(case, name) != getattr(nominal, name):
            raise StudyError(f"field '{prefix}{name}': a plant error needs sim.plant = \"mujoco\" (the "
                             "controller-model plant is the controller's own model)")


def check_gains(case: WbcGainsSpec, sim: WbcSimSpec | None = None, prefix: str = ""):
    """Shapes and definiteness of the gains; the plant fields against the study's plant (``sim``)."""
    for name in ("payload_com", "payload_inertia", "com_offset"):
        if len(getattr(case, name)) != 3:
            raise StudyError(f"field '{prefix}{name}': needs 3 values, got {len(getattr(case, name))}")
    if isinstance(case.mass_scale, list) and len(case.mass_scale) != 8:
        raise StudyError(f"field '{prefix}mass_scale': one value, or 8 (platform, links 1-7); got {len(case.mass_scale)}")
    if sim is not None and sim.plant == "controller-model":
        check_controller_model_case(case, prefix)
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
            check_gains(case, sim)
            check_reference(case.reference)
        except StudyError as err:
            raise StudyError(f"case '{case.name}': {err}") from None
    check_plant_sim(sim)
    study = WbcStudySpec(name=raw["name"], description=raw.get("description", ""), sim=sim, cases=cases)
    damping_step_ratios(study, model_of(study))
    return study


def check_plant_sim(sim: WbcSimSpec):
    if sim.plant == "controller-model":
        if sim.rotor_time_constant > 0.0:
            raise StudyError("field 'sim.rotor_time_constant': the rotor lag needs sim.plant = \"mujoco\"")
        if sim.ls_iterations is not None:
            raise StudyError("field 'sim.ls_iterations': the constraint solver's setting needs sim.plant = \"mujoco\"")
    if not sim.contact.solref[0] >= 2 * sim.dt:
        raise StudyError(f"field 'sim.contact.solref': time constant {sim.contact.solref[0]} s must be >= 2 sim.dt "
                         f"= {2 * sim.dt} s (MuJoCo's soft contact is unstable below)")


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
    """The controller's MuJoCo model (``sim.controller_model``, else ``sim.model``, else the packaged SAM)."""
    from ..slaves.sam import plant

    field = "sim.controller_model" if study.sim.controller_model else "sim.model"
    try:
        return plant.load_model(study.sim.controller_model or study.sim.model or plant.DEFAULT_MODEL)
    except plant.ModelError as err:
        raise StudyError(f"field '{field}': {err}") from None


def plant_options(study, wall: bool = False):
    """The MuJoCo plant's structure of a study (``physics.PlantOptions``)."""
    from ..slaves.sam import physics, thrust

    sim = study.sim
    friction = sim.joint_friction or any(_gains(c).joint_friction > 0 for c in study.cases)
    cables = any(_gains(c).suspension == "cables" for c in study.cases)
    return physics.PlantOptions(
        octarotor=thrust.OctarotorGeometry(**sim.octarotor.model_dump()), rotor_time_constant=sim.rotor_time_constant,
        suspension="cables" if cables else "free", cables=physics.CableGeometry(**sim.cables.model_dump()), wall=wall,
        contact=physics.ContactOptions(tuple(sim.contact.solref), tuple(sim.contact.solimp), sim.contact.friction,
                                       sim.contact.tool_radius),
        joint_friction=friction, ls_iterations=sim.ls_iterations)


def _gains(case) -> WbcGainsSpec:
    """The whole-body controller and plant fields of a case (a sam-wbc case, or a sam-teleop case's ``slave``)."""
    return getattr(case, "slave", case)


def sam_models(study, wall: bool = False):
    """``physics.SamModels`` of a study: the controller's model, and the plant model unless the plant is
    the controller's model. The plant model has the cables when a case hangs by them (the free-flying
    cases get zero cable stiffness); their rest lengths are set at the first such case's q0."""
    from ..slaves.sam import physics, plant

    controller = model_of(study)
    unrolled = study.sim.factorisations == "unrolled"
    if study.sim.plant == "controller-model":
        return physics.SamModels(controller, unrolled_factorisations=unrolled)
    path = study.sim.model or plant.DEFAULT_MODEL
    hanging = [c for c in study.cases if _gains(c).suspension == "cables"] or study.cases
    q0 = initial_q(controller, _gains(hanging[0]))
    try:
        return physics.SamModels(controller, physics.build_model(path, plant_options(study, wall), q0, study.sim.dt),
                                 unrolled_factorisations=unrolled)
    except (plant.ModelError, ValueError) as err:
        raise StudyError(f"field '{'sim.cables' if 'cable' in str(err) else 'sim.model'}': {err}") from None


def plant_params(models, case: WbcGainsSpec, u_max: float, sim: WbcSimSpec | None = None, case_name: str = "",
                 prefix: str = ""):
    """(PlantParams of the controller-model plant, PhysicsParams of the MuJoCo plant) of one case
    (``prefix``: where the fields sit in the case, for error messages: "slave." in a sam-teleop case)."""
    from ..slaves.sam import physics, plant

    controller = models.controller
    nominal = plant.nominal_params(controller)
    scalar = np.ndim(case.mass_scale) == 0
    scale = np.full(controller.nbody, float(case.mass_scale)) if scalar else np.r_[1.0, case.mass_scale]
    damping, armature = nominal.damping.copy(), nominal.armature.copy()
    if case.joint_damping is not None:
        damping[physics.N_BASE:] = case.joint_damping
    armature[physics.N_BASE:] *= case.armature_scale
    own = plant.PlantParams(scale, damping, armature)
    if models.physics is None:  # a sweep's scenario is checked here: it skips check_gains
        check_controller_model_case(case, prefix)
        return own, physics.nominal_physics(controller, u_max)  # unused by this plant
    if sim is not None and case.joint_friction > 0 and not models.physics.dof_frictionloss.any():
        raise StudyError(f"case '{case_name}': field '{prefix}joint_friction': the plant has no friction rows; set "
                         "sim.joint_friction = true")
    model = models.physics
    p = physics.nominal_physics(model, u_max)
    # a scalar scales every body (the world has no mass, the payload's is set apart): one leaf in a sweep
    plant_scale = np.full(model.nbody, scale[1]) if scalar else np.r_[scale, np.ones(model.nbody - controller.nbody)]
    offset = np.zeros((model.nbody, 3))
    offset[1:controller.nbody] = case.com_offset
    friction = np.zeros(model.nv)
    friction[physics.N_BASE:] = case.joint_friction
    physics_params = p._replace(mass_scale=plant_scale, com_offset=offset, damping=damping, armature=armature,
                                frictionloss=friction, payload_mass=np.array(float(case.payload_kg)),
                                payload_com=np.array(case.payload_com, float),
                                payload_inertia=np.array(case.payload_inertia, float),
                                torque_limits=torque_limits(controller)[physics.N_BASE:])
    if case.suspension == "free":
        physics_params = physics_params._replace(cable_stiffness=np.zeros_like(p.cable_stiffness),
                                                 cable_damping=np.zeros_like(p.cable_damping))
    return nominal, physics_params  # the controller-model plant's parameters unused: nominal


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
    from ..slaves.sam import simulate
    from .scenario import pose_waypoints

    models = sam_models(study)
    model = models.controller
    thrust_pinv = np.linalg.pinv(allocation(study))
    limits = torque_limits(model)
    u_max = study.sim.octarotor.u_max

    def per_case(case: WbcCaseSpec):
        own, physics_params = plant_params(models, case, u_max, study.sim, case.name)
        return simulate.TrackingParams(
            gains=wbc_gains(case), reference=pose_waypoints(case.reference), plant=own, physics=physics_params,
            q0=initial_q(model, case), qd0=np.zeros(model.nv), thrust_pinv=thrust_pinv,
            u_max=u_max, torque_limits=limits)

    return per_case, models


def tracking_config(study: WbcStudySpec, record_every: int | None = None):
    from ..slaves.sam import simulate

    return simulate.TrackingConfig(steps=study.sim.steps, dt=study.sim.dt,
                                   record_every=study.sim.record_every if record_every is None else record_every)


def build(study: WbcStudySpec):
    """(models, config, params, in_axes, stability ratios): everything checked, nothing compiled."""
    from .scenario import stack_cases

    per_case, models = case_builder(study)
    ratios = damping_step_ratios(study, models.controller)
    params, in_axes = stack_cases([per_case(c) for c in study.cases])
    return models, tracking_config(study), params, in_axes, ratios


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
    from ..slaves.sam import plant

    return plant.torque_limits(model)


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
            "plant": study.sim.plant, "suspension": case.suspension, "payload_kg": case.payload_kg,
            "thrust_saturated_fraction": float(s["thrust_saturated_fraction"][i]),
            "torque_saturated_fraction": float(s["torque_saturated_fraction"][i]),
            "actuator_limit_excess": float(s["actuator_limit_excess"][i]),
            "damping_step_ratio": ratios[i],
            "finite": bool(s["finite"][i]),
        })
    return rows


# Table 4.3 as printed (values of order 1e-4 and below shown as 0 there)
THESIS_TABLE_4_3 = {
    1: dict(zip(TABLE_COLUMNS, [0.048, 0.001, 0.064, 0.004, 0.001, 0.001, 0.141, 9.109, 67.20, 67.75, 0.0])),
    2: dict(zip(TABLE_COLUMNS, [0.002, 0.0, 0.002, 0.001, 0.001, 0.0, 0.568, 9.430, 2.993, 0.0, 0.874])),
    3: dict(zip(TABLE_COLUMNS, [0.002, 0.0, 0.002, 0.001, 0.001, 0.0, 0.218, 9.635, 3.292, 2.546, 1.810])),
}


def controller_number(case) -> int | None:
    """Which of Table 4.2's controllers a case is by its structure: 1 no hierarchy (projector I, no tau_mu),
    2 decoupled without a secondary task, 3 decoupled with it; None otherwise."""
    if case.projection == "identity" and not case.tau_mu:
        return 1
    if case.projection == "nullspace" and case.tau_mu:
        return 2 if case.K_Pb == 0 and case.K_Db == 0 and case.K_m == 0 else 3
    return None


def thesis_comparison(study, rows: list[dict]) -> dict | None:
    """Table 4.3 against the thesis: the ratios it argues with (controller 1's torques over 3's, "more
    than 20 times"), the base-joint norms and the tau_mu order, ours beside the printed ones; None unless
    the study has one case of each controller."""
    by = {}
    for case, row in zip(study.cases, rows):
        n = controller_number(case)
        if n is not None and n not in by:
            by[n] = row
    if set(by) != {1, 2, 3}:
        return None
    ratio = lambda table, key: table[1][key] / table[3][key] if table[3][key] else None  # noqa: E731
    ours, thesis = by, THESIS_TABLE_4_3
    return {
        "tau_x_1_over_3": {"ours": ratio(ours, "tau_x"), "thesis": ratio(thesis, "tau_x")},
        "tau_n_1_over_3": {"ours": ratio(ours, "tau_n"), "thesis": ratio(thesis, "tau_n")},
        "q_1-6": {"ours": [ours[i]["q_1-6"] for i in (1, 2, 3)], "thesis": [thesis[i]["q_1-6"] for i in (1, 2, 3)]},
        "tau_mu_2_below_3": {"ours": ours[2]["tau_mu"] < ours[3]["tau_mu"], "thesis": thesis[2]["tau_mu"] < thesis[3]["tau_mu"]},
        "w_3_above_2": {"ours": ours[3]["w"] > ours[2]["w"], "thesis": thesis[3]["w"] > thesis[2]["w"]},
        "q_1-6_3_below_2": {"ours": ours[3]["q_1-6"] < ours[2]["q_1-6"], "thesis": thesis[3]["q_1-6"] < thesis[2]["q_1-6"]},
    }


def markdown_table(rows: list[dict], comparison: dict | None = None) -> str:
    """Table 4.3's layout: mean |errors| [m, rad], mean ||q_1-6||^2, mean w, mean torque norms; with
    ``comparison`` (``thesis_comparison``) the thesis's rows and the ratios it argues with."""
    head = "| case | " + " | ".join(TABLE_COLUMNS) + " | thrust feasible |\n"
    head += "|" + " --- |" * (len(TABLE_COLUMNS) + 2) + "\n"
    body = "".join("| " + r["name"] + " | " + " | ".join(f"{r[c]:.4g}" for c in TABLE_COLUMNS)
                   + f" | {100 * r['thrust_feasible_fraction']:.1f} % |\n" for r in rows)
    if comparison is None:
        return head + body
    body += "".join(f"| thesis no. {n} | " + " | ".join(f"{v:.4g}" for v in THESIS_TABLE_4_3[n].values()) + " | |\n"
                    for n in (1, 2, 3))
    fmt = lambda v: "n/a" if v is None else (("yes" if v else "no") if isinstance(v, bool) else f"{v:.3g}")  # noqa: E731
    lines = ["", "| against Table 4.3 | ours | thesis |", "| --- | --- | --- |"]
    for key, label in (("tau_x_1_over_3", "tau_x: no. 1 / no. 3"), ("tau_n_1_over_3", "tau_n: no. 1 / no. 3"),
                       ("tau_mu_2_below_3", "tau_mu of no. 2 below no. 3"), ("w_3_above_2", "w of no. 3 above no. 2"),
                       ("q_1-6_3_below_2", "q_1-6 of no. 3 below no. 2")):
        lines.append(f"| {label} | {fmt(comparison[key]['ours'])} | {fmt(comparison[key]['thesis'])} |")
    q = comparison["q_1-6"]
    lines.append(f"| q_1-6 (no. 1, 2, 3) | {', '.join(f'{v:.3g}' for v in q['ours'])} | {', '.join(f'{v:.3g}' for v in q['thesis'])} |")
    return head + body + "\n".join(lines) + "\n"


def figures_of_study(study: WbcStudySpec, rows: list[dict], traj: dict) -> dict:
    """One figure per case in the style of Figs. 4.4-4.15."""
    from ..io import plots

    return {f"case-{case.name}.png": plots.deferred(plots.wbc_case_figure, {k: v[i] for k, v in traj.items()}, f"{study.name}: {case.name}")
            for i, case in enumerate(study.cases)}


def run_wbc_study(study: WbcStudySpec, out_dir: Path | None, figures: bool = True, progress=print) -> dict:
    """Run every case as one batch; write results to ``out_dir`` (if given)."""
    if out_dir is not None:
        check_run_dir(Path(out_dir), study.name)
    models, config, params, in_axes, ratios = build(study)
    config = config._replace(record_envelope=True)  # figures draw each window's min and max
    from ..core.scanning import trajectory_arrays
    from .euclidean_study import compile_and_run, table_files, trajectory_files, write_all
    from ..io import trace_cache
    from ..slaves.sam import physics, simulate

    progress(f"study {study.name}: {len(study.cases)} cases x {config.steps} steps (SAM whole-body control, MJX, "
             f"plant {study.sim.plant})")
    (summary, records), timing = compile_and_run(
        simulate.batched_rollout(physics.put(models), config, in_axes), params, len(study.cases), config.steps, progress,
        mjx=True, trace_key=trace_cache.program_identity("slaves.sam.simulate.batched_rollout", config, in_axes,
                                                         models=trace_cache.models_identity(models)))
    rows = case_rows(study, summary, ratios)
    comparison = thesis_comparison(study, rows)
    result = {"study": study.name, "kind": study.kind, "description": study.description, "cases": rows,
              "table_4_3_against_thesis": comparison, "timing": timing, "versions": package_versions(("tdpa_jax", "jax", "jaxlib", "mujoco", "mujoco-mjx", "numpy"))}
    progress(f"compiled in {timing['compile_s']:.1f} s, ran in {timing['run_s']:.2f} s ({timing['instance_steps_per_s']:.3g} instance-steps/s)")
    progress(markdown_table(rows, comparison))
    if out_dir is None:
        return result
    files = {**table_files(result, rows), "table.md": markdown_table(rows, comparison).encode()}
    traj = trajectory_arrays(records)
    files.update(trajectory_files(study, rows, traj, figures_of_study if figures else None, int(figures)))
    write_all(out_dir, files, study)
    progress(f"wrote {len(files)} files to {out_dir}")
    return result

"""SAM teleoperation studies (``kind = "sam-teleop"``): thesis chapter 5 (ch5-sam-teleop) and delay/loss
grids (sam-delay-sweep), the cases in vmapped batches of ``se3_teleop`` with ``sam.teleop.SamSlave``.

A case has every field of ``se3_study.SE3CaseSpec`` (delay, channel, compensator, PO-PC construction,
master, filter, operator, wall) plus the whole-body controller ``slave`` (the gains of ch4-wbc, whose
k_v, k_w, K_D are also the slave's Cartesian PD). Outputs and checks: see ``se3_study``; in addition,
before compiling: the model, the allocation, and dt max eig(Lambda_x^-1 K_D) < 2 at the initial pose.
"""
from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np

from . import se3_study
from ..io.config import StudyError, _Strict, symmetric_gain
from . import sam_wbc_study
from .sam_wbc_study import WbcGainsSpec, WbcSimSpec


class TeleopCaseSpec(se3_study.SE3CaseSpec):
    slave: WbcGainsSpec = WbcGainsSpec()


class TeleopSimSpec(WbcSimSpec):
    max_delay_ms: float | None = None  # channel buffer (one way); default: the largest delay a case can draw


class TeleopStudySpec(_Strict):
    name: str
    description: str = ""
    kind: Literal["sam-teleop"] = "sam-teleop"
    sim: TeleopSimSpec = TeleopSimSpec()
    cases: list[TeleopCaseSpec]


def parse_teleop_study(raw: dict, file_names: bool = True) -> TeleopStudySpec:
    def check_slave(case, sim):
        sam_wbc_study.check_gains(case.slave, sim, "slave.")
        se3_study.check_explicit_bounds(case, symmetric_gain("slave.K_D", case.slave.K_D, True), sim.dt)

    cases, sim = se3_study.parse_cases(raw, TeleopCaseSpec, TeleopSimSpec, check_slave, file_names)
    sam_wbc_study.check_plant_sim(sim)
    return TeleopStudySpec(name=raw["name"], description=raw.get("description", ""), sim=sim, cases=cases)


def case_builder(study: TeleopStudySpec):
    """(per_case(i, case, forward, backward) -> SE3TeleopParams, models). The model-dependent parts of a
    case (initial pose and its tool position, the damping bound, which call MuJoCo's C API) are computed
    once per distinct (q0, K_D): a sweep chunk of 10^4 scenarios usually has one.

    With the MuJoCo plant a wall (``wall.stiffness`` > 0 in any case) is a MuJoCo contact plane
    (``sim.contact``), so the loop's own plane spring is switched off (its stiffness 0)."""
    from ..slaves.sam import plant, teleop

    mujoco_wall = study.sim.plant == "mujoco" and any(c.wall.stiffness > 0 for c in study.cases)
    models = sam_wbc_study.sam_models(study, wall=mujoco_wall)
    model = models.controller
    B_pinv = np.linalg.pinv(sam_wbc_study.allocation(study))
    limits = sam_wbc_study.torque_limits(model)
    u_max = study.sim.octarotor.u_max
    at_q0 = {}

    def model_parts(case):
        key = (repr(case.slave.q0), repr(case.slave.K_D))
        if key not in at_q0:
            q0 = sam_wbc_study.initial_q(model, case.slave)
            K_D = symmetric_gain("slave.K_D", case.slave.K_D, True)
            ratio = sam_wbc_study.damping_step_ratio(model, q0, K_D, study.sim.dt)
            if ratio >= 2.0:
                raise StudyError(f"case '{case.name}': field 'slave.K_D': dt * max eig(Lambda_x^-1 K_D) = {ratio:.3g} >= 2 at q0")
            at_q0[key] = (q0, K_D, plant.c_api_tool_pose(model, q0)[1])
        return at_q0[key]

    def per_case(i, case, forward, backward):
        q0, K_D, tool_position = model_parts(case)
        own, physics_params = sam_wbc_study.plant_params(models, case.slave, u_max, study.sim, case.name, "slave.")
        if mujoco_wall:  # a case without a wall gets the plane 100 m behind its tool
            normal = np.asarray(case.wall.normal, float)
            offset = np.asarray(case.wall.point, float) if case.wall.stiffness > 0 else -100.0 * normal
            physics_params = physics_params._replace(wall_point=tool_position + offset, wall_normal=normal)
        slave = teleop.SamSlaveParams(wbc=sam_wbc_study.wbc_gains(case.slave), plant=own, physics=physics_params,
                                      q0=q0, thrust_pinv=B_pinv, u_max=u_max, torque_limits=limits)
        pd = se3_study.slave_pd(case.slave.k_v, case.slave.k_w, K_D, case)
        params = se3_study.case_params(case, pd, slave, forward, backward, tool_position)
        if study.sim.plant == "mujoco":  # MuJoCo's contact is the environment
            params = params._replace(wall=params.wall._replace(stiffness=np.zeros_like(np.asarray(params.wall.stiffness))))
        return params

    return per_case, models


def build(study: TeleopStudySpec):
    """({(pc, filter): (indices, params, in_axes, config)}, model): every check done, nothing compiled."""
    per_case, model = case_builder(study)
    return se3_study.groups(study, per_case), model


def make_slave(models):
    """The SAM slave of ``se3_teleop`` on ``models`` (``physics.SamModels``, put on the device once)."""
    from ..slaves.sam import physics, teleop

    return teleop.make_slave(physics.put(models))


def build_with_slave(study: TeleopStudySpec):
    """``se3_study.Built``: the groups as ``build``, the SAM slave on the study's models (their digests
    name what the slave closes over)."""
    from ..io.trace_cache import models_identity

    batches, models = build(study)
    return se3_study.Built(batches, make_slave(models), "SAM teleoperation on SE(3), MJX", models_identity(models))


def run_teleop_study(study: TeleopStudySpec, out_dir: Path | None, figures: bool = True, progress=print, return_arrays=False):
    """Run every case (one batch per PO-PC construction); write results to ``out_dir`` (if given)."""
    return se3_study.run(study, out_dir, build_with_slave, True, figures, progress, return_arrays)

"""The SAM teleoperation kind (``kind = "sam-teleop"``): the SAM under its whole-body controller as the
slave of the SE(3) P-F loop, chapter 5 (ch5-sam-teleop). Spec and runner: ``sam_teleop_study``."""
from __future__ import annotations

from . import sam_teleop_study
from . import se3_common, se3_study
from .base import SAM_CPU_LAPACK_CALL, StudyKind, SweepReport

REPORT = SweepReport(
    quantiles=se3_common.REPORT.quantiles + ("slave_feasible_fraction",),
    worst=se3_common.REPORT.worst + (("slave_feasible_fraction", True),),
    maps={**se3_common.REPORT.maps,
          "thrust_feasibility_map.png": (("slave_feasible_fraction", "thrust-feasible fraction of the steps"),)},
    # a scenario is thrust-feasible when the allocation's thrusts were inside [0, u_max] at every step
    fractions={"fraction_thrust_feasible": lambda df: float((df["slave_feasible_fraction"] >= 1.0).mean())},
)


# the whole-body controller's Cartesian stiffness is also the slave PD's (sam_teleop_study.case_builder)
SLAVE_LEAF_FIELDS = {
    "slave.k_v": (("slave_pd", "k_v"), ("slave", "wbc", "k_v")),
    "slave.k_w": (("slave_pd", "k_w"), ("slave", "wbc", "k_w")),
    "slave.K_m": ("slave", "wbc", "K_m"), "slave.K_d10": ("slave", "wbc", "K_d10"),
}
# the MuJoCo plant's wall is a contact plane (sam_teleop_study.case_builder): converted case by case
PER_CASE_FIELDS = ("wall.stiffness", "wall.damping")


def slave_leaf_fields(study) -> dict:
    """A scalar mass scale lands in the plant's bodies: the MuJoCo plant's (the controller keeps its
    model), or the controller's own model on the controller-model plant (sam_wbc_study.plant_params)."""
    plant = "physics" if study.sim.plant == "mujoco" else "plant"
    return {**SLAVE_LEAF_FIELDS, "slave.mass_scale": ("slave", plant, "mass_scale")}


def _run(study, out_dir, figures=True, progress=print):
    return sam_teleop_study.run_teleop_study(study, out_dir, figures=figures, progress=progress)


KIND = StudyKind(
    name="sam-teleop",
    summary="SE(3) teleoperation of the SAM (MJX) under its whole-body controller (chapter 5)",
    parse=sam_teleop_study.parse_teleop_study, run=_run, case_model=sam_teleop_study.TeleopCaseSpec,
    sim_model=sam_teleop_study.TeleopSimSpec, mjx=True, cpu_lapack_call=SAM_CPU_LAPACK_CALL, figures=se3_study.figures_of_study,
    sweep=se3_common.sweep_support(sam_teleop_study.case_builder, sam_teleop_study.make_slave, slave_leaf_fields, report=REPORT,
                                  per_case_fields=PER_CASE_FIELDS),
    tune=se3_common.tune_support({**se3_common.LEAF_FIELDS, **SLAVE_LEAF_FIELDS},
                                 ("slave.k_v", "slave.k_w", "slave.K_m", "slave.K_d10")),
)

"""The 6-DoF Cartesian device kind (``kind = "cartesian-teleop"``): two Cartesian devices in the SE(3)
P-F loop, section 3.6.3 (ch3-6dof-hug). Spec and runner: ``device_study``."""
from __future__ import annotations

from . import device_study
from .se3_study import SE3SimSpec
from . import se3_common
from .base import StudyKind


def _run(study, out_dir, figures=True, progress=print):
    return device_study.run_device_study(study, out_dir, figures=figures, progress=progress)


def _make_slave(model):
    from ..loops.se3_teleop import make_device_slave

    return make_device_slave


SLAVE_LEAF_FIELDS = {"slave.k_v": ("slave_pd", "k_v"), "slave.k_w": ("slave_pd", "k_w")}  # the slave's PD (4.16)

KIND = StudyKind(
    name="cartesian-teleop",
    summary="SE(3) teleoperation of a Cartesian device: LWR-like master and slave, plane wall (section 3.6.3)",
    parse=device_study.parse_device_study, run=_run, case_model=device_study.DeviceCaseSpec, sim_model=SE3SimSpec,
    figures=device_study.figures_of_study,
    # the device slave has no actuator check: its thrust-feasibility column would always read 1
    sweep=se3_common.sweep_support(lambda study: (device_study.case_params, None), _make_slave, SLAVE_LEAF_FIELDS,
                                   metrics=tuple(m for m in se3_common.SUMMARY_METRICS if m != "slave_feasible_fraction")),
    tune=se3_common.tune_support({**se3_common.LEAF_FIELDS, **SLAVE_LEAF_FIELDS}, ("slave.k_v", "slave.k_w")),
)

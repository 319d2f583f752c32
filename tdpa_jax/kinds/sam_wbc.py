"""The SAM whole-body control kind (``kind = "sam-wbc"``): the controllers of section 4.5 on a scripted
tool-pose reference (ch4-wbc, Table 4.3). Spec and runner: ``sam_wbc_study``. No sweeps yet: the kind has
no channel and no passivity verdicts (its own issue)."""
from __future__ import annotations

from . import sam_wbc_study
from .base import StudyKind


def _parse(raw: dict, file_names: bool = True):
    return sam_wbc_study.parse_wbc_study(raw)


def _run(study, out_dir, figures=True, progress=print):
    return sam_wbc_study.run_wbc_study(study, out_dir, figures=figures, progress=progress)


KIND = StudyKind(
    name="sam-wbc",
    summary="whole-body control of the SAM (MJX) on a scripted tool-pose reference (section 4.5)",
    parse=_parse, run=_run, case_model=sam_wbc_study.WbcCaseSpec, sim_model=sam_wbc_study.WbcSimSpec, mjx=True,
)

"""Cartesian device teleoperation studies (``kind = "cartesian-teleop"``): two 6-DoF Cartesian devices in
the SE(3) P-F loop (``se3_teleop`` with ``DeviceSlave``), the simulated counterpart of the DLR
Bimanual Haptic Device experiment of section 3.6.3 (ch3-6dof-hug).

The slave is a device of the master's kind (constant NOMINAL LWR-like Cartesian inertia and damping,
``cartesian``) under a Cartesian PD (4.16) toward the reference g_D, touching a plane spring-damper
wall. A case has every field of ``se3_study.SE3CaseSpec`` plus ``slave``. Outputs: those of
``se3_study`` plus ``comparison.md`` (drift, peak forces, dissipated energy and master-PC activity of
every case side by side: coupled vs concatenated, with vs without compensator and filter) and
``master_spectrum.png`` (amplitude spectrum of the master force per case).
"""
from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np

from . import se3_study
from ..io.config import Gain, Pos, StudyError, _Strict, symmetric_gain
from .se3_study import SE3CaseSpec, SE3SimSpec, Six, Three


class DeviceSlaveSpec(_Strict):
    """The slave device and its Cartesian PD (4.16); damping ratios ~0.7 for the default inertia."""

    inertia: Six = [1.0, 1.0, 1.0, 10.0, 10.0, 10.0]  # [kg m^2] x3, [kg] x3 (NOMINAL, LWR-like)
    damping: Six = [1.0, 1.0, 1.0, 10.0, 10.0, 10.0]
    force_limit: Pos | None = None  # [N] the actuators' peak |force| (None: unlimited); the PD's command is scaled back
    torque_limit: Pos | None = None  # [N m] the actuators' peak |torque| (None: unlimited)
    k_v: Pos = 1000.0  # [N/m]
    k_w: Pos = 50.0  # [N m/rad]
    K_D: Gain = [10.0, 10.0, 10.0, 150.0, 150.0, 150.0]  # on [omega; v]
    position: Three = [0.6, 0.0, 0.4]  # initial tool position [m]; the tool starts aligned with the world


class DeviceCaseSpec(SE3CaseSpec):
    slave: DeviceSlaveSpec = DeviceSlaveSpec()


class DeviceStudySpec(_Strict):
    name: str
    description: str = ""
    kind: Literal["cartesian-teleop"] = "cartesian-teleop"
    sim: SE3SimSpec = SE3SimSpec()
    cases: list[DeviceCaseSpec]


def _check_slave(case: DeviceCaseSpec, sim: SE3SimSpec):
    s = case.slave
    if min(s.inertia) <= 0 or min(s.damping) < 0:
        raise StudyError("field 'slave.inertia' must be > 0 and 'slave.damping' >= 0 on every axis")
    K_D = symmetric_gain("slave.K_D", s.K_D, True)
    ratio = se3_study.explicit_damping_ratio(s.inertia, K_D, sim.dt)
    if ratio >= 1.0:
        raise StudyError(f"field 'slave.K_D': dt * max eig(Lambda^-1 K_D) = {ratio:.3g}, must be < 1 for the explicit PD")
    se3_study.check_explicit_bounds(case, K_D, sim.dt)


def parse_device_study(raw: dict, file_names: bool = True) -> DeviceStudySpec:
    cases, sim = se3_study.parse_cases(raw, DeviceCaseSpec, SE3SimSpec, _check_slave, file_names)
    return DeviceStudySpec(name=raw["name"], description=raw.get("description", ""), sim=sim, cases=cases)


def case_params(i, case: DeviceCaseSpec, forward, backward):
    """The SE3TeleopParams of one case (its channel given)."""
    from ..core import lie
    from ..loops import se3_teleop

    s = case.slave
    position = np.asarray(s.position, float)
    slave = se3_teleop.DeviceSlaveParams(se3_study.device_params(s), lie.SE3(np.eye(3), position))
    pd = se3_study.slave_pd(s.k_v, s.k_w, symmetric_gain("slave.K_D", s.K_D, True), case)
    return se3_study.case_params(case, pd, slave, forward, backward, position)


def build(study: DeviceStudySpec):
    """{(pc, filter): (indices, params, in_axes, config)}: every check done, nothing compiled."""
    return se3_study.groups(study, case_params)


def comparison_table(rows: list[dict]) -> str:
    """Markdown: the constructions and options side by side."""
    head = ["case", "pc", "comp.", "filter", "p_E final [mm]", "phi_E final [mrad]", "p_E max [mm]", "F_s peak [N]",
            "F_m peak [N]", "T_m peak [N m]", "E_PC^M [J]", "E_PC^S [J]", "PC^M on/s", "rms dF_m/dt [N/s]", "passive"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r["name"], r["pc"], r["compensator"], "on" if r["master_filter"] else "off",
                 f"{1e3 * r['pos_drift_final']:.2f}", f"{1e3 * r['rot_drift_final']:.2f}", f"{1e3 * r['pos_drift_max']:.1f}",
                 f"{r['peak_force_slave']:.1f}", f"{r['peak_force_master']:.1f}", f"{r['peak_torque_master']:.2f}",
                 f"{r['energy_pc_master']:.3g}", f"{r['energy_pc_slave']:.3g}", f"{r['pc_onset_rate_master']:.2f}",
                 f"{r['master_wrench_rate_rms']:.3g}", "yes" if r["passive"] else "NO"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n" + feedforward_note(rows)


def feedforward_note(rows: list[dict]) -> str:
    """Section 3.6.3's master oscillation explained from the measured onset rates: the cases that differ
    only in the slave PD's twist feedforward c (0: the default, 1: the thesis's (4.16))."""
    def key(r):
        return (r["pc"], r["compensator"], r["master_filter"], r["rtt_ms"])

    pairs = [(a, b) for a in rows for b in rows if key(a) == key(b)
             and a.get("twist_feedforward") == 0.0 and b.get("twist_feedforward") == 1.0]
    if not pairs:
        return ""
    lines = ["", "## The master's high-frequency oscillation (section 3.6.3)", ""]
    for default, thesis in pairs:
        lines.append(
            f"- `{thesis['name']}` (the thesis's (4.16): the damper on the tool twist minus the one-step-late desired "
            f"twist) against `{default['name']}` (damping on the tool twist alone): the master PC switches on "
            f"{thesis['pc_onset_rate_master']:.3g} times a second against {default['pc_onset_rate_master']:.3g}, the rms rate "
            f"of the master force is {thesis['master_wrench_rate_rms']:.3g} against {default['master_wrench_rate_rms']:.3g} N/s, "
            f"and the slave termination is {'active' if thesis['slave_termination_active'] else 'passive'} against "
            f"{'active' if default['slave_termination_active'] else 'passive'}.")
    lines += ["", "With the desired twist in the damper, the admittance PC's corrections of V_sd reach the slave's "
              "wrench one step later, the slave port returns energy the PC just removed, and the master PC has to "
              "dissipate it in bursts: the oscillation the thesis reports in Figs. 3.26/3.27 and attributes to the "
              "master PC. Damping the tool twist alone keeps the slave port passive and the master quiet; the "
              "passive master filter (`master_filter`) is the thesis's own remedy.", ""]
    return "\n".join(lines)


def master_spectra(traj: dict) -> tuple[np.ndarray, np.ndarray]:
    """(frequencies [Hz], power spectral densities (cases, f) [N^2/Hz]) of |force part of F_m| at the
    recording rate: Welch's estimate (Hann segments of up to 256 samples, half overlapping), whose
    averaging shows the PC's high-frequency chatter as a band, not as a raw periodogram's noise."""
    from scipy.signal import welch

    t = traj["t"][0]
    force = np.linalg.norm(traj["wrench_master"][..., 3:], axis=-1)
    return welch(force, fs=1.0 / float(t[1] - t[0]), nperseg=min(256, force.shape[-1]), detrend="constant", axis=-1)


def _extra_files(study, rows) -> dict[str, bytes]:
    return {"comparison.md": comparison_table(rows).encode()}


def figures_of_study(study, rows: list[dict], traj: dict) -> dict:
    """The SE(3) loop's figures and the master force's spectrum (the high-frequency oscillation of 3.6.3)."""
    from ..io import plots

    freqs, spectra = master_spectra(traj)
    return {**se3_study.figures_of_study(study, rows, traj),
            "master_spectrum.png": plots.spectrum_figure(freqs, spectra, [c.name for c in study.cases],
                                                         "master force |F_m|: power spectral density (Welch)",
                                                         "PSD [N$^2$/Hz]")}


def build_with_slave(study: DeviceStudySpec):
    """``se3_study.Built``: the groups as ``build``, the device slave (a module function: nothing closed over)."""
    from ..loops.se3_teleop import make_device_slave

    return se3_study.Built(build(study), make_device_slave, "two Cartesian devices on SE(3)")


def run_device_study(study: DeviceStudySpec, out_dir: Path | None, figures: bool = True, progress=print, return_arrays=False):
    """Run every case (one batch per PO-PC construction and filter setting); write results to ``out_dir``."""
    return se3_study.run(study, out_dir, build_with_slave, False, figures, progress, return_arrays,
                         extra_files=_extra_files, figures_of=figures_of_study)

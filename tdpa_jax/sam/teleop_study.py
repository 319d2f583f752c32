"""SAM teleoperation studies (``kind = "sam-teleop"``): thesis chapter 5 (ch5-sam-teleop) and delay/loss
grids (sam-delay-sweep), every case in one vmapped batch of ``sam.teleop``.

A case: ``rtt_ms``, ``compensator`` ("none" or "se3" with ``k_R``, ``K_T`` in (0, 2), (3.49)),
``loss`` (both directions; or the full ``channel`` tables of teleop studies), the 6-DoF ``master``
(Cartesian inertia and damping), the ``operator`` (SE(3) impedance and pose reference, offsets from
the start), a plane ``wall`` for the slave tool (``point`` relative to the initial tool position),
and the whole-body controller ``slave`` (the gains of ch4-wbc).

Outputs: ``summary.json`` (per case: name, rtt_ms, loss, compensator, pos/rot drift final and max,
peak force and torque on master and slave (tool frame), min_passivity_margin, passive,
thrust_feasible_fraction, PC activity, finite), ``metrics.csv``, one ``case-<name>.png`` per case
in the style of Figs. 5.1-5.10, and ``delay.png`` (final drift and peak force against RTT) when
the cases span several delays.

Checked before compiling: ranges, (3.49), positive-definite inertias/gains, the model, the
allocation, and two explicit-loop bounds at the initial pose: dt max eig(Lambda_x^-1 K_D) < 2 on
the slave, and dt max eig(Lambda_m^-1 (D_m + K_D,operator + K_D,slave)) < 1 on the master, which
feels the slave's damping through F_s (a 0.2 kg m^2 master, ratio 1.5, diverged at zero delay).
"""
from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import Field

from .. import config
from ..config import ChannelsSpec, StudyError, check_out_dir, expand_cases
from ..storage import package_versions
from . import study as wbc_study
from ..config import NonNeg, Pos, Prob, _Strict
from .study import Gain, ReferenceSpec, WbcGainsSpec, WbcSimSpec, _symmetric

Six = Annotated[list[float], Field(min_length=6, max_length=6)]
Three = Annotated[list[float], Field(min_length=3, max_length=3)]


class MasterSpec(_Strict):
    """A simplified LWR-like haptic master: constant Cartesian inertia and damping on [omega; v] (NOMINAL)."""

    inertia: Six = [1.0, 1.0, 1.0, 10.0, 10.0, 10.0]  # [kg m^2] x3, [kg] x3
    damping: Six = [1.0, 1.0, 1.0, 10.0, 10.0, 10.0]


class PoseOperatorSpec(_Strict):
    k_v: Pos = 300.0
    k_w: Pos = 10.0
    K_D: Gain = [1.0, 1.0, 1.0, 30.0, 30.0, 30.0]
    reference: ReferenceSpec = ReferenceSpec(
        times=[0.0, 0.5, 2.5, 3.5, 5.5],
        translations=[[0, 0, 0], [0, 0, 0], [0.3, 0.1, -0.2], [0.3, 0.1, -0.2], [0, 0, 0]],
        rotations=[[0, 0, 0], [0, 0, 0], [0, 0.3, 0.3], [0, 0.3, 0.3], [0, 0, 0]])


class PlaneWallSpec(_Strict):
    point: Three = [0.0, 0.0, -0.1]  # relative to the initial tool position [m]
    normal: Three = [0.0, 0.0, 1.0]
    stiffness: NonNeg = 0.0  # 0: no wall
    damping: NonNeg = 0.0


class TeleopCaseSpec(_Strict):
    name: str = ""
    rtt_ms: NonNeg = 700.0
    compensator: Literal["none", "se3"] = "se3"
    k_R: float = 0.02
    K_T: float | list[float] | list[list[float]] = 0.02
    twist_feedforward: Prob = 0.0  # c: the slave PD damps V_tool - c V_sd; c > 0 makes the slave port active (sam.teleop)
    loss: Prob | None = None  # both directions (overrides channel.*.loss)
    seed: Annotated[int, Field(ge=0)] = 0
    channel: ChannelsSpec = ChannelsSpec()
    master: MasterSpec = MasterSpec()
    operator: PoseOperatorSpec = PoseOperatorSpec()
    wall: PlaneWallSpec = PlaneWallSpec()
    slave: WbcGainsSpec = WbcGainsSpec()


class TeleopSimSpec(WbcSimSpec):
    max_delay_ms: NonNeg | None = None  # channel buffer (one way); default: the largest delay a case can draw


class TeleopStudySpec(_Strict):
    name: str
    description: str = ""
    kind: Literal["sam-teleop"] = "sam-teleop"
    sim: TeleopSimSpec = TeleopSimSpec()
    cases: list[TeleopCaseSpec]


def _check_case(case: TeleopCaseSpec):
    if case.compensator == "se3":
        config.rotational_gain(case.k_R)
        try:
            config.gain_matrix(case.K_T, 3)
        except StudyError as err:
            raise StudyError(str(err).replace("'K'", "'K_T'")) from None
    if min(case.master.inertia) <= 0 or min(case.master.damping) < 0:
        raise StudyError("field 'master.inertia' must be > 0 and 'master.damping' >= 0 on every axis")
    _symmetric("operator.K_D", case.operator.K_D, definite=False)
    wbc_study.check_reference(case.operator.reference, "operator.reference")
    wbc_study.check_gains(case.slave)
    if not np.isclose(np.linalg.norm(case.wall.normal), 1.0, atol=1e-6):
        raise StudyError("field 'wall.normal' must be a unit vector")


def parse_teleop_study(raw: dict) -> TeleopStudySpec:
    cases, sim = expand_cases(raw, TeleopCaseSpec, TeleopSimSpec)
    for case in cases:
        try:
            _check_case(case)
        except StudyError as err:
            raise StudyError(f"case '{case.name}': {err}") from None
    study = TeleopStudySpec(name=raw["name"], description=raw.get("description", ""), sim=sim, cases=cases)
    if sim.max_delay_ms is not None:
        for case in cases:
            d = max(config._max_delay_ms(case, "forward"), config._max_delay_ms(case, "backward"))
            if d > sim.max_delay_ms + 1e-9:
                raise StudyError(f"case '{case.name}': a one-way delay of up to {d} ms exceeds 'sim.max_delay_ms' = {sim.max_delay_ms}")
    return study


def _max_delay_steps(study: TeleopStudySpec) -> int:
    ms = study.sim.max_delay_ms
    if ms is None:
        ms = max(max(config._max_delay_ms(c, "forward"), config._max_delay_ms(c, "backward")) for c in study.cases)
    return max(1, int(round(ms * 1e-3 / study.sim.dt)))


def _channels(study: TeleopStudySpec):
    """(forward, backward) ChannelParams with a leading case axis, through the teleop studies' conversion."""
    from .. import scenario

    specs = []
    for case in study.cases:
        ch = case.channel.model_dump()
        if case.loss is not None:
            ch["forward"]["loss"] = ch["backward"]["loss"] = case.loss
        specs.append(config.CaseSpec(rtt_ms=case.rtt_ms, seed=case.seed, channel=ch))
    cols = scenario.case_columns(specs, 1)
    keys = scenario.channel_keys(cols["seed"])
    return (scenario.channel_params(cols, "forward", keys[0], study.sim),
            scenario.channel_params(cols, "backward", keys[1], study.sim))


def build(study: TeleopStudySpec):
    """(model, config, params, in_axes): every check done, nothing compiled."""
    import jax

    from . import plant, teleop
    from .. import cartesian

    model = wbc_study.model_of(study)
    B_pinv = np.linalg.pinv(wbc_study.allocation(study))
    forward, backward = _channels(study)
    cases = []
    for i, case in enumerate(study.cases):
        q0 = wbc_study.initial_q(model, case.slave)
        K_D = _symmetric("slave.K_D", case.slave.K_D, True)
        ratio = wbc_study.damping_step_ratio(model, q0, K_D, study.sim.dt)
        if ratio >= 2.0:
            raise StudyError(f"case '{case.name}': field 'slave.K_D': dt * max eig(Lambda_x^-1 K_D) = {ratio:.3g} >= 2 at q0")
        inertia, damping = np.diag(case.master.inertia), np.diag(case.master.damping)
        K_op = _symmetric("operator.K_D", case.operator.K_D, False)
        master_ratio = float(study.sim.dt * np.max(np.linalg.eigvals(np.linalg.solve(inertia, damping + K_op + K_D)).real))
        if master_ratio >= 1.0:
            raise StudyError(f"case '{case.name}': field 'master.inertia': dt * max eig(Lambda_m^-1 (D_m + K_D,op + K_D,slave)) "
                             f"= {master_ratio:.3g}, must be < 1 for the explicit master loop; raise the inertia or lower the dampings")
        tool = plant.c_api_tool_pose(model, q0)[1]
        se3 = case.compensator == "se3"
        cases.append(teleop.SamTeleopParams(
            master=cartesian.CartesianDeviceParams(inertia, damping),
            operator=cartesian.PoseOperatorParams(case.operator.k_v, case.operator.k_w, K_op, wbc_study.waypoints(case.operator.reference)),
            wbc=wbc_study.wbc_gains(case.slave), plant=plant.nominal_params(model)._replace(
                mass_scale=np.full(model.nbody, case.slave.mass_scale)),
            q0=q0, k_rot=case.k_R if se3 else 0.0,
            K_trans=config.gain_matrix(case.K_T, 3) if se3 else np.zeros((3, 3)), twist_feedforward=case.twist_feedforward,
            wall=cartesian.PlaneWallParams(tool + np.asarray(case.wall.point), np.asarray(case.wall.normal, float),
                                           case.wall.stiffness, case.wall.damping),
            forward=jax.tree.map(lambda x: x[i], forward), backward=jax.tree.map(lambda x: x[i], backward),
            thrust_pinv=B_pinv, u_max=study.sim.octarotor.u_max))
    params, in_axes = wbc_study.stack_cases(cases)
    cfg = teleop.SamTeleopConfig(steps=study.sim.steps, dt=study.sim.dt, max_delay_steps=_max_delay_steps(study),
                                 record_every=study.sim.record_every)
    return model, cfg, params, in_axes


SUMMARY_KEYS = ["pos_drift_final", "rot_drift_final", "pos_drift_max", "rot_drift_max", "peak_force_master",
                "peak_torque_master", "peak_force_slave", "peak_torque_slave", "min_passivity_margin",
                "thrust_feasible_fraction", "pc_fraction_master", "pc_fraction_slave", "energy_throughput"]


def case_rows(study: TeleopStudySpec, summary) -> list[dict]:
    from ..teleop import passivity_tolerance

    s = {k: np.asarray(v) for k, v in summary._asdict().items()}
    tol = np.asarray(passivity_tolerance(summary.energy_throughput, summary.min_passivity_margin.dtype))
    rows = []
    for i, case in enumerate(study.cases):
        row = {"name": case.name, "rtt_ms": case.rtt_ms, "loss": case.loss if case.loss is not None else case.channel.forward.loss,
               "compensator": case.compensator}
        row.update({k: float(s[k][i]) for k in SUMMARY_KEYS})
        row["passive"] = bool(s["min_passivity_margin"][i] >= -tol[i])
        row["finite"] = bool(s["finite"][i])
        rows.append(row)
    return rows


def run_teleop_study(study: TeleopStudySpec, out_dir: Path | None, figures: bool = True, progress=print, return_arrays=False):
    """Run every case as one batch; write results to ``out_dir`` (if given)."""
    if out_dir is not None:
        check_out_dir(Path(out_dir))
    model, cfg, params, in_axes = build(study)
    import jax

    from ..study import compile_and_run, table_files, write_all
    from . import plant, teleop

    mx, sites = plant.put(model)
    progress(f"study {study.name}: {len(study.cases)} cases x {cfg.steps} steps (SAM teleoperation on SE(3), MJX)")
    (summary, records), timing = compile_and_run(teleop.batched_rollout(mx, sites, cfg, in_axes), params, len(study.cases), cfg.steps)
    rows = case_rows(study, summary)
    result = {"study": study.name, "kind": study.kind, "description": study.description, "cases": rows, "timing": timing,
              "versions": package_versions(("tdpa_jax", "jax", "jaxlib", "mujoco", "mujoco-mjx", "numpy"))}
    progress(f"compiled in {timing['compile_s']:.1f} s, ran in {timing['run_s']:.2f} s; "
             f"{sum(r['passive'] for r in rows)}/{len(rows)} cases passive")
    if out_dir is not None:
        files = table_files(result, rows)
        if figures:
            from .. import plots

            traj = {k: np.asarray(v) for k, v in records._asdict().items() if k not in ("drift_prev", "drift_now")}
            for i, case in enumerate(study.cases):
                files[f"case-{case.name}.png"] = plots.se3_teleop_figure({k: v[i] for k, v in traj.items()}, f"{study.name}: {case.name}")
            if len({r["rtt_ms"] for r in rows}) > 2:
                files["delay.png"] = plots.delay_figure(rows)
        write_all(out_dir, files)
        progress(f"wrote {len(files)} files to {out_dir}")
    if return_arrays:
        return result, jax.tree.map(np.asarray, summary), jax.tree.map(np.asarray, records)
    return result

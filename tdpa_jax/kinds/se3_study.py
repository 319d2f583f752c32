"""SE(3) teleoperation studies: what every slave shares (``se3_teleop``).

Kinds: ``sam-teleop`` (the SAM under its whole-body controller, ``sam_teleop_study``, chapter 5) and
``cartesian-teleop`` (a Cartesian device slave, ``device_study``, section 3.6.3). A case: ``rtt_ms``,
``compensator`` ("none" or "se3" with ``k_R``, ``K_T`` in (0, 2), (3.49)), ``loss`` (both
directions; or the full ``channel`` tables of teleop studies), the PO-PC construction ``pc``
("coupled" (3.17)-(3.24) or "concatenated" (3.13)-(3.16)), the 6-DoF ``master`` (Cartesian inertia
and damping), the ``operator`` (SE(3) impedance and pose reference, offsets from the start), the
``master_filter`` (a passive proxy + spring-damper between network and master, ``se3_teleop``),
a plane ``wall`` for the slave tool (``point`` relative to the initial tool position), and
``twist_feedforward`` of the slave's PD (default 0: see ``se3_teleop``).

Cases with the same ``pc`` and filter setting share one compiled batch; a study with both
constructions compiles twice. Outputs: ``summary.json`` (per case: name, rtt_ms, loss, pc,
compensator, pos/rot drift final and max, peak force and torque on master and slave (tool frame),
min_passivity_margin, passive, thrust_feasible_fraction (null for a device slave), PC activity,
dissipated energies, master PC onsets per second and the rms rate of the master wrench, finite),
``metrics.csv``, ``case-<name>.png`` per case in the style of Figs. 5.1-5.10 / 3.24-3.33, and
``delay.png`` when the cases span several delays.

Checked before compiling: ranges, (3.49), positive-definite inertias/gains, and the explicit-loop
bound dt max eig(Lambda_m^-1 (D_m + K_D,operator + K_D,slave)) < 1 on the master, which feels the
slave's damping through F_s (a 0.2 kg m^2 master, ratio 1.5, diverged at zero delay); with the
filter, the same bound on the proxy and on the device with the coupling's damping.
"""
from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Callable, Literal, NamedTuple

import numpy as np
from pydantic import Field

from ..io import config
from ..io.config import (ChannelsSpec, Gain, NonNeg, Pos, Prob, ReferenceSpec, StudyError, _Strict, check_run_dir,
                         check_reference, symmetric_gain)
from ..io.storage import package_versions

Six = Annotated[list[float], Field(min_length=6, max_length=6)]
Three = Annotated[list[float], Field(min_length=3, max_length=3)]


class MasterSpec(_Strict):
    """A simplified LWR-like haptic master: constant Cartesian inertia and damping on [omega; v] (NOMINAL)."""

    inertia: Six = [1.0, 1.0, 1.0, 10.0, 10.0, 10.0]  # [kg m^2] x3, [kg] x3
    damping: Six = [1.0, 1.0, 1.0, 10.0, 10.0, 10.0]  # [N m s/rad] x3, [N s/m] x3
    force_limit: Pos | None = None  # [N] the actuators' peak |force| (None: unlimited); commands beyond it are scaled back
    torque_limit: Pos | None = None  # [N m] the actuators' peak |torque| (None: unlimited)


def device_params(spec):
    """The CartesianDeviceParams of a device spec (inertia, damping, optional force and torque limits)."""
    from ..devices import cartesian

    unlimited = lambda limit: np.inf if limit is None else float(limit)  # noqa: E731
    return cartesian.CartesianDeviceParams(np.diag(spec.inertia), np.diag(spec.damping),
                                           unlimited(spec.force_limit), unlimited(spec.torque_limit))


class PoseOperatorSpec(_Strict):
    k_v: Pos = 300.0  # [N/m]: the hand's translational stiffness to its reference pose
    k_w: Pos = 10.0  # [N m/rad]: rotational
    K_D: Gain = [1.0, 1.0, 1.0, 30.0, 30.0, 30.0]  # damping on [omega; v]
    reference: ReferenceSpec = ReferenceSpec(
        times=[0.0, 0.5, 2.5, 3.5, 5.5],
        translations=[[0, 0, 0], [0, 0, 0], [0.3, 0.1, -0.2], [0.3, 0.1, -0.2], [0, 0, 0]],
        rotations=[[0, 0, 0], [0, 0, 0], [0, 0.3, 0.3], [0, 0.3, 0.3], [0, 0, 0]])


class PlaneWallSpec(_Strict):
    point: Three = [0.0, 0.0, -0.1]  # relative to the initial tool position [m]
    normal: Three = [0.0, 0.0, 1.0]  # the free side
    stiffness: NonNeg = 0.0  # [N/m]; 0: no wall
    damping: NonNeg = 0.0  # [N s/m]


class MasterFilterSpec(_Strict):
    """The passive master filter: a proxy (inertia, damping) coupled to the device by an SE(3) spring-damper."""

    enabled: bool = False  # compiled into the loop (a sweep cannot vary it)
    inertia: Six = [0.3, 0.3, 0.3, 3.0, 3.0, 3.0]  # the proxy's [kg m^2] x3, [kg] x3
    damping: Six = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]  # [N m s/rad] x3, [N s/m] x3
    k_v: Pos = 3000.0  # [N/m]
    k_w: Pos = 100.0  # [N m/rad]
    K_D: Gain = [3.0, 3.0, 3.0, 60.0, 60.0, 60.0]


class SE3CaseSpec(_Strict):
    name: str = ""
    rtt_ms: NonNeg = 700.0  # ms: round-trip delay
    compensator: Literal["none", "se3"] = "se3"  # the SE(3) drift compensator (3.39)-(3.40)
    k_R: float = 0.02  # rotational gain, in (0, 2) (3.49)
    K_T: float | list[float] | list[list[float]] = 0.02  # translational gain (scalar, diagonal, matrix): eig in (0, 2)
    pc: Literal["coupled", "concatenated"] = "coupled"  # the PO-PC construction (compiled in)
    twist_feedforward: Prob = 0.0  # c: the slave PD damps V_tool - c V_sd; c > 0 makes the slave port active
    loss: Prob | None = None  # both directions (overrides channel.*.loss)
    seed: Annotated[int, Field(ge=0)] = 0  # the channel's random draws (jitter, loss)
    channel: ChannelsSpec = ChannelsSpec()
    master: MasterSpec = MasterSpec()
    master_filter: MasterFilterSpec = MasterFilterSpec()
    operator: PoseOperatorSpec = PoseOperatorSpec()
    wall: PlaneWallSpec = PlaneWallSpec()


class SE3SimSpec(_Strict):
    dt: Pos = 0.001  # s: the sample time of loop, channel and PCs
    duration: Pos = 10.0  # s
    record_every: Annotated[int, Field(ge=1)] = 10  # trajectory decimation for figures
    max_delay_ms: NonNeg | None = None  # channel buffer (one way); default: the largest delay a case can draw

    @property
    def steps(self) -> int:
        return int(round(self.duration / self.dt))


def check_case(case: SE3CaseSpec):
    """The checks that need no slave model."""
    if case.compensator == "se3":
        config.rotational_gain(case.k_R)
        try:
            config.gain_matrix(case.K_T, 3)
        except StudyError as err:
            raise StudyError(str(err).replace("'K'", "'K_T'")) from None
    for field, spec in (("master", case.master), ("master_filter", case.master_filter)):
        if min(spec.inertia) <= 0 or min(spec.damping) < 0:
            raise StudyError(f"field '{field}.inertia' must be > 0 and '{field}.damping' >= 0 on every axis")
    symmetric_gain("operator.K_D", case.operator.K_D, definite=False)
    symmetric_gain("master_filter.K_D", case.master_filter.K_D, definite=False)
    check_reference(case.operator.reference, "operator.reference")
    if not np.isclose(np.linalg.norm(case.wall.normal), 1.0, atol=1e-6):
        raise StudyError("field 'wall.normal' must be a unit vector")


def explicit_damping_ratio(inertia, damping, dt: float) -> float:
    """dt max eig(Lambda^-1 D) for a diagonal inertia (list) and a damping matrix: an explicit damper's step ratio."""
    return float(dt * np.max(np.linalg.eigvals(np.linalg.solve(np.diag(inertia), damping)).real))


def check_explicit_bounds(case: SE3CaseSpec, slave_K_D: np.ndarray, dt: float):
    """dt max eig(Lambda^-1 (sum of the dampings it feels)) < 1 for the master, and for the proxy and the
    device when the filter is on (the PD wrenches are explicit in the loop)."""
    K_op = symmetric_gain("operator.K_D", case.operator.K_D, False)
    f = case.master_filter
    K_f = symmetric_gain("master_filter.K_D", f.K_D, False)
    bodies = [("master.inertia", case.master.inertia, case.master.damping, K_op + (K_f if f.enabled else slave_K_D))]
    if f.enabled:
        bodies.append(("master_filter.inertia", f.inertia, f.damping, K_f + slave_K_D))
    for field, inertia, damping, felt in bodies:
        ratio = explicit_damping_ratio(inertia, np.diag(damping) + felt, dt)
        if ratio >= 1.0:
            raise StudyError(f"field '{field}': dt * max eig(Lambda^-1 (D + dampings it feels)) = {ratio:.3g}, must be "
                             f"< 1 for the explicit loop; raise the inertia or lower the dampings")


def parse_cases(raw: dict, case_model, sim_model, check_slave, file_names: bool = True):
    """defaults x cases x grid -> (cases, sim) with every check that needs no model, naming the case
    (``file_names``: see ``config.expand_cases``)."""
    cases, sim = config.expand_cases(raw, case_model, sim_model, file_names)
    for case in cases:
        try:
            check_case(case)
            check_slave(case, sim)
        except StudyError as err:
            raise StudyError(f"case '{case.name}': {err}") from None
    if sim.max_delay_ms is not None:
        for case in cases:
            d = max(config._max_delay_ms(case, "forward"), config._max_delay_ms(case, "backward"))
            if d > sim.max_delay_ms + 1e-9:
                raise StudyError(f"case '{case.name}': a one-way delay of up to {d} ms exceeds 'sim.max_delay_ms' = {sim.max_delay_ms}")
    return cases, sim


def max_delay_steps(study) -> int:
    ms = study.sim.max_delay_ms
    if ms is None:
        ms = max(max(config._max_delay_ms(c, "forward"), config._max_delay_ms(c, "backward")) for c in study.cases)
    return max(1, min(int(round(ms * 1e-3 / study.sim.dt)), study.sim.steps))  # see scenario.max_delay_steps


def channel_case(case) -> config.CaseSpec:
    """The 1-DoF CaseSpec carrying this case's channel (its ``loss`` shorthand applied both ways)."""
    ch = case.channel.model_dump()
    if case.loss is not None:
        ch["forward"]["loss"] = ch["backward"]["loss"] = case.loss
    return config.CaseSpec(rtt_ms=case.rtt_ms, seed=case.seed, channel=ch)


def channels(channel_cases: list, sim, keys=None):
    """(forward, backward) ChannelParams with a leading case axis, through the teleop studies' conversion;
    ``keys``: raw (forward, backward) channel keys (a sweep's draws), default: from the cases' seeds."""
    from . import scenario

    cols = scenario.case_columns(channel_cases, 1)
    keys = scenario.channel_keys(cols["seed"]) if keys is None else keys
    return (scenario.channel_params(cols, "forward", keys[0], sim),
            scenario.channel_params(cols, "backward", keys[1], sim))


def case_params(case: SE3CaseSpec, slave_pd, slave_params, forward, backward, tool_position):
    """The SE3TeleopParams of one case (slave-specific parts given)."""
    from ..devices import cartesian
    from ..loops import se3_teleop
    from .scenario import pose_waypoints

    se3 = case.compensator == "se3"
    f = case.master_filter
    return se3_teleop.SE3TeleopParams(
        master=device_params(case.master),
        operator=cartesian.PoseOperatorParams(case.operator.k_v, case.operator.k_w,
                                              symmetric_gain("operator.K_D", case.operator.K_D, False),
                                              pose_waypoints(case.operator.reference)),
        slave_pd=slave_pd, slave=slave_params,
        k_rot=case.k_R if se3 else 0.0, K_trans=config.gain_matrix(case.K_T, 3) if se3 else np.zeros((3, 3)),
        wall=cartesian.PlaneWallParams(tool_position + np.asarray(case.wall.point), np.asarray(case.wall.normal, float),
                                       case.wall.stiffness, case.wall.damping),
        forward=forward, backward=backward,
        master_filter=se3_teleop.MasterFilterParams(
            cartesian.CartesianDeviceParams(np.diag(f.inertia), np.diag(f.damping), np.inf, np.inf),  # a virtual body
            se3_teleop.SlavePD(f.k_v, f.k_w, symmetric_gain("master_filter.K_D", f.K_D, False), 1.0)))


def slave_pd(k_v, k_w, K_D, case: SE3CaseSpec):
    from ..loops.se3_teleop import SlavePD

    return SlavePD(k_v, k_w, K_D, case.twist_feedforward)


def groups(study, per_case_params):
    """Cases sharing one compilation: {(pc, filter): (indices, stacked params, in_axes, SE3TeleopConfig)}."""
    import jax

    from .scenario import stack_cases

    channel_cases = [channel_case(case) for case in study.cases]
    fwd, bwd = channels(channel_cases, study.sim)
    out = {}
    for i, case in enumerate(study.cases):
        key = (case.pc, case.master_filter.enabled)
        params = per_case_params(i, case, jax.tree.map(lambda x: x[i], fwd), jax.tree.map(lambda x: x[i], bwd))
        out.setdefault(key, ([], []))
        out[key][0].append(i)
        out[key][1].append(params)
    result = {}
    for (pc, filtered), (indices, cases) in out.items():
        params, in_axes = stack_cases(cases)
        random = any(config.channel_is_random(channel_cases[i]) for i in indices)
        result[(pc, filtered)] = (indices, params, in_axes, loop_config(study, pc, filtered, random))
    return result


def loop_config(study, pc: str, filtered: bool, random_channel: bool, **overrides):
    """The SE3TeleopConfig of a batch: the static structure (PO-PC construction, filter, per-packet draws)."""
    from ..loops.se3_teleop import SE3TeleopConfig

    return SE3TeleopConfig(steps=study.sim.steps, dt=study.sim.dt, max_delay_steps=max_delay_steps(study),
                           record_every=study.sim.record_every, coupled=pc == "coupled", master_filter=filtered,
                           random_channel=random_channel)._replace(**overrides)


SUMMARY_KEYS = ["pos_drift_final", "rot_drift_final", "pos_drift_max", "rot_drift_max", "peak_force_master",
                "peak_torque_master", "peak_force_slave", "peak_torque_slave", "min_passivity_margin",
                "pc_fraction_master", "pc_fraction_slave", "energy_throughput", "energy_pc_master", "energy_pc_slave",
                "pc_onset_rate_master", "master_wrench_rate_rms", "peak_force_env", "saturation_fraction_master"]


def case_rows(study, summary, thrust_check: bool) -> list[dict]:
    """One dict per case; ``thrust_feasible_fraction`` is the slave's own check where it has one
    (``thrust_check``), else null."""
    from .euclidean_study import audit_row
    from ..core.verdicts import verdicts

    s = {k: np.asarray(v) for k, v in summary._asdict().items()}
    verdict = {k: np.asarray(v) for k, v in verdicts(summary).items()}
    rows = []
    for i, case in enumerate(study.cases):
        row = {"name": case.name, "rtt_ms": case.rtt_ms, "loss": case.loss if case.loss is not None else case.channel.forward.loss,
               "pc": case.pc, "compensator": case.compensator, "master_filter": case.master_filter.enabled,
               "twist_feedforward": getattr(case, "twist_feedforward", None)}
        row.update({k: float(s[k][i]) for k in SUMMARY_KEYS})
        row["thrust_feasible_fraction"] = float(s["slave_feasible_fraction"][i]) if thrust_check else None
        if not thrust_check:  # a device slave: how often its force/torque limits clipped the PD
            row["saturation_fraction_slave"] = float(s["saturation_fraction_slave"][i])
        else:  # the SAM: its plant and what saturated (slaves.sam.physics)
            row.update(plant=study.sim.plant, suspension=case.slave.suspension, payload_kg=case.slave.payload_kg,
                       **{k: float(s[k][i]) for k in ("thrust_saturated_fraction", "torque_saturated_fraction",
                                                      "actuator_limit_excess")})
        row.update(audit_row(s, verdict, i))
        rows.append(row)
    return rows


def figures_of_study(study, rows: list[dict], traj: dict) -> dict:
    """The SE(3) loop's figures: one per case and, over three or more delays, the delay figure."""
    from ..io import plots

    figs = {f"case-{case.name}.png": plots.deferred(plots.se3_teleop_figure, {k: v[i] for k, v in traj.items()}, f"{study.name}: {case.name}")
            for i, case in enumerate(study.cases)}
    if len({r["rtt_ms"] for r in rows}) > 2:
        figs["delay.png"] = plots.delay_figure(rows)
    return figs


class Built(NamedTuple):
    """A study's compiled groups and its slave, everything checked and nothing compiled: what ``run``
    and ``tune_se3`` need (each kind's ``build_with_slave``)."""

    groups: dict  # {(pc, filter): (indices, params, in_axes, config)}
    make_slave: Callable  # se3_teleop's slave model of one scenario's params
    description: str
    slave_identity: Any = None  # what make_slave closes over beyond this package's code (io.trace_cache)


def run(study, out_dir: Path | None, build, thrust_check: bool, figures=True, progress=print,
        return_arrays=False, extra_files=None, figures_of=figures_of_study):
    """``build(study) -> Built``; compile each group, run, write the outputs
    (``figures_of(study, rows, traj)``: the kind's figures; ``extra_files(study, rows)``: its other files)."""
    if out_dir is not None:
        check_run_dir(Path(out_dir), study.name)
    batches, make_slave, what, slave_identity = build(study)
    # the figures draw each window's min and max (scanning.Envelope), so their peaks are the metrics'
    batches = {key: (indices, params, in_axes, cfg._replace(record_envelope=True))
               for key, (indices, params, in_axes, cfg) in batches.items()}
    import jax

    from ..loops import se3_teleop
    from ..core.scanning import trajectory_arrays
    from ..io import sizes, trace_cache
    from .registry import kind_of
    from .euclidean_study import compile_and_run, table_files, trajectory_files, verdict_counts, write_all

    for indices, params, _, cfg in batches.values():
        energy_dim = 1 if cfg.coupled else 6
        sizes.check_batch(len(indices), cfg.steps, cfg.max_delay_steps + 1, 6 + energy_dim + 1, cfg.record_every,
                          3 * len(se3_teleop.Output._fields) * 12, np.shape(params.forward.delay_trace)[-1],
                          "the number of cases")
    progress(f"study {study.name}: {len(study.cases)} cases x {study.sim.steps} steps ({what}), "
             f"{len(batches)} compiled batch{'es' if len(batches) > 1 else ''}; "
             f"{sizes.describe_cost(len(study.cases), study.sim.steps)}")
    order, summaries, records, traced, timing = [], [], [], [], {"compile_s": 0.0, "run_s": 0.0}
    for indices, params, in_axes, cfg in batches.values():
        if all(axis is None for axis in jax.tree.leaves(in_axes, is_leaf=lambda x: x is None)):  # a batch of one
            params, in_axes = jax.tree.map(lambda x: np.asarray(x)[None], params), jax.tree.map(lambda _: 0, params)
        (summary, rec), t = compile_and_run(
            se3_teleop.batched_rollout(make_slave, cfg, in_axes), params, len(indices), cfg.steps, progress,
            mjx=kind_of(study).mjx, trace_key=trace_cache.program_identity(
                "loops.se3_teleop.batched_rollout", cfg, in_axes, slave=[make_slave.__module__, make_slave.__qualname__],
                slave_identity=slave_identity))
        order += indices
        summaries.append(summary)
        records.append(rec)
        timing["compile_s"] += t["compile_s"]
        timing["run_s"] += t["run_s"]
        timing["backend"] = t.get("backend")
        traced.append(t["trace_cache"])
    inverse = np.argsort(order)
    summary = jax.tree.map(lambda *xs: np.concatenate([np.asarray(x) for x in xs])[inverse], *summaries)
    records = jax.tree.map(lambda *xs: np.concatenate([np.asarray(x) for x in xs])[inverse], *records)
    timing["instance_steps_per_s"] = len(study.cases) * study.sim.steps / max(timing["run_s"], 1e-12)
    timing["trace_cache"] = traced[0] if len(set(traced)) == 1 else ", ".join(traced)  # one per compiled batch
    rows = case_rows(study, summary, thrust_check)
    result = {"study": study.name, "kind": study.kind, "description": study.description, "cases": rows, "timing": timing,
              "versions": package_versions(("tdpa_jax", "jax", "jaxlib", "mujoco", "mujoco-mjx", "numpy"))}
    progress(f"compiled in {timing['compile_s']:.1f} s, ran in {timing['run_s']:.2f} s; {verdict_counts(rows)}")
    if out_dir is not None:
        files = table_files(result, rows)
        traj = trajectory_arrays(records, skip=("drift_prev", "drift_now"))
        files.update(trajectory_files(study, rows, traj, figures_of if figures else None, int(figures)))
        if extra_files is not None:
            files.update(extra_files(study, rows))
        write_all(out_dir, files, study)
        progress(f"wrote {len(files)} files to {out_dir}")
    if return_arrays:  # the decimated samples, as recorded without the envelope (the figures have it)
        from ..core.scanning import Envelope

        return result, summary, records.sample if isinstance(records, Envelope) else records
    return result

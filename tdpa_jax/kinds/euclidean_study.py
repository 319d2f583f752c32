"""Running a study: validate, build the batch, one vmapped rollout, write summary.json, metrics.csv
and figures into DIR atomically (a failed run leaves DIR as it was)."""
from __future__ import annotations

import csv
import functools
import io
import json
import time
from pathlib import Path

import jax
import numpy as np

from ..core import claims, verdicts
from ..core.scanning import trajectory_arrays
from ..io.figure_workers import FigureWorkers
from ..io import plots, sizes, trace_cache
from ..io.config import RUN_RECORD, StudyError, StudySpec, check_run_dir, operator_is_idle
from ..io.storage import atomic_write, package_versions, provenance, strict_json
from ..loops import teleop
from . import scenario
from .base import compiling_line


def case_rows(study: StudySpec, summary: teleop.Summary) -> list[dict]:
    """One dict per case: the summary keys of the issue plus diagnostics."""
    s = {k: np.asarray(v) for k, v in summary._asdict().items()}
    verdict = {k: np.asarray(v) for k, v in verdicts.verdicts(summary).items()}
    rows = []
    for i, case in enumerate(study.cases):
        rows.append(
            {
                "name": case.name,
                "rtt_ms": case.rtt_ms,
                "compensator": case.compensator,
                "K": case.K if case.compensator == "gain" else (1.0 if case.compensator == "accumulator" else 0.0),
                "drift_final": float(s["drift_final"][i]),
                "drift_max": float(s["drift_max"][i]),
                "drift_rms": float(s["drift_rms"][i]),
                "tracking_rms": float(s["tracking_rms"][i]),
                "peak_slave_force": float(s["peak_slave_force"][i]),
                "peak_master_force": float(s["peak_master_force"][i]),
                "energy_injected": float(s["energy_injected"][i]),
                "min_passivity_margin": float(s["min_passivity_margin"][i]),
                "pc_fraction_master": float(s["pc_fraction_master"][i]),
                "pc_fraction_slave": float(s["pc_fraction_slave"][i]),
                **{k: float(s[k][i]) for k in CONTACT_SCALARS},
                **audit_row(s, verdict, i),
            }
        )
    return rows


CONTACT_SCALARS = ("contact_count", "contact_onset_trend", "contact_operator_force_trend", "slave_vibration_rms",
                   "saturation_fraction_master", "saturation_fraction_slave")
CONTACT_LISTS = ("contact_onset_master", "contact_onset_drift", "contact_peak_force_env", "contact_peak_force_operator")


def contact_table(study: StudySpec, summary: teleop.Summary) -> dict:
    """{case: {contact_onset_master: [...], ...}}: the recorded contacts of each case (section 3.6.1)."""
    s = {k: np.asarray(getattr(summary, k)) for k in CONTACT_LISTS + ("contact_count",)}
    out = {}
    for i, case in enumerate(study.cases):
        n = min(int(s["contact_count"][i]), s["contact_onset_master"].shape[-1])
        out[case.name] = {k: s[k][i][:n].tolist() for k in CONTACT_LISTS}
    return out


def claim_results(rows: list[dict], contacts: dict) -> list[dict]:
    """The chapter-3 claims (``core.claims``) evaluated on this study's cases; [] if no claim set applies."""
    metrics = {r["name"]: {**r, **{k: np.asarray(v) for k, v in contacts[r["name"]].items()}} for r in rows}
    return claims.evaluate(metrics)


def audit_row(summary: dict, verdict: dict, i: int) -> dict:
    """Case i's energy audit and verdicts (``verdicts``), shared by every study kind's rows."""
    row = {k: float(summary[k][i]) for k in verdicts.AUDIT_FIELDS}
    row["passivity_tolerance"] = float(verdict["passivity_tolerance"][i])
    row.update({k: bool(verdict[k][i]) for k in ("passive", "stable", "slave_termination_active", "finite")})
    return row


def verdict_counts(rows: list[dict]) -> str:
    """'9/9 passive, 9/9 stable, 0 slave terminations active' for the progress line."""
    n = len(rows)
    count = lambda key: sum(bool(r[key]) for r in rows)
    return (f"{count('passive')}/{n} passive, {count('stable')}/{n} stable, "
            f"{count('slave_termination_active')} slave termination{'s' if count('slave_termination_active') != 1 else ''} active")


def write_all(out_dir: Path, files: dict[str, bytes], study=None):
    """Each file atomically; a failure before this point leaves DIR as it was. Every file name is
    checked to land inside DIR (names come from validated study and case names; this is the guard).

    With ``study``, run.json is written last: the resolved config (every default filled in), the
    float precision, versions, git commit and devices, and the files of this run; the files an earlier
    run of the same study wrote and this one did not (a case renamed, figures off) are then removed,
    so DIR holds one run (``config.check_run_dir`` refuses another study's folder before compiling)."""
    root = Path(out_dir).resolve()
    previous = _recorded_files(root) if study is not None else set()
    if study is not None:
        files = {**files, RUN_RECORD: strict_json(run_record(study, sorted(files)), indent=1)}
    paths = {name: (root / name).resolve() for name in files}
    outside = [name for name, path in paths.items() if path.parent != root]
    if outside:
        raise StudyError(f"refusing to write outside --out {out_dir}: {outside}")
    for name, data in files.items():
        atomic_write(paths[name], data)
    for name in previous - set(files):
        stale = (root / name).resolve()
        if stale.parent == root:
            stale.unlink(missing_ok=True)


def _recorded_files(root: Path) -> set[str]:
    try:
        return set(json.loads((root / RUN_RECORD).read_text())["files"])
    except (OSError, ValueError, KeyError, TypeError):
        return set()


def run_record(study, files: list[str]) -> dict:
    """run.json: what a run's results were computed from, so that they can be redone and checked."""
    from .registry import kind_of

    return {"study": study.name, "kind": kind_of(study).name, "config": study.model_dump(mode="json"),
            **provenance(), "files": files + [RUN_RECORD]}


def compile_and_run(fn, params, batch: int, steps: int, progress=None, mjx: bool = False, trace_key: dict | None = None):
    """AOT-compile ``fn(params)``, run it once; (outputs, timing dict). Shared by every study kind.
    ``progress`` gets a line before the compilation (``base.compiling_line``; ``mjx``: an MJX program).
    ``trace_key``: what ``fn`` was built from beyond this package's code (``trace_cache.compiled``'s
    ``identity``); with it, and a persistent compilation cache set, a rerun reads the lowered program
    back instead of tracing it (timing's ``trace_cache``: hit, miss or off)."""
    if progress is not None:
        progress(compiling_line(mjx))
    t0 = time.perf_counter()
    compiled, traced = trace_cache.compile_program(fn, params, trace_key)
    t1 = time.perf_counter()
    outputs = jax.block_until_ready(compiled(params))
    t2 = time.perf_counter()
    timing = {"compile_s": t1 - t0, "run_s": t2 - t1, "instance_steps_per_s": batch * steps / max(t2 - t1, 1e-12),
              "backend": jax.default_backend(), "trace_cache": traced}
    return outputs, timing


TRAJECTORIES = "trajectories.npz"  # every case's recorded trajectory (decimated by sim.record_every)


def trajectory_files(study, rows: list[dict], traj: dict, figures=None, workers=1) -> dict[str, bytes]:
    """trajectories.npz, and with ``figures`` (a kind's ``figures(study, rows, traj)``) its PNGs, the
    deferred ones drawn by ``workers`` (a number of processes or started ``FigureWorkers``,
    ``plots.encode_all``): what ``tdpa-jax plot`` redraws from the files alone."""
    buf = io.BytesIO()
    np.savez(buf, **traj)  # uncompressed: deflate saved a third of the bytes and took half a second of the default study
    files = {TRAJECTORIES: buf.getvalue()}
    if figures is not None:
        files.update(plots.encode_all(figures(study, rows, traj), workers=workers))
    return files


def figures_of_study(study: StudySpec, rows: list[dict], traj: dict) -> dict:
    """The Euclidean study's figures: one per case (Figs. 3.7-3.15) and the overview."""
    figs = {f"case-{case.name}.png": plots.deferred(
                plots.euclidean_case_figure, {k: v[i] for k, v in traj.items()}, f"{study.name}: {case.name}", rotary=study.sim.dof == 1,
                wall=(case.wall.position, case.wall.normal) if case.wall.stiffness > 0 else None)
            for i, case in enumerate(study.cases)}
    figs["overview.png"] = plots.deferred(plots.overview_figure, traj, rows)
    if "contact_count" in traj and np.any(traj["contact_count"] > 0):  # run_study puts the contacts beside the traces
        count = np.minimum(traj["contact_count"], traj["contact_onset_master"].shape[-1]).astype(int)
        contacts = {case.name: {k: traj[k][i][:count[i]].tolist() for k in CONTACT_LISTS} for i, case in enumerate(study.cases)}
        figs["contacts.png"] = plots.deferred(plots.contacts_figure, contacts, rows, rotary=study.sim.dof == 1)
    return figs


def table_files(result: dict, rows: list[dict]) -> dict[str, bytes]:
    """summary.json and metrics.csv (one row a case)."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(rows[0]))
    writer.writeheader()
    writer.writerows(rows)
    return {"summary.json": strict_json(result), "metrics.csv": buf.getvalue().encode()}


def run_study(study: StudySpec, out_dir: Path | None, figures: bool = True, progress=print) -> dict:
    """Run every case of ``study`` as one batch; write results to ``out_dir`` (if given)."""
    if out_dir is not None:
        check_run_dir(Path(out_dir), study.name)
    cfg = scenario.loop_config(study, record_envelope=True)  # figures draw each window's min and max
    params, in_axes = scenario.study_params(study)
    batch = len(study.cases)
    sizes.check_batch(batch, cfg.steps, cfg.max_delay_steps + 1, cfg.dof + cfg.energy_dim + 1, cfg.record_every,
                      3 * len(teleop.StepOutput._fields) * cfg.dof, params.forward.delay_trace.shape[-1], "the number of cases")
    idle = [case.name for case in study.cases if operator_is_idle(case)]
    if idle:
        progress(f"warning: the operator does not move in {len(idle)} case(s) ({', '.join(idle[:5])}"
                 f"{', ...' if len(idle) > 5 else ''}): operator.amplitude or .frequency is 0, no operator.waypoints, "
                 f"and operator.offset = x0, so every metric will be 0; set operator.amplitude and "
                 f"operator.frequency, or operator.waypoints")
    progress(f"study {study.name}: {batch} cases x {cfg.steps} steps (dof {cfg.dof}, "
             f"{'coupled' if cfg.coupled else 'concatenated'} PC; {sizes.describe_cost(batch, cfg.steps)})")
    # the figure workers start now (plots.encode_all), so their imports overlap the compilation and run
    with FigureWorkers(int(figures) if out_dir is not None else 1) as workers:
        fn = jax.jit(functools.partial(teleop.batched_rollout, cfg, in_axes=in_axes))
        (summary, trajectory), timing = compile_and_run(
            fn, params, batch, cfg.steps, progress,
            trace_key=trace_cache.program_identity("loops.teleop.batched_rollout", cfg, in_axes))
        rows = case_rows(study, summary)
        contacts = contact_table(study, summary)
        claim_list = claim_results(rows, contacts)
        result = {"study": study.name, "description": study.description, "cases": rows, "contacts": contacts,
                  "claims": claim_list, "timing": timing, "versions": package_versions()}
        progress(f"compiled in {timing['compile_s']:.1f} s, ran in {timing['run_s']:.2f} s ({timing['instance_steps_per_s']:.3g} instance-steps/s); "
                 f"{verdict_counts(rows)}")
        config_columns = ("name", "rtt_ms", "compensator", "K", "passivity_tolerance")
        still = [r["name"] for r in rows if r["name"] not in idle
                 and not any(v for k, v in r.items() if k not in config_columns and not isinstance(v, bool))]
        if still:
            progress(f"warning: every metric is 0 in {len(still)} case(s) ({', '.join(still[:5])}): nothing moved; "
                     f"check the operator, the initial state and sim.duration against the delays")
        if claim_list:
            held = [c for c in claim_list if c["holds"]]
            progress(f"thesis claims: {len(held)}/{len(claim_list)} hold"
                     + (f" (not: {', '.join(c['claim'] for c in claim_list if not c['holds'])})" if len(held) < len(claim_list) else ""))
        if out_dir is None:
            return result
        files = table_files(result, rows)
        if trajectory is not None:
            traj = trajectory_arrays(trajectory)
            traj.update({k: np.asarray(getattr(summary, k)) for k in CONTACT_LISTS + ("contact_count",)})
            files.update(trajectory_files(study, rows, traj, figures_of_study if figures else None, workers))
        write_all(out_dir, files, study)
        progress(f"wrote {len(files)} files to {out_dir}")
        return result

"""Where in parameter space the thesis's claims hold: ``tdpa-jax claims CONFIG --out DIR``.

A sensitivity config is a sweep file (``sampling``: ``base``, ``[params]`` with the engine's
distributions, ``seed``, ``[quick]``) whose ``scenarios`` are *parameter points*. Every point is run
with every case of the base study (``ch3-1dof-wall``'s nine delay/compensator cases), all points and
cases in one vmapped batch, and the claims of ``core.claims`` are evaluated per point. The base study's
case-defining fields (``rtt_ms``, ``compensator``, ``K``) cannot be swept: the claims compare cases.

Writes into DIR:

- ``points.csv``: one row a point: the swept values, every claim's margin and whether all hold;
- ``claims.md``: one row a claim: the fraction of points where it holds, and per swept parameter the
  fraction in each third of its range (where in parameter space it holds);
- ``claims_map.png``: the same as heat maps, one panel a parameter;
- ``summary.json``: the table, the region where every calibrating claim holds (per parameter the range
  and the quartiles of those points) and the most robust point (the largest smallest margin).
"""
from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from ..core import claims, verdicts
from ..io.config import StudyError, load_config
from ..io.storage import package_versions, strict_json
from ..kinds import BUILTIN_DIR, resolve_study
from . import sampling

CASE_DEFINING = ("rtt_ms", "compensator", "K", "name")
BINS = 3  # "low / mid / high" thirds of each parameter's range


def builtin_configs() -> dict[str, Path]:
    return {p.stem: p for p in sorted((BUILTIN_DIR / "sensitivity").glob("*.toml"))}


def load(path_or_name: str, quick: bool = False, overrides: dict | None = None) -> sampling.SweepSpec:
    """A sensitivity config (a sweep file, see the module docstring), validated before anything compiles."""
    spec = load_config(path_or_name, builtin_configs(), "claims config",
                       lambda raw, folder: sampling.parse_sweep(raw, folder, quick), overrides)
    if spec.kind != "teleop":
        raise StudyError(f"field 'base': claims are defined for the chapter-3 studies (kind 'teleop'), not '{spec.kind}'")
    for name in spec.params:
        if name.split(".")[0] in CASE_DEFINING:
            raise StudyError(f"params.{name}: defines the base study's cases, which the claims compare; "
                             f"sweep device, operator, PD or wall parameters")
    return spec


def base_study(spec: sampling.SweepSpec):
    """The base study with the config's [sim] (and its quick duration)."""
    study = resolve_study(spec.base)
    found = claims.claims_for([c.name for c in study.cases])
    if found is None:
        raise StudyError(f"field 'base': study '{spec.base}' has no claim set (its cases must be named as in "
                         f"ch3-1dof-wall or ch3-3dof)")
    return study.model_copy(update={"sim": spec.sim.model_copy(update={"stability_check": "off"})})


def point_seed(seed: int, point: int) -> int:
    """Point i's case seed (unless ``seed`` is swept): its channel draws and its human-like operator
    (``devices.human``) depend on (config seed, i) alone, and all cases of a point share them."""
    return (seed * 1_000_003 + point) % 2**31


def point_cases(spec, study, values: dict[str, np.ndarray], points: int):
    """Every base case at every point: the case's fields with the point's values set (validated)."""
    from ..kinds.scenario import _with

    columns = {name: np.asarray(vals).tolist() for name, vals in values.items()}
    raw = []
    for i in range(points):
        for case in study.cases:
            merged = case.model_dump()
            if "seed" not in columns:
                merged = _with(merged, "seed", point_seed(spec.seed, i))
            for name, vals in columns.items():
                merged = _with(merged, name, vals[i])
            raw.append(_with(merged, "name", f"p{i}-{case.name}"))
    return raw


def run(spec: sampling.SweepSpec, out_dir: Path | None, figures: bool = True, progress=print) -> dict:
    import jax

    from ..kinds import scenario
    from ..kinds.euclidean_study import compile_and_run, write_all
    from ..loops import teleop

    study = base_study(spec)
    points, per_point = spec.scenarios, len(study.cases)
    values, _ = sampling.sample(spec, np.arange(points))
    dists = spec.distributions()
    swept = {k: np.asarray(v, float) for k, v in values.items()  # a same_as copy or a fixed value is no dimension
             if np.asarray(v).dtype.kind in "fiu" and getattr(dists[k], "same_as", None) is None
             and getattr(dists[k], "dist", None) is not None}
    big = _parse(study, point_cases(spec, study, values, points))
    cfg = scenario.loop_config(big, record_every=0)
    params, axes = scenario.study_params(big)
    batch = points * per_point
    progress(f"claims of {spec.base} at {points} parameter points x {per_point} cases ({batch} rollouts x {cfg.steps} steps)")
    fn = jax.jit(lambda p: teleop.batched_rollout(cfg, p, axes)[0])
    summary, timing = compile_and_run(fn, params, batch, cfg.steps, progress)
    s = {k: np.asarray(v) for k, v in summary._asdict().items()}
    s.update({k: np.asarray(v) for k, v in verdicts.verdicts(summary).items()})
    names = [c.name for c in study.cases]
    results = []
    for i in range(points):
        metrics = {name: {k: v[i * per_point + j] for k, v in s.items()} for j, name in enumerate(names)}
        results.append(claims.evaluate(metrics))
    result = tabulate(spec, swept, results)
    result.update(timing=timing, versions=package_versions(), base=spec.base, points=points)
    t = result["table"]
    progress(f"ran in {timing['run_s']:.1f} s; all calibrating claims hold at {result['all_hold_points']} of {points} points; "
             + "; ".join(f"{r['claim']} {100 * r['fraction']:.0f} %" for r in t if r["fraction"] < 1.0)[:400])
    if out_dir is None:
        return result
    files = {"summary.json": strict_json(result), "points.csv": _points_csv(swept, results).encode(),
             "claims.md": claims_markdown(result).encode()}
    if figures:
        from ..io import plots

        files["claims_map.png"] = plots.encode(plots.claims_map_figure(result))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_all(out, files)
    progress(f"wrote {len(files)} files to {out_dir}")
    return result


def _parse(study, cases):
    from ..kinds.registry import parse_any_study

    return parse_any_study({"name": study.name, "sim": study.sim.model_dump(), "cases": cases}, file_names=False)


def tabulate(spec, swept: dict[str, np.ndarray], results: list[list[dict]]) -> dict:
    """The claim table, the all-hold region and the most robust point (module docstring)."""
    ids = [c["claim"] for c in results[0]]
    holds = np.array([[c["holds"] for c in r] for r in results])  # (points, claims)
    margins = np.array([[c["margin"] for c in r] for r in results])
    calibrate = np.array([c["calibrate"] for c in results[0]])
    table = []
    for j, cid in enumerate(ids):
        row = {"claim": cid, "text": results[0][j]["text"], "calibrate": bool(calibrate[j]), "fraction": float(holds[:, j].mean()),
               "by_parameter": {}}
        for name, v in swept.items():
            edges = _edges(spec, name, v)
            which = np.clip(np.searchsorted(edges, v, side="right") - 1, 0, BINS - 1)
            row["by_parameter"][name] = [float(holds[which == b, j].mean()) if np.any(which == b) else None for b in range(BINS)]
        table.append(row)
    all_hold = holds[:, calibrate].all(axis=1)
    region = {name: ({"min": float(v[all_hold].min()), "max": float(v[all_hold].max()),
                      "quartiles": [float(q) for q in np.quantile(v[all_hold], [0.25, 0.5, 0.75])]}
                     if all_hold.any() else None) for name, v in swept.items()}
    robust = None
    if all_hold.any():
        worst = np.where(all_hold, margins[:, calibrate].min(axis=1), -np.inf)
        i = int(np.argmax(worst))
        robust = {"point": i, "smallest_margin": float(worst[i]), "values": {k: float(v[i]) for k, v in swept.items()}}
    return {"claims": ids, "table": table, "all_hold_points": int(all_hold.sum()), "region": region, "most_robust": robust,
            "bins": {name: _edges(spec, name, v).tolist() for name, v in swept.items()}}


def _edges(spec, name, values) -> np.ndarray:
    """BINS + 1 edges over the parameter's support (log-spaced for log-uniform draws)."""
    d = spec.distributions().get(name)
    low, high = (d.low, d.high) if getattr(d, "low", None) is not None else (float(values.min()), float(values.max()))
    if getattr(d, "dist", None) == "log_uniform":
        return np.geomspace(low, high, BINS + 1)
    return np.linspace(low, high, BINS + 1)


def _points_csv(swept, results) -> str:
    buf = io.StringIO()
    ids = [c["claim"] for c in results[0]]
    writer = csv.writer(buf)
    writer.writerow(["point", *swept, "all_hold", *ids])
    for i, r in enumerate(results):
        all_hold = all(c["holds"] for c in r if c["calibrate"])
        writer.writerow([i, *(f"{v[i]:.6g}" for v in swept.values()), all_hold, *(f"{c['margin']:.4g}" for c in r)])
    return buf.getvalue()


def claims_markdown(result: dict) -> str:
    names = list(result["bins"])
    head = "| claim | holds | " + " | ".join(f"{n} (low/mid/high)" for n in names) + " |"
    lines = [f"# Claims of {result['base']} over {result['points']} parameter points", "",
             "Fraction of the points where each claim holds, overall and in each third of each swept parameter's range "
             "(bin edges in summary.json). `*`: reported only, not used to choose the defaults.", "", head,
             "|" + "---|" * (2 + len(names))]
    for row in result["table"]:
        cells = [" / ".join("-" if f is None else f"{100 * f:.0f}" for f in row["by_parameter"][n]) for n in names]
        lines.append(f"| {row['claim']}{'' if row['calibrate'] else ' *'} | {100 * row['fraction']:.0f} % | " + " | ".join(cells) + " |")
    lines += ["", f"Every calibrating claim holds at {result['all_hold_points']} of {result['points']} points."]
    if result["most_robust"]:
        r = result["most_robust"]
        lines += ["", f"Most robust point (largest smallest margin, {r['smallest_margin']:.3g}): "
                  + ", ".join(f"{k} = {v:.4g}" for k, v in r["values"].items())]
        lines += ["", "Region where all hold (min / quartiles / max):", ""]
        for k, reg in result["region"].items():
            q = reg["quartiles"]
            lines.append(f"- {k}: {reg['min']:.4g} / {q[0]:.4g}, {q[1]:.4g}, {q[2]:.4g} / {reg['max']:.4g}")
    return "\n".join(lines) + "\n"

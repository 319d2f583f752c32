"""``tdpa-jax plot DIR``: redraw every figure of a study run, a sweep or a tuning from its files alone.

- a study run (``run.json``): the resolved config, ``summary.json``'s case rows and ``trajectories.npz``
  through the kind's ``figures(study, rows, traj)``;
- a sweep (``manifest.json``): ``results.parquet`` through ``plots.sweep_figures`` with the config's axes
  and the kind's maps;
- a claims map (``claims.md``, ``tdpa-jax claims``): ``summary.json`` through ``plots.claims_map_figure``;
- a tuning (``history.csv`` or ``seed-K/history.csv``): the training history and ``before_after.npz``.

Nothing is recomputed; the figures are written (atomically) into DIR, or ``out_dir``, as png, pdf or svg.
"""
from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from ..io import plots
from ..io.config import RUN_RECORD, StudyError, check_out_dir
from ..io.storage import atomic_write
from ..kinds import get_kind, kind_of
from ..kinds.euclidean_study import TRAJECTORIES
from ..kinds.registry import study_from_dump


def _json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise StudyError(f"{path}: cannot be read ({err})") from None


def _npz(path: Path) -> dict:
    if not path.exists():
        raise StudyError(f"{path.parent}: has no {path.name} (written by runs of this version; rerun to get it)")
    with np.load(path) as data:
        return {k: data[k] for k in data.files}


def study_figures(folder: Path) -> dict:
    study = study_from_dump(_json(folder / RUN_RECORD)["config"])
    rows = _json(folder / "summary.json")["cases"]
    return kind_of(study).figures(study, rows, _npz(folder / TRAJECTORIES))


def sweep_figures(folder: Path) -> dict:
    import pandas as pd

    config = _json(folder / "manifest.json")["config"]
    if not (folder / "results.parquet").exists():
        raise StudyError(f"{folder}: has no results.parquet (the sweep has not finished: rerun it to resume)")
    df = pd.read_parquet(folder / "results.parquet")
    from .sweep import map_figures

    return map_figures(df, config["kind"], config["axes"], config["params"], config.get("sim") or {})


def _history(path: Path) -> list[dict]:
    with path.open() as f:
        return [{k: (int(v) if k == "iteration" else float(v)) for k, v in row.items()} for row in csv.DictReader(f)]


def tune_figures(folder: Path) -> dict:
    from .tune import BEFORE_AFTER, HOLDOUT, SCHEDULE, before_after_title, schedule_figure

    summary = _json(folder / "summary.json")
    runs = sorted(folder.glob("seed-*/history.csv"))
    histories = ({f"seed {run['seed']}": _history(folder / f"seed-{k}" / "history.csv")
                  for k, run in enumerate(summary["runs"])} if runs else _history(folder / "history.csv"))
    names = sorted(summary["tuned_gains"])
    figs = {"tuning.png": plots.tuning_figure(histories, names)}
    flat = _npz(folder / BEFORE_AFTER)
    traces = {}
    for key, value in flat.items():
        label, field = key.split("/", 1)
        traces.setdefault(label, {})[field] = value
    figs["before_after.png"] = get_kind(summary["kind"]).tune.figure(traces, before_after_title(summary["name"]))
    if (folder / HOLDOUT).exists():
        with (folder / HOLDOUT).open() as f:
            rows = list(csv.DictReader(f))
        per_scenario = {k: np.array([float(r[k]) for r in rows]) for k in rows[0] if k != "scenario"}
        figs["holdout_before_after.png"] = plots.holdout_figure(per_scenario)
        if "comparison" in summary:
            figs["comparison.png"] = plots.comparison_figure(per_scenario, list(summary["comparison"]))
    if (folder / SCHEDULE).exists():
        figs["schedule.png"] = schedule_figure(_json(folder / SCHEDULE))
    return figs


def replot(folder: Path, fmt: str = "png", out_dir: Path | None = None, workers: int = 1) -> list[Path]:
    """Redraw the figures of ``folder`` (a run, sweep or tuning output) into ``out_dir`` (default the folder);
    the per-case figures in ``workers`` processes (``plots.encode_all``)."""
    folder = Path(folder)
    if fmt not in plots.FORMATS:
        raise StudyError(f"--format {fmt!r}: allowed {', '.join(plots.FORMATS)}")
    if not folder.is_dir():
        raise StudyError(f"plot {folder}: not a directory")
    if (folder / RUN_RECORD).exists():
        figs = study_figures(folder)
    elif (folder / "manifest.json").exists():
        figs = sweep_figures(folder)
    elif (folder / "history.csv").exists() or any(folder.glob("seed-*/history.csv")):
        figs = tune_figures(folder)
    elif (folder / "claims.md").exists():  # tdpa-jax claims
        figs = {"claims_map.png": plots.claims_map_figure(_json(folder / "summary.json"))}
    else:
        raise StudyError(f"plot {folder}: neither a study run (run.json), a sweep (manifest.json), a tuning "
                         f"(history.csv) nor a claims map (claims.md)")
    target = Path(out_dir) if out_dir is not None else folder
    check_out_dir(target)
    target.mkdir(parents=True, exist_ok=True)
    written = []
    for name, data in plots.encode_all(figs, fmt, workers).items():
        path = target / Path(name).with_suffix(f".{fmt}").name
        atomic_write(path, data)
        written.append(path)
    return written

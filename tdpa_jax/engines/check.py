"""``tdpa-jax check``: a batch regression check for users' CI.

Runs the sweep config's fixed scenario set (of any study kind with sweeps) in memory, compares every metric of every scenario with a
baseline file within the config's ``[check]`` tolerances (|now - baseline| <= atol + rtol |baseline|;
booleans exactly), prints one row per metric for its worst scenario, and returns 1 on any regression.
``--update-baseline`` writes the baseline instead.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..io.config import StudyError, check_writable_file
from ..io.storage import atomic_write, strict_json
from .sampling import SweepSpec

def _metrics(sweep: SweepSpec) -> list[str]:
    """The checked metrics: the config's ``check.metrics``, or its kind's defaults."""
    from .sweep import metric_names

    allowed = metric_names(sweep)
    names = sweep.check.metrics or list(sweep.study_kind().sweep.check_metrics)
    unknown = [m for m in names if m not in allowed]
    if unknown:
        raise StudyError(f"check.metrics: unknown metric(s) {unknown} for a '{sweep.kind}' sweep; allowed: {allowed}")
    return names


def load_baseline(path: Path, sweep: SweepSpec) -> dict:
    """Read and check a baseline before anything is compiled."""
    try:
        base = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise StudyError(f"--baseline {path}: not found (create it with --update-baseline)") from None
    except (IsADirectoryError, PermissionError, UnicodeDecodeError) as err:
        raise StudyError(f"--baseline {path}: not a readable baseline file ({type(err).__name__})") from None
    except json.JSONDecodeError as err:
        raise StudyError(f"--baseline {path}: not valid JSON: {err}") from None
    if not isinstance(base, dict) or not isinstance(base.get("metrics", {}), dict):
        raise StudyError(f"--baseline {path}: not a baseline (a JSON object with a 'metrics' object, as "
                         "--update-baseline writes)")
    metrics = base.get("metrics", {})
    for name in _metrics(sweep):
        if name not in metrics:
            raise StudyError(f"--baseline {path}: missing metric '{name}' (the config checks {_metrics(sweep)})")
        values = metrics[name]
        if not isinstance(values, list) or not all(v is None or isinstance(v, (int, float)) for v in values):
            raise StudyError(f"--baseline {path}: metric '{name}' must be a list of numbers, booleans or null")
        if len(values) != sweep.scenarios:
            raise StudyError(f"--baseline {path}: metric '{name}' has {len(values)} scenarios, the config {sweep.scenarios}")
    return base


def run_scenarios(sweep: SweepSpec, runner=None) -> dict[str, np.ndarray]:
    """Every scenario's table, in memory (``runner``: a ChunkRunner of this sweep to reuse its compilation)."""
    from .sweep import ChunkRunner

    size = min(sweep.scenarios, sweep.chunk_size)
    runner = ChunkRunner(sweep, chunk_size=size) if runner is None else runner
    parts = [runner.run(np.arange(s, min(s + size, sweep.scenarios))) for s in range(0, sweep.scenarios, size)]
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def compare(sweep: SweepSpec, baseline: dict, now: dict[str, np.ndarray]) -> list[dict]:
    rows = []
    for name in _metrics(sweep):
        base = np.asarray(baseline["metrics"][name])
        cur = np.asarray(now[name])
        if base.dtype == object:  # nulls: non-finite values in the baseline (strict JSON)
            base = np.asarray([np.nan if v is None else v for v in base], dtype=float)
        if base.dtype == bool or cur.dtype == bool:
            bad = base.astype(bool) != cur.astype(bool)
            dev, tol_txt = bad.astype(float), "exact"
        else:
            tol = sweep.check.per_metric.get(name, {})
            rtol, atol = tol.get("rtol", sweep.check.rtol), tol.get("atol", sweep.check.atol)
            base, cur = base.astype(float), cur.astype(float)
            both_nan = np.isnan(base) & np.isnan(cur)
            with np.errstate(invalid="ignore"):
                dev = np.where(both_nan, 0.0, np.abs(cur - base) / (atol + rtol * np.abs(base)))
            dev = np.where(np.isnan(dev), np.inf, dev)
            bad = dev > 1.0
            tol_txt = f"rtol {rtol:g}, atol {atol:g}"
        i = int(np.argmax(dev))
        rows.append({"metric": name, "scenario": i, "baseline": base[i].item(), "now": cur[i].item(),
                     "tolerance": tol_txt, "regressions": int(bad.sum()), "verdict": "REGRESSION" if bad.any() else "ok"})
    return rows


def format_table(rows: list[dict]) -> str:
    head = ["metric", "worst scenario", "baseline", "now", "tolerance", "verdict"]
    cells = [[r["metric"], str(r["scenario"]), f"{r['baseline']:.9g}", f"{r['now']:.9g}", r["tolerance"],
              r["verdict"] + (f" ({r['regressions']} scenarios)" if r["regressions"] else "")] for r in rows]
    widths = [max(len(h), *(len(c[j]) for c in cells)) for j, h in enumerate(head)]
    line = lambda cols: "  ".join(c.ljust(w) for c, w in zip(cols, widths))
    return "\n".join([line(head), line(["-" * w for w in widths])] + [line(c) for c in cells])


def run_check(sweep: SweepSpec, baseline_path: Path, update: bool = False, out=print, runner=None) -> int:
    """A regression check: run the sweep's scenarios and compare every metric with the baseline file
    within the config's ``[check]`` tolerances (``update``: write the baseline instead). Returns the exit
    status of ``tdpa-jax check``: 0 when everything agrees, 1 with a report (to ``out``) otherwise;
    ``runner``: a sweep ChunkRunner to reuse its compiled program.

    Example::

        >>> import tdpa_jax
        >>> sweep = tdpa_jax.load_sweep("mc-1dof-stability", quick=True,
        ...                             overrides=tdpa_jax.parse_overrides(["scenarios=32", "sim.duration=0.5"]))
        >>> tdpa_jax.run_check(sweep, "baseline.json", update=True, out=lambda line: None)
        0
        >>> tdpa_jax.run_check(sweep, "baseline.json", out=lambda line: None)  # the same code: no change
        0
    """
    metrics = _metrics(sweep)
    if update:
        check_writable_file(Path(baseline_path), "--baseline")  # before anything is computed
    baseline = None if update else load_baseline(baseline_path, sweep)
    now = run_scenarios(sweep, runner)
    if update:
        data = {"config": sweep.name, "config_hash": sweep.config_hash(), "scenarios": sweep.scenarios,
                "metrics": {m: now[m].tolist() for m in metrics}}
        atomic_write(Path(baseline_path), strict_json(data, indent=1))
        out(f"wrote baseline for {sweep.scenarios} scenarios x {len(metrics)} metrics to {baseline_path}")
        return 0
    if baseline.get("config_hash") != sweep.config_hash():
        out(f"note: the baseline was written for config hash {baseline.get('config_hash')}, this config is {sweep.config_hash()}")
    rows = compare(sweep, baseline, now)
    out(format_table(rows))
    failed = [r["metric"] for r in rows if r["verdict"] != "ok"]
    out(f"check {sweep.name}: {'FAILED: ' + ', '.join(failed) if failed else 'all metrics within tolerance'}")
    return 1 if failed else 0

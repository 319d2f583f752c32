"""The study-kind interface: what a kind declares so that every engine (run, sweep, check) serves it.

A kind is one module in ``tdpa_jax/kinds/`` that builds a ``StudyKind`` and is listed in
``kinds.registry``. The engines know kinds only through this interface:

- ``parse(raw, file_names) -> spec``: a TOML table -> a validated study spec (StudyError naming the field);
- ``run(spec, out_dir, figures, progress) -> result``: the study runner (summary.json, tables, figures);
- ``case_model`` / ``sim_model``: the pydantic models of one case and of ``[sim]``; the sweepable case
  fields are the case model's dotted leaves (``case_fields``);
- ``sweep``: a ``SweepSupport`` (how a chunk of sampled scenarios becomes one compiled, batched
  rollout and its table), or None where the kind has no sweeps;
- ``mjx``: the kind compiles MJX programs (the CLI switches XLA fusion off on CPU-only machines);
- ``cpu_lapack_call``: where its rollout calls batched LAPACK factorisations on a CPU, the most scenarios a call
  may take without jaxlib 0.10 fanning any of them out over its thread pool, which can stall (a sweep runs its
  CPU chunks in calls of this size; a test holds it below ``engines.sweep.lapack_fanout_batch`` of the rollout).

Nothing here imports jax: the CLI reads a study's kind and sets its flags before jax is imported.
"""
from __future__ import annotations

import difflib
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, NamedTuple

from ..io.config import StudyError


# The SAM kinds' rollouts factorise with LAPACK on a CPU; the largest of their kernels (a 13x13 triangular solve of
# 7 right-hand sides, 1183 FLOP a matrix by jaxlib's estimate) fans out from a batch of 170 (``cpu_lapack_call``)
SAM_CPU_LAPACK_CALL = 128


def compiling_line(mjx: bool, what: str = "") -> str:
    """The progress line before a compilation: what to expect (an MJX kind compiles for minutes on a CPU)."""
    expect = "MJX: 1-3 min on a CPU, about 1 min on a GPU; " if mjx else ""
    return f"compiling{what} ({expect}kept in the compilation cache: a rerun skips most of it)..."


def dotted_leaves(d: dict, prefix: str = ""):
    """(dotted name, value) of every leaf of a nested dict (``{"a": {"b": 1}}`` -> ``("a.b", 1)``)."""
    for key, val in d.items():
        if isinstance(val, dict):
            yield from dotted_leaves(val, f"{prefix}{key}.")
        else:
            yield f"{prefix}{key}", val


class SweepReport(NamedTuple):
    """What a sweep's summary.json and figures show for a kind (column names of its results table)."""

    quantiles: tuple[str, ...]  # summary.json quantiles
    worst: tuple[tuple[str, bool], ...]  # (column, ascending): the five worst scenarios by id
    maps: Mapping[str, tuple[tuple[str, str], ...]]  # figure name -> ((column, label), ...) over the two axes
    fractions: Mapping[str, Callable[[Any], float]] = {}  # summary.json key -> f(results DataFrame)


class Loop(NamedTuple):
    """A kind's compiled loop as the tuner sees it: its static config and, for the SE(3) loop, the
    slave model of one scenario's params (``make_slave(params)``, inside the trace); None otherwise."""

    config: Any
    make_slave: Callable | None = None


class ChunkProgram(NamedTuple):
    """A sweep's chunks for one kind: how sampled values become parameters and a batched rollout."""

    params: Callable  # (values: dotted name -> array, raw channel keys (forward, backward)) -> numpy Params, every leaf batched
    rollout: Callable  # in_axes -> (params -> Summary), the vmapped rollout of one batch
    steps: int  # time steps a scenario
    check_size: Callable  # (per-device batch, itemsize or None) -> None, or StudyError naming chunk_size
    loop: Loop  # what the tuner differentiates
    identity: Any = None  # what rollout closes over beyond the sweep's config and this package (io.trace_cache: model digests)


class TuneSupport(NamedTuple):
    """How ``tdpa-jax tune`` tunes a kind's gains (``tune``).

    ``tunables``: name -> "convergent" (a compensator gain, 2 sigmoid(theta) in (0, 2), (3.49)) or
    "positive" (softplus(theta)); ``objective(loop, params, gains, weights, segment, unroll) -> (J, terms)``:
    one scenario with the gains set, differentiable (``scanning.checkpointed_scan`` with ``segment`` and
    ``unroll``), ``weights`` the config's
    ``[objective]``; ``trajectory(loop, params, gains)``: one scenario's recorded rollout (field -> array) with the exact
    law; ``figure({label: trajectory}, title) -> matplotlib Figure``; ``relaxation``: the loop has a smooth PC relaxation
    (``optimizer.temperature``); ``rotation``: the objective has rotational drift terms; ``configure(loop,
    tuned names) -> loop``: the loop's static switches for what is tuned (a "schedule" tunable, an array
    of parameters inside (3.49) by its own construction, needs its branch of the loop compiled in);
    ``schedule_inputs(trajectory, params) -> {tunable: {feature: value}}``: typical physical values of
    each schedule's inputs along one recorded run (core.schedule.FEATURES), where the kind has schedules."""

    tunables: Mapping[str, str]
    objective: Callable
    trajectory: Callable
    figure: Callable
    relaxation: bool = False
    rotation: bool = False
    configure: Callable = lambda loop, names: loop
    schedule_inputs: Callable | None = None


def energy_verdicts():
    """(verdicts, their names) of the teleoperation loops: finite, passive, stable, the slave termination."""
    from ..core import verdicts

    return verdicts.verdicts, verdicts.VERDICTS


@dataclass(frozen=True)
class SweepSupport:
    """How a kind runs in ``tdpa-jax sweep`` / ``check``.

    ``program(sweep, study)``: the ChunkProgram of a sweep (``study`` is the kind's validated one-case
    study of the sweep's sim and defaults; built once a sweep, so it may cache per-model work; the SE(3)
    kinds' also take ``vectorise=False``, their case-by-case reference path);
    ``metrics``: the Summary fields kept in the results table, in order (the verdicts are added; a test
    holds them to the loop's Summary);
    ``check_metrics``: ``check``'s default metrics; ``static_fields``: case fields that change the
    compiled structure, {name: why} (a sweep rejects them); ``requires``: {swept field: (field,
    value)} where a swept field acts only when another has a value (K needs compensator = "gain");
    ``verdicts() -> (verdicts(summary) -> {name: per-scenario array}, names)``: the verdict columns of
    the results table (a function, so that the kind imports no jax before the CLI has set its flags;
    default the teleoperation loops' energy verdicts, ``core.verdicts``). Every boolean verdict gets a
    ``fraction_<name>`` in summary.json."""

    program: Callable
    metrics: tuple[str, ...]
    check_metrics: tuple[str, ...]
    report: SweepReport
    static_fields: Mapping[str, str] = field(default_factory=dict)
    requires: Mapping[str, tuple[str, str]] = field(default_factory=dict)
    categorical: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    verdicts: Callable = energy_verdicts



@dataclass(frozen=True)
class StudyKind:
    name: str
    summary: str
    parse: Callable  # (raw dict, file_names: bool) -> spec
    run: Callable  # (spec, out_dir | None, figures, progress) -> result dict
    case_model: type
    sim_model: type
    sweep: SweepSupport | None = None
    tune: TuneSupport | None = None
    mjx: bool = False
    cpu_lapack_call: int | None = None  # the rollout's LAPACK calls fan out on a CPU beyond this batch (engines.sweep.lapack_fanout_batch)
    figures: Callable | None = None  # (study, summary rows, trajectories) -> {file name: Figure}: `tdpa-jax plot`

    def case_fields(self) -> list[str]:
        """The dotted case fields a sweep may set (not the name, nor the seed: a sweep draws the keys)."""
        return sorted(k for k, _ in dotted_leaves(self.case_model().model_dump()) if k not in ("name", "seed"))

    def check_field(self, name: str, where: str):
        """StudyError naming ``name`` and the kind's closest fields when it is not one of its case fields."""
        fields = self.case_fields()
        if name in fields:
            return
        close = difflib.get_close_matches(name, fields, n=5, cutoff=0.5)
        hint = f"closest: {', '.join(close)}; " if close else ""
        raise StudyError(f"{where}: unknown parameter '{name}' for a '{self.name}' study ({hint}all fields: {', '.join(fields)})")

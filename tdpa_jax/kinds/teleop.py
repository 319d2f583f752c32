"""The Euclidean teleoperation kind (``kind = "teleop"``, the default): 1-DoF rotary and 3-DoF
translational devices in the P-F loop of ``teleop`` (chapter 3). Spec: ``config.StudySpec``; runner:
``study.run_study``; sweeps through the column conversion of ``scenario`` (vectorised numpy, so a
chunk of 10^5 scenarios is built in well under a second)."""
from __future__ import annotations

import numpy as np

from .. import config
from ..config import COMPENSATORS, LOSS_MODELS, CaseSpec, SimSpec
from .base import ChunkProgram, StudyKind, SweepReport, SweepSupport
CATEGORICAL = {"compensator": COMPENSATORS, "channel.forward.loss_model": LOSS_MODELS,
               "channel.backward.loss_model": LOSS_MODELS}
RANDOM_CHANNEL_KEYS = ("loss", "jitter", "p_good_to_bad", "p_bad_to_good")


def _parse(raw: dict, file_names: bool = True):
    return config.parse_study(raw, file_names)


def _run(study, out_dir, figures=True, progress=print):
    from ..study import run_study

    return run_study(study, out_dir, figures=figures, progress=progress)


def swept_random_channel(sweep) -> bool:
    """Whether a sweep draws loss or jitter (then the per-packet draws stay on, whatever its base)."""
    return any(key in name for name in sweep.params for key in RANDOM_CHANNEL_KEYS)


def sweep_loop_config(sweep, study=None, **overrides):
    """The LoopConfig of a sweep's rollouts. The base case may have a deterministic channel while the
    swept parameters are not: the per-packet draws stay on whenever loss or jitter is swept."""
    from ..sampling import sweep_study
    from ..scenario import loop_config

    cfg = loop_config(study if study is not None else sweep_study(sweep), **overrides)
    return cfg._replace(random_channel=True) if swept_random_channel(sweep) else cfg


def sweep_columns(sweep, values: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Columns for ``scenario.batch_params``: the base case broadcast, the swept values set."""
    from .. import scenario

    n = sweep.sim.dof
    batch = len(next(iter(values.values()))) if values else 1
    base = scenario.case_columns([sweep.base_case()], n)
    cols = {k: np.repeat(v, batch, axis=0) for k, v in base.items()}
    for name, vals in values.items():
        if name in CATEGORICAL:
            cols[name] = np.array([CATEGORICAL[name].index(v) for v in vals])
        elif name == "K":
            cols[name] = np.asarray(vals, float)
        else:
            v = np.asarray(vals, float)
            shape = cols[name].shape
            cols[name] = v if v.ndim == len(shape) else np.broadcast_to(v.reshape(v.shape + (1,) * (len(shape) - v.ndim)), shape).copy()
    return cols


def _program(sweep, study) -> ChunkProgram:
    from .. import scenario, sizes, teleop

    cfg = sweep_loop_config(sweep, study, record_every=0)
    base = sweep.base_case().channel.forward
    trace = len(base.delay_trace_ms) * max(1, round(base.trace_dt / sweep.sim.dt)) + 1

    def rollout(axes):
        return lambda params: teleop.batched_rollout(cfg, params, axes)[0]

    def check_size(batch, itemsize):
        sizes.check_batch(batch, cfg.steps, cfg.max_delay_steps + 1, cfg.dof + cfg.energy_dim + 1, 0, 0, trace,
                          "chunk_size", itemsize=itemsize)

    def params(values, keys):
        return scenario.batch_params(sweep_columns(sweep, values), sweep.sim, keys)

    return ChunkProgram(params, rollout, cfg.steps, check_size)


SUMMARY_METRICS = (
    "drift_final", "drift_max", "drift_rms", "tracking_rms", "peak_slave_force", "peak_master_force", "energy_injected",
    "min_passivity_margin", "pc_fraction_master", "pc_fraction_slave", "energy_throughput", "energy_budget", "peak_stored_energy",
    "slave_termination_margin", "slave_termination_received", "spring_sampling_energy", "finite",
)

KIND = StudyKind(
    name="teleop",
    summary="Euclidean P-F teleoperation: 1-DoF rotary or 3-DoF translational devices, wall (chapter 3)",
    parse=_parse, run=_run, case_model=CaseSpec, sim_model=SimSpec,
    sweep=SweepSupport(
        program=_program, metrics=SUMMARY_METRICS,
        check_metrics=("drift_final", "drift_max", "drift_rms", "tracking_rms", "peak_slave_force", "peak_master_force",
                       "energy_injected", "min_passivity_margin", "pc_fraction_master", "pc_fraction_slave", "passive",
                       "finite", "stable", "slave_termination_active", "slave_termination_margin", "peak_stored_energy"),
        report=SweepReport(
            quantiles=("drift_final", "drift_max", "drift_rms", "peak_slave_force", "peak_master_force", "tracking_rms"),
            worst=(("min_passivity_margin", True), ("drift_rms", False), ("peak_slave_force", False)),
            maps={"drift_force_map.png": (("drift_rms", "drift RMS"), ("peak_slave_force", "peak slave force"))}),
        requires={"K": ("compensator", "gain")},
        categorical=CATEGORICAL,
    ),
)

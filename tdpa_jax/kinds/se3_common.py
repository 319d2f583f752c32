"""What the SE(3) teleoperation kinds share in the engines (``cartesian-teleop``, ``sam-teleop``): a
sweep chunk is a list of validated cases (the kind's own case model, so every range check of a study
applies to every scenario), converted by the kind's ``case_params`` and stacked; the channel of the
whole chunk goes through the Euclidean column conversion at once."""
from __future__ import annotations

import numpy as np

from ..config import LOSS_MODELS, channel_is_random
from .base import ChunkProgram, SweepReport, SweepSupport

STATIC_FIELDS = {
    "pc": "the PO-PC construction (coupled or concatenated) is compiled into the loop",
    "master_filter.enabled": "the master filter is compiled into the loop or left out",
}
REQUIRES = {"k_R": ("compensator", "se3"), "K_T": ("compensator", "se3")}
CATEGORICAL = {"compensator": ("none", "se3"), "pc": ("coupled", "concatenated"),
               "channel.forward.loss_model": LOSS_MODELS, "channel.backward.loss_model": LOSS_MODELS}

SUMMARY_METRICS = (
    "pos_drift_final", "rot_drift_final", "pos_drift_max", "rot_drift_max", "peak_force_master", "peak_torque_master",
    "peak_force_slave", "peak_torque_slave", "min_passivity_margin", "energy_throughput", "energy_pc_master",
    "energy_pc_slave", "pc_fraction_master", "pc_fraction_slave", "pc_onset_rate_master", "master_wrench_rate_rms",
    "slave_feasible_fraction", "energy_budget", "peak_stored_energy", "slave_termination_margin",
    "slave_termination_received", "spring_sampling_energy", "finite",
)
CHECK_METRICS = ("pos_drift_final", "rot_drift_final", "pos_drift_max", "rot_drift_max", "peak_force_master",
                 "peak_torque_master", "peak_force_slave", "peak_torque_slave", "min_passivity_margin",
                 "pc_fraction_master", "pc_fraction_slave", "energy_pc_master", "energy_pc_slave", "passive", "finite",
                 "stable", "slave_termination_active", "slave_termination_margin", "peak_stored_energy")
REPORT = SweepReport(
    quantiles=("pos_drift_final", "rot_drift_final", "pos_drift_max", "peak_force_slave", "peak_torque_slave",
               "peak_force_master", "master_wrench_rate_rms"),
    worst=(("min_passivity_margin", True), ("pos_drift_final", False), ("peak_force_slave", False)),
    maps={"drift_force_map.png": (("pos_drift_final", "final position drift |p_E| [m]"),
                                  ("peak_force_slave", "peak slave force [N]"))})


def _with(tree: dict, dotted_name: str, value) -> dict:
    """``tree`` with the leaf at ``dotted_name`` replaced; only the dicts on its path are copied (the rest
    is shared: validation reads it, nothing writes it, and a deep copy a scenario cost 10 ms)."""
    head, _, rest = dotted_name.partition(".")
    return {**tree, head: _with(tree.get(head, {}), rest, value) if rest else value}


def scenario_cases(case_model, defaults: dict, values: dict[str, np.ndarray], batch: int) -> list:
    """The validated case of every scenario: the sweep's defaults with its sampled values set."""
    columns = {name: np.asarray(vals).tolist() for name, vals in values.items()}  # numpy -> python, once
    cases = []
    for i in range(batch):
        merged = defaults
        for name, vals in columns.items():
            merged = _with(merged, name, vals[i])
        cases.append(case_model.model_validate(_with(merged, "name", f"scenario{i}")))
    return cases


def stack(trees: list):
    """Per-scenario parameter trees -> one tree with every leaf batched (numpy)."""
    import jax

    return jax.tree.map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *trees)


def program(sweep, study, case_builder, make_slave) -> ChunkProgram:
    """The ChunkProgram of an SE(3) kind: ``case_builder(study) -> (per_case(i, case, forward, backward),
    model)``; ``make_slave(model)`` the slave of ``se3_teleop.batched_rollout``."""
    from .. import se3_study, se3_teleop, sizes
    from .teleop import swept_random_channel

    base = study.cases[0]
    per_case, model = case_builder(study)
    random = channel_is_random(se3_study.channel_case(base)) or swept_random_channel(sweep)
    cfg = se3_study.loop_config(study, base.pc, base.master_filter.enabled, random, record_every=0)
    make_case_slave = make_slave(model)  # params -> the slave model inside the trace
    trace = len(base.channel.forward.delay_trace_ms) * max(1, round(base.channel.forward.trace_dt / study.sim.dt)) + 1

    def params(values, keys):
        batch = len(keys[0])
        cases = scenario_cases(type(base), sweep.defaults, values, batch)
        forward, backward = se3_study.channels([se3_study.channel_case(c) for c in cases], study.sim, keys)
        pick = lambda tree, i: type(tree)(*(np.asarray(leaf)[i] for leaf in tree))
        return stack([per_case(i, c, pick(forward, i), pick(backward, i)) for i, c in enumerate(cases)])

    def rollout(axes):
        batched = se3_teleop.batched_rollout(make_case_slave, cfg, axes)
        return lambda p: batched(p)[0]

    def check_size(batch, itemsize):
        sizes.check_batch(batch, cfg.steps, cfg.max_delay_steps + 1, 6 + (1 if cfg.coupled else 6) + 1, 0, 0, trace,
                          "chunk_size", itemsize=itemsize)

    return ChunkProgram(params, rollout, cfg.steps, check_size)


def sweep_support(case_builder, make_slave, metrics=SUMMARY_METRICS, report=REPORT) -> SweepSupport:
    return SweepSupport(
        program=lambda sweep, study: program(sweep, study, case_builder, make_slave),
        metrics=metrics, check_metrics=CHECK_METRICS, report=report,
        static_fields=STATIC_FIELDS, requires=REQUIRES, categorical=CATEGORICAL)

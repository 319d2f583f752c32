"""What the SE(3) teleoperation kinds share in the engines (``cartesian-teleop``, ``sam-teleop``): a
sweep chunk is a list of validated cases (the kind's own case model, so every range check of a study
applies to every scenario), converted by the kind's ``case_params`` and stacked; the channel of the
whole chunk goes through the Euclidean column conversion at once."""
from __future__ import annotations

import numpy as np

from ..io.config import LOSS_MODELS, channel_is_random
from .base import ChunkProgram, Loop, SweepReport, SweepSupport, TuneSupport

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
    "slave_feasible_fraction", "thrust_saturated_fraction", "torque_saturated_fraction", "actuator_limit_excess",
    "peak_force_env", "saturation_fraction_master", "saturation_fraction_slave", "energy_budget", "peak_stored_energy",
    "slave_termination_margin", "slave_termination_received", "spring_sampling_energy", "finite",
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


def _replace(tree, path: tuple[str, ...], value):
    """A NamedTuple tree with the leaf at ``path`` (attribute names) replaced."""
    head, *rest = path
    return tree._replace(**{head: _replace(getattr(tree, head), tuple(rest), value) if rest else value})


def _scalars(column) -> np.ndarray | None:
    """A sampled column as floats, or None where it holds lists or matrices (those take the slow path)."""
    column = np.asarray(column)
    return column.astype(float) if column.ndim == 1 and column.dtype.kind in "fiub" else None


# Case fields whose effect on the parameters is one leaf, set for a whole chunk at once: field ->
# parameter path (the kinds add their slave's). ``compensator``, ``k_R``, ``K_T`` and the channel are
# handled together in ``vectorised_params``; any other swept field takes the per-scenario path.
LEAF_FIELDS = {
    "twist_feedforward": ("slave_pd", "twist_feedforward"),
    "operator.k_v": ("operator", "k_v"), "operator.k_w": ("operator", "k_w"),
    "wall.stiffness": ("wall", "stiffness"), "wall.damping": ("wall", "damping"),
}


def _paths(path_or_paths) -> tuple:
    """A leaf field's parameter paths: one path (a tuple of names) or several (a tuple of such tuples)."""
    return path_or_paths if isinstance(path_or_paths[0], tuple) else (path_or_paths,)


def _row(tree, i: int):
    """Scenario i of a NamedTuple of batched leaves (a chunk's ChannelParams)."""
    return type(tree)(*(np.asarray(leaf)[i] for leaf in tree))


def _channel_field(name: str) -> bool:
    return name in ("rtt_ms", "loss") or (name.startswith("channel.") and not name.endswith(("delay_trace_ms", "trace_dt")))


def vectorised_params(base_params, base_case, sim, values: dict, keys, leaf_fields: dict):
    """The chunk's parameters without a per-scenario case: the base case's parameters broadcast, the
    swept leaves set as columns. None when a swept field is not one of these (``leaf_fields``, the
    gains, the channel) or holds non-scalar values; the per-scenario path then builds them, and a test
    holds both paths to the same parameters."""
    import jax

    from . import scenario, se3_study

    batch = len(keys[0])
    columns = {}
    for name, column in values.items():
        categorical = name == "compensator" or name.endswith("loss_model")
        col = np.asarray(column) if categorical else _scalars(column)
        if col is None or not (name in leaf_fields or name in ("compensator", "k_R", "K_T") or _channel_field(name)):
            return None
        columns[name] = col
    params = jax.tree.map(lambda leaf: np.repeat(np.asarray(leaf)[None], batch, axis=0), base_params)
    for name, path in leaf_fields.items():
        if name in columns:
            for one_path in _paths(path):
                leaf = np.asarray(getattr_path(params, one_path))
                params = _replace(params, one_path, np.broadcast_to(
                    columns[name].reshape((batch,) + (1,) * (leaf.ndim - 1)), leaf.shape).astype(leaf.dtype))
    if base_case.loss is not None and any(name.endswith(".loss") for name in columns):
        return None  # the base's `loss` shorthand overrides a swept channel loss: as channel_case does it
    if {"compensator", "k_R", "K_T"} & set(columns):
        if "K_T" not in columns and np.ndim(base_case.K_T) > 0:
            return None  # a per-axis base K_T with a swept compensator: the per-scenario path
        se3 = columns.get("compensator", np.full(batch, base_case.compensator)) == "se3"
        k_R = columns.get("k_R", np.full(batch, float(base_case.k_R)))
        K_T = columns.get("K_T", np.full(batch, float(np.asarray(base_case.K_T, float).ravel()[0])))
        params = params._replace(k_rot=np.where(se3, k_R, 0.0),
                                 K_trans=np.where(se3, K_T, 0.0)[:, None, None] * np.eye(3))
    # the channel of every scenario through the Euclidean column conversion (as se3_study.channels)
    cols = {k: np.repeat(v, batch, axis=0) for k, v in scenario.case_columns([se3_study.channel_case(base_case)], 1).items()}
    for name, col in sorted(columns.items(), key=lambda item: item[0] == "loss"):  # the shorthand overrides, as in channel_case
        targets = ([f"channel.{d}.loss" for d in ("forward", "backward")] if name == "loss" else [name])
        for target in targets if _channel_field(name) else []:
            cols[target] = (scenario.category_codes(col, LOSS_MODELS) if target.endswith("loss_model") else col)
    return params._replace(forward=scenario.channel_params(cols, "forward", keys[0], sim),
                           backward=scenario.channel_params(cols, "backward", keys[1], sim))


def getattr_path(tree, path: tuple[str, ...]):
    for name in path:
        tree = getattr(tree, name)
    return tree


def program(sweep, study, case_builder, make_slave, leaf_fields=LEAF_FIELDS, vectorise=True) -> ChunkProgram:
    """The ChunkProgram of an SE(3) kind: ``case_builder(study) -> (per_case(i, case, forward, backward),
    model)``; ``make_slave(model)`` the slave of ``se3_teleop.batched_rollout``; ``leaf_fields`` the
    kind's one-leaf fields (``vectorised_params``; ``vectorise=False`` always builds case by case)."""
    from ..io import sizes
    from ..loops import se3_teleop
    from . import scenario, se3_study
    from .teleop import swept_random_channel

    base = study.cases[0]
    per_case, model = case_builder(study)
    random = channel_is_random(se3_study.channel_case(base)) or swept_random_channel(sweep)
    cfg = se3_study.loop_config(study, base.pc, base.master_filter.enabled, random, record_every=0)
    make_case_slave = make_slave(model)  # params -> the slave model inside the trace
    trace = sizes.delay_trace_steps(base.channel.forward, study.sim.dt)
    base_forward, base_backward = se3_study.channels([se3_study.channel_case(base)], study.sim)
    base_params = per_case(0, base, _row(base_forward, 0), _row(base_backward, 0))

    def params(values, keys):
        batch = len(keys[0])
        fast = vectorised_params(base_params, base, study.sim, values, keys, leaf_fields) if vectorise else None
        if fast is not None:
            return fast
        cases = scenario.scenario_cases(type(base), sweep.defaults, values, batch)
        forward, backward = se3_study.channels([se3_study.channel_case(c) for c in cases], study.sim, keys)
        return scenario.stack([per_case(i, c, _row(forward, i), _row(backward, i)) for i, c in enumerate(cases)])

    def rollout(axes):
        batched = se3_teleop.batched_rollout(make_case_slave, cfg, axes)
        return lambda p: batched(p)[0]

    def check_size(batch, itemsize):
        sizes.check_batch(batch, cfg.steps, cfg.max_delay_steps + 1, 6 + (1 if cfg.coupled else 6) + 1, 0, 0, trace,
                          "chunk_size", itemsize=itemsize)

    from ..io.trace_cache import models_identity

    return ChunkProgram(params, rollout, cfg.steps, check_size, Loop(cfg, make_case_slave), models_identity(model))


# ----------------------------------------------------------------------------- tuning
# the SE(3) compensator's learned schedules: tunable -> the params field (and the config switch) of se3_teleop
SCHEDULE_FIELDS = {"k_R_schedule": "schedule_rot", "K_T_schedule": "schedule_trans"}


def with_gains(params, gains: dict, leaf_fields: dict):
    """One scenario's params with tuned gains set: k_R, K_T (scalar, K_T I_3) of (3.39)-(3.40), and
    slave gains by their case-field names (``leaf_fields``: field -> parameter path(s))."""
    import jax.numpy as jnp

    for name, value in gains.items():
        if name == "k_R":
            params = params._replace(k_rot=jnp.asarray(value, params.k_rot.dtype))
        elif name == "K_T":
            params = params._replace(K_trans=value * jnp.eye(3, dtype=params.K_trans.dtype))
        elif name in SCHEDULE_FIELDS:  # a learned schedule's parameters (core.schedule)
            params = params._replace(**{SCHEDULE_FIELDS[name]: value})
        else:
            for path in _paths(leaf_fields[name]):
                leaf = getattr_path(params, path)
                params = _replace(params, path, jnp.broadcast_to(value, jnp.shape(leaf)).astype(jnp.result_type(leaf)))
    return params


def loop_objective(slave, config, params, weights, segment: int | None = None, unroll: int = 1):
    """(J, terms) of one scenario of the SE(3) loop: drift rms and final (position [m] and rotation
    angle [rad] of g_E (3.36)), smooth peaks of the slave and master forces and of the slave force rate,
    passivity: J = w_rms rms|p_E| + w_final |p_E(T)| + w_rot_rms rms|phi_E| + w_rot_final |phi_E(T)|
    + w_peak (P_p(|f_s|) + P_p(|f_m|)) + w_rate P_p(|df_s/dt|) + w_passivity max(-min margin, 0).
    ``segment`` and ``unroll``: ``scanning.checkpointed_scan``'s."""
    import jax.numpy as jnp

    from ..core import drift, lie
    from ..loops import se3_teleop
    from ..core.numerics import root, smooth_peak, step_fraction
    from ..core.scanning import checkpointed_scan

    p = weights.peak_power
    zero = jnp.zeros((), params.K_trans.dtype)

    def smooth_norm_p(f):  # |f|^p with a finite gradient at f = 0
        return (jnp.sum(f ** 2) + 1e-30) ** (p / 2)

    def body(carry):
        state, acc_pos, acc_rot, acc_fs, acc_fm, acc_rate, previous = carry
        state, out = se3_teleop.step(slave, config, params, state)
        g_E = out.drift_now  # g_E (3.36) after this step, as the loop computed it
        force = out.wrench_slave[3:]
        return (state, acc_pos + jnp.sum(g_E.p ** 2), acc_rot + jnp.sum(lie.so3_log(g_E.R) ** 2),
                acc_fs + smooth_norm_p(force), acc_fm + smooth_norm_p(out.wrench_master[3:]),
                acc_rate + smooth_norm_p((force - previous) / config.dt), force), None

    start = (se3_teleop.init(slave, config, params), zero, zero, zero, zero, zero, jnp.zeros(3, zero.dtype))
    state, acc_pos, acc_rot, acc_fs, acc_fm, acc_rate, _ = checkpointed_scan(body, start, config.steps, segment,
                                                                                unroll=unroll)
    n = float(config.steps)
    g_E = drift.se3_drift(state.g_delayed, state.g_ref)
    terms = {
        "drift_rms": root(acc_pos / n), "drift_final": root(jnp.sum(g_E.p ** 2)),
        "rot_drift_rms": root(acc_rot / n), "rot_drift_final": root(jnp.sum(lie.so3_log(g_E.R) ** 2)),
        "force_peak": smooth_peak(acc_fs, n, p, eps=0.0) + smooth_peak(acc_fm, n, p, eps=0.0),  # acc > 0 already
        "force_rate": smooth_peak(acc_rate, n, p, eps=0.0),
        "passivity": jnp.maximum(-state.metrics.min_passivity_margin, 0.0),
    }
    J = sum(getattr(weights, k) * v for k, v in terms.items())
    # reported beside the weighted terms (the policy comparison of a tuning, comparison.md)
    terms.update(peak_force_slave=state.metrics.peak_force_slave, peak_force_master=state.metrics.peak_force_master,
                 min_passivity_margin=state.metrics.min_passivity_margin,
                 pc_fraction_master=step_fraction(state.metrics.pc_steps_master, n, state.metrics.min_passivity_margin),
                 pc_fraction_slave=step_fraction(state.metrics.pc_steps_slave, n, state.metrics.min_passivity_margin))
    return J, terms


def _recorded_rollout(loop, params):
    from ..loops import se3_teleop

    return se3_teleop.rollout(loop.make_slave(params), loop.config, params)[2]


def tune_support(leaf_fields: dict, slave_tunables: tuple[str, ...]) -> TuneSupport:
    """k_R and K_T (convergent, (3.49)) and the slave's gains ``slave_tunables`` (positive), by field name."""
    def objective(loop, params, gains, weights, segment=None, unroll=1):
        params = with_gains(params, gains, leaf_fields)
        return loop_objective(loop.make_slave(params), loop.config, params, weights, segment, unroll)

    def trajectory(loop, params, gains):
        import jax

        out = jax.jit(_recorded_rollout, static_argnums=0)(loop, with_gains(params, gains, leaf_fields))
        return {k: np.asarray(v) for k, v in out._asdict().items() if k not in ("drift_prev", "drift_now")}

    def figure(traces, title):
        from ..io import plots

        return plots.se3_before_after_figure(traces, title)

    def configure(loop, names):  # the learned schedules' branches compiled in where they are tuned
        return loop._replace(config=loop.config._replace(**{SCHEDULE_FIELDS[k]: True for k in names if k in SCHEDULE_FIELDS}))

    return TuneSupport(tunables={"k_R": "convergent", "K_T": "convergent", **dict.fromkeys(SCHEDULE_FIELDS, "schedule"),
                                 **{k: "positive" for k in slave_tunables}},
                       objective=objective, trajectory=trajectory, figure=figure, rotation=True, configure=configure,
                       schedule_inputs=schedule_inputs)


def schedule_inputs(trajectory, params) -> dict:
    """Typical values of the SE(3) schedules' inputs along a recorded run, per tunable: the medians of
    |phi_E| (k_R) or |p_E| (K_T), of the slave PO's residual and of the master force, and the forward
    channel's nominal delay in steps."""
    from ..core import schedule

    common = {"energy": float(np.median(trajectory["margin_slave"])),
              "force": float(np.median(np.linalg.norm(trajectory["wrench_master"][:, 3:], axis=-1))),
              "delay": schedule.nominal_age(params.forward)}
    return {"k_R_schedule": {"drift": float(np.median(trajectory["rot_drift"])), **common},
            "K_T_schedule": {"drift": float(np.median(trajectory["pos_drift"])), **common}}


def sweep_support(case_builder, make_slave, slave_leaf_fields, metrics=SUMMARY_METRICS, report=REPORT,
                  per_case_fields: tuple[str, ...] = ()) -> SweepSupport:
    """``slave_leaf_fields``: the kind's one-leaf fields, a dict or a function of the study returning one
    (where a field lands depends on the study: the SAM's plant); ``per_case_fields``: fields of
    LEAF_FIELDS that this kind converts case by case (they are not one leaf)."""
    def leaf_fields(study) -> dict:
        slave = slave_leaf_fields(study) if callable(slave_leaf_fields) else slave_leaf_fields
        return {k: v for k, v in {**LEAF_FIELDS, **slave}.items() if k not in per_case_fields}

    return SweepSupport(
        program=lambda sweep, study, vectorise=True: program(sweep, study, case_builder, make_slave, leaf_fields(study),
                                                             vectorise),
        metrics=metrics, check_metrics=CHECK_METRICS, report=report,
        static_fields=STATIC_FIELDS, requires=REQUIRES, categorical=CATEGORICAL)

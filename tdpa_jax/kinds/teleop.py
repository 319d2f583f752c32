"""The Euclidean teleoperation kind (``kind = "teleop"``, the default): 1-DoF rotary and 3-DoF
translational devices in the P-F loop of ``teleop`` (chapter 3). Spec: ``config.StudySpec``; runner:
``study.run_study``; sweeps through the column conversion of ``scenario`` (vectorised numpy, so a
chunk of 10^5 scenarios is built in well under a second)."""
from __future__ import annotations

import numpy as np

from ..io import config
from ..io.config import COMPENSATORS, LOSS_MODELS, CaseSpec, SimSpec
from .base import ChunkProgram, Loop, StudyKind, SweepReport, SweepSupport, TuneSupport
CATEGORICAL = {"compensator": COMPENSATORS, "channel.forward.loss_model": LOSS_MODELS,
               "channel.backward.loss_model": LOSS_MODELS}
RANDOM_CHANNEL_KEYS = ("loss", "jitter", "p_good_to_bad", "p_bad_to_good")


def _parse(raw: dict, file_names: bool = True):
    return config.parse_study(raw, file_names)


def _run(study, out_dir, figures=True, progress=print):
    from .euclidean_study import run_study

    return run_study(study, out_dir, figures=figures, progress=progress)


def swept_random_channel(sweep) -> bool:
    """Whether a sweep draws loss or jitter (then the per-packet draws stay on, whatever its base)."""
    return any(key in name for name in sweep.params for key in RANDOM_CHANNEL_KEYS)


def sweep_loop_config(sweep, study, **overrides):
    """The LoopConfig of a sweep's rollouts (``study``: the sweep's one-case study, ``sampling.sweep_study``).
    The base case may have a deterministic channel while the swept parameters are not: the per-packet
    draws stay on whenever loss or jitter is swept, and the human-like operator whenever one of its fields is."""
    from .scenario import loop_config

    cfg = loop_config(study, **overrides)
    cfg = cfg._replace(random_channel=True) if swept_random_channel(sweep) else cfg
    return cfg._replace(human_operator=True) if any(name.startswith("operator.human") for name in sweep.params) else cfg


def sweep_columns(sweep, values: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Columns for ``scenario.batch_params``: the base case broadcast, the swept values set."""
    from . import scenario

    n = sweep.sim.dof
    batch = len(next(iter(values.values()))) if values else 1
    base = scenario.case_columns([sweep.base_case()], n)
    cols = {k: np.repeat(v, batch, axis=0) for k, v in base.items()}
    for name, vals in values.items():
        if name in CATEGORICAL:
            cols[name] = scenario.category_codes(vals, CATEGORICAL[name])
        elif name == "K":
            cols[name] = np.asarray(vals, float)
        else:
            v = np.asarray(vals, float)
            shape = cols[name].shape
            cols[name] = v if v.ndim == len(shape) else np.broadcast_to(v.reshape(v.shape + (1,) * (len(shape) - v.ndim)), shape).copy()
    return cols


def _program(sweep, study) -> ChunkProgram:
    from . import scenario
    from ..io import sizes
    from ..loops import teleop

    cfg = sweep_loop_config(sweep, study, record_every=0)
    trace = sizes.delay_trace_steps(sweep.base_case().channel.forward, sweep.sim.dt)

    def rollout(axes):
        return lambda params: teleop.batched_rollout(cfg, params, axes)[0]

    def check_size(batch, itemsize):
        sizes.check_batch(batch, cfg.steps, cfg.max_delay_steps + 1, cfg.dof + cfg.energy_dim + 1, 0, 0, trace,
                          "chunk_size", itemsize=itemsize)

    def params(values, keys):
        return scenario.batch_params(sweep_columns(sweep, values), sweep.sim, keys)

    return ChunkProgram(params, rollout, cfg.steps, check_size, Loop(cfg))


# ----------------------------------------------------------------------------- tuning
TUNABLES = {"K": "convergent", "slave_kp": "positive", "slave_kd": "positive",
            "K_schedule": "schedule"}  # core.schedule: K(k) learned from the loop's signals, in (0, 2)


def _configure(loop, names):
    """The loop with the learned schedule's branch compiled in when ``K_schedule`` is tuned."""
    return loop._replace(config=loop.config._replace(gain_schedule=True)) if "K_schedule" in names else loop


def apply_gains(params, gains: dict, dof: int):
    """Params with the tuned gains set on every scenario (batched leaves keep their batch axis):
    K as comp_gain = K I (the gain-K law (3.32), whatever compensator was sampled), the slave PD; a
    K_schedule's parameters as comp_schedule (used where the loop's config has gain_schedule)."""
    import jax.numpy as jnp

    if "K_schedule" in gains:
        params = params._replace(comp_schedule=gains["K_schedule"])

    if "K" in gains:
        eye = jnp.eye(dof, dtype=params.comp_gain.dtype)
        params = params._replace(comp_gain=jnp.broadcast_to(gains["K"] * eye, params.comp_gain.shape))
    pd = params.slave_pd
    if "slave_kp" in gains:
        pd = pd._replace(stiffness=jnp.broadcast_to(gains["slave_kp"], pd.stiffness.shape).astype(pd.stiffness.dtype))
    if "slave_kd" in gains:
        pd = pd._replace(damping=jnp.broadcast_to(gains["slave_kd"], pd.damping.shape).astype(pd.damping.dtype))
    return params._replace(slave_pd=pd)


def objective(config, params, weights, segment=None, unroll=1):
    """(J, terms) of one scenario; differentiable (checkpointed scan), exact law when config.pc_temperature == 0.
    ``segment`` and ``unroll``: ``scanning.checkpointed_scan``'s.

    J = w_rms drift_rms + w_final |drift_final| + w_peak (P_p(F_s) + P_p(F_m)) + w_rate P_p(dF_s/dt)
    + w_passivity max(-min margin, 0) with P_p a smooth peak (``numerics.smooth_peak``, p = peak_power)."""
    import jax.numpy as jnp

    from ..loops import teleop
    from ..core.numerics import root, smooth_peak
    from ..core.scanning import checkpointed_scan

    p, dt = weights.peak_power, params.dt
    zero = jnp.zeros((), params.x0.dtype)

    def body(carry):
        state, acc_slave, acc_master, acc_rate, previous = carry
        state, out = teleop.step(config, state, params)
        power = lambda x: jnp.sum((x * x) ** (p / 2))  # noqa: E731  |x|^p summed over DoFs, smooth at 0
        rate = (out.force_slave - previous) / dt
        return (state, acc_slave + power(out.force_slave), acc_master + power(out.force_master),
                acc_rate + power(rate), out.force_slave), None

    start = (teleop.init(config, params), zero, zero, zero, jnp.zeros_like(params.x0))
    state, acc_slave, acc_master, acc_rate, _ = checkpointed_scan(body, start, config.steps, segment, unroll=unroll)
    s = teleop.summarize(state, config.steps)
    n = float(config.steps)
    terms = {
        "drift_rms": root(state.metrics.drift_sq_sum / n),
        "drift_final": root(jnp.sum(state.drift ** 2)),
        "force_peak": smooth_peak(acc_slave, n, p) + smooth_peak(acc_master, n, p),
        "force_rate": smooth_peak(acc_rate, n, p),
        "passivity": jnp.maximum(-s.min_passivity_margin, 0.0),
    }
    J = sum(getattr(weights, k) * v for k, v in terms.items())
    # reported beside the weighted terms (the policy comparison of a tuning, comparison.md)
    terms.update(peak_slave_force=s.peak_slave_force, peak_master_force=s.peak_master_force,
                 min_passivity_margin=s.min_passivity_margin, pc_fraction_master=s.pc_fraction_master,
                 pc_fraction_slave=s.pc_fraction_slave, energy_injected=s.energy_injected)
    return J, terms


def _tune_objective(loop, params, gains, weights, segment=None, unroll=1):
    return objective(loop.config, apply_gains(params, gains, loop.config.dof), weights, segment, unroll)


def _trajectory(loop, params, gains):
    import jax

    from ..loops import teleop

    params = apply_gains(params, gains, loop.config.dof)
    out = jax.jit(teleop.rollout, static_argnums=0)(loop.config, params)[2]
    return {k: np.asarray(v) for k, v in out._asdict().items()}


def _schedule_inputs(trajectory, params):
    """Typical values of core.schedule's inputs along a recorded run (per tunable): the medians of |x_err|_max, the
    slave PO's residual and |F_m|_max, and the forward channel's nominal delay in steps (the received
    sample's age without loss)."""
    size = lambda x: np.abs(np.asarray(x)).reshape(len(x), -1).max(axis=1)  # noqa: E731
    residual = np.asarray(trajectory["margin_slave"]).reshape(len(trajectory["margin_slave"]), -1).sum(axis=1)
    from ..core import schedule

    return {"K_schedule": {"drift": float(np.median(size(trajectory["drift"]))), "energy": float(np.median(residual)),
                           "force": float(np.median(size(trajectory["force_master"]))),
                           "delay": schedule.nominal_age(params.forward)}}


def _study_figures(study, rows, traj):
    from .euclidean_study import figures_of_study

    return figures_of_study(study, rows, traj)


def _figure(traces, title):
    from ..io import plots

    return plots.before_after_figure(traces, title)


SUMMARY_METRICS = (
    "drift_final", "drift_max", "drift_rms", "tracking_rms", "peak_slave_force", "peak_master_force", "energy_injected",
    "min_passivity_margin", "pc_fraction_master", "pc_fraction_slave", "energy_throughput", "energy_budget", "peak_stored_energy",
    "slave_termination_margin", "slave_termination_received", "spring_sampling_energy", "finite",
    "contact_count", "contact_onset_trend", "contact_operator_force_trend", "slave_vibration_rms",
    "saturation_fraction_master", "saturation_fraction_slave",
)  # every scalar field of teleop.Summary (the per-contact arrays are a study's, euclidean_study.CONTACT_LISTS)

KIND = StudyKind(
    name="teleop",
    summary="Euclidean P-F teleoperation: 1-DoF rotary or 3-DoF translational devices, wall (chapter 3)",
    parse=_parse, run=_run, case_model=CaseSpec, sim_model=SimSpec, figures=_study_figures,
    sweep=SweepSupport(
        program=_program, metrics=SUMMARY_METRICS,
        check_metrics=("drift_final", "drift_max", "drift_rms", "tracking_rms", "peak_slave_force", "peak_master_force",
                       "energy_injected", "min_passivity_margin", "pc_fraction_master", "pc_fraction_slave", "passive",
                       "finite", "stable", "slave_termination_active", "slave_termination_margin", "peak_stored_energy"),
        report=SweepReport(
            quantiles=("drift_final", "drift_max", "drift_rms", "peak_slave_force", "peak_master_force", "tracking_rms"),
            worst=(("min_passivity_margin", True), ("drift_rms", False), ("peak_slave_force", False)),
            maps={"drift_force_map.png": (("drift_rms", "drift RMS [rad or m]"),
                                          ("peak_slave_force", "peak slave force [N m or N]"))}),
        requires={"K": ("compensator", "gain")},
        categorical=CATEGORICAL,
    ),
    tune=TuneSupport(tunables=TUNABLES, objective=_tune_objective, trajectory=_trajectory, figure=_figure, relaxation=True,
                     configure=_configure, schedule_inputs=_schedule_inputs),
)

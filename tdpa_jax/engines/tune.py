"""Gradient-based tuning of compensator and controller gains with optax: ``tdpa-jax tune CONFIG --out DIR``.

A tuning config (TOML) names the task and its scenarios as two sweeps (the keys of sweep configs:
``base``, ``scenarios``, ``seed``, ``sim``, ``defaults``, ``params``): ``[train]`` for the gradient and
``[holdout]`` (other delays and losses) for validation; ``[tune]`` the parameters and their start
values; ``[objective]`` the weights; ``[optimizer]`` the optax optimiser by name and its schedule.

Any study kind with tunable gains (``kinds.base.TuneSupport``) is tuned the same way; the kind of
``[train].base`` decides. Each gain is reparametrised so that every iterate is valid:
  teleop (1-DoF/3-DoF, ``kinds.teleop``):
    K          the gain-K compensator (3.32), comp_gain = K I; K = 2 sigmoid(theta) in (0, 2) (3.49)
    slave_kp   slave PD stiffness, softplus(theta) > 0;  slave_kd  slave PD damping, softplus > 0
  cartesian-teleop, sam-teleop (``kinds.se3_common``):
    k_R, K_T   the SE(3) compensator (3.39)-(3.40) (K_T I_3), 2 sigmoid(theta) in (0, 2) (3.49)
    slave.k_v, slave.k_w   the slave's Cartesian PD (4.16) stiffnesses (for the SAM also the
               whole-body controller's), softplus;  SAM: slave.K_m, slave.K_d10 the null-space task (4.19)
Every training scenario uses the tuned values (a sampled compensator type "none" is overridden).

Objective per scenario, averaged over the batch (weights from ``[objective]``):
  w_rms drift_rms + w_final |drift_final| + w_peak (P_p(F_s) + P_p(F_m)) + w_rate P_p(dF_s/dt)
  + w_passivity max(-min margin, 0),   P_p(x) = (mean_k |x_k|^p)^(1/p), a smooth peak (p = ``peak_power``);
  the SE(3) kinds' drift is |p_E| [m], plus rot_drift_rms and rot_drift_final [per rad] of angle(R_E).
``[quick]`` (``tdpa-jax tune --quick``): fewer scenarios, shorter windows, fewer iterations.
Training differentiates the rollout with the exact PC law by default, by forward mode for up to three
gains (one tangent per gain, a forward's memory) or by reverse mode through ``scanning.checkpointed_scan``
(memory ~ sqrt(T) carries), ``optimizer.gradient`` (``gradient_fn``). Its gradient is the exact derivative between
switching events (the PC law is continuous in W) and matched central differences on the wall task at
0.5 s and 2 s horizons, but at 6 s it was 2960 against a finite difference of -121: the closed loop's
sensitivity grows over long horizons. So train on short windows (``[train].sim.duration``, 2 s in the
built-in config) and validate on the full horizon (``[holdout]``): the initial and the tuned gains are
evaluated with the exact law on both sets. A smooth relaxation of the PC switch is available
(``optimizer.temperature``, ``passivity.pc_gain``) but made matters worse on this task.

Outputs in DIR: ``checkpoint.npz`` (parameters, optimiser state, history; written atomically every
``checkpoint_every`` iterations: a killed run resumes where it stopped and ends where an
uninterrupted one would), ``summary.json`` (before/after on train and holdout), ``history.csv``,
``tuning.png`` (loss and gain trajectories) and ``before_after.png`` (one held-out scenario).
"""
from __future__ import annotations

import csv
import hashlib
import io
import json
import re
import time
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import Field, ValidationError

from ..io.config import NonNeg, Pos, StudyError, _format, _Strict, check_out_dir, load_config
from ..kinds import KINDS
from ..kinds.teleop import apply_gains, objective  # noqa: F401  (the 1-DoF/3-DoF objective, as before kinds)
from ..io.storage import atomic_write, strict_json

BUILTIN_DIR = Path(__file__).resolve().parent.parent / "studies" / "tune"
THETA_LIMIT = 30.0  # |theta| clip: K stays in [2 sigmoid(-30), 2 sigmoid(30)], strictly inside (0, 2)
FORWARD_MODE_MAX_GAINS = 3  # ``gradient_fn``: forward mode up to this many tuned gains (bench/RESULTS.md)
# compensator gains, 2 sigmoid(theta) in (0, 2) (3.49); every other tunable softplus: as the kinds declare them
CONVERGENT_GAINS = tuple(sorted({name for kind in KINDS.values() if kind.tune is not None
                                 for name, constraint in kind.tune.tunables.items() if constraint == "convergent"}))
# learned gain schedules (core.schedule): an array of parameters, started at a constant gain in (0, 2)
SCHEDULES = tuple(sorted({name for kind in KINDS.values() if kind.tune is not None
                          for name, constraint in kind.tune.tunables.items() if constraint == "schedule"}))


class ObjectiveSpec(_Strict):
    drift_rms: NonNeg = 100.0  # per m (per rad for the rotary 1-DoF task); SE(3) kinds: the position drift |p_E|
    drift_final: NonNeg = 100.0  # per m (rad) of the drift at the end of the window
    rot_drift_rms: NonNeg = 0.0  # per rad of rotation drift angle(R_E): SE(3) kinds only
    rot_drift_final: NonNeg = 0.0  # per rad, at the end of the window
    force_peak: NonNeg = 0.01  # per N, slave + master smooth peaks
    force_rate: NonNeg = 0.0  # per N/s
    passivity: NonNeg = 1000.0  # per J of negative margin
    peak_power: Annotated[float, Field(ge=2.0, le=64.0)] = 8.0  # p of the smooth peak (mean |f|^p)^(1/p)


MAX_UNROLL = 64  # reverse mode's steps a loop iteration at most (optimizer.unroll, tune_se3.tune_gains)


class OptimizerSpec(_Strict):
    name: str = "adam"  # any optax optimiser taking learning_rate
    learning_rate: Pos = 0.1  # of the unconstrained parameters theta
    schedule: Literal["constant", "cosine", "exponential", "warmup_cosine"] = "constant"  # of the learning rate
    steps: Annotated[int, Field(ge=1)] = 50  # iterations
    clip_norm: Pos | None = 1.0  # global gradient-norm clipping (of the batch mean)
    # per-scenario clipping to r x the batch median |gradient| (per parameter) before averaging: the closed loop's
    # sensitivity explodes in a few scenarios now and then (gradients 1e3 x the median), which steered Adam at random
    robust_clip: NonNeg = 3.0  # 0: off
    temperature: NonNeg = 0.0  # J: 0 trains with the exact PC law (recommended, see the module docstring)
    checkpoint_every: Annotated[int, Field(ge=1)] = 5  # iterations between checkpoints (a rerun resumes)
    # reverse mode through ``scanning.checkpointed_scan``: 0 keeps every step's residuals (fastest; 3.6 GB for 20 s x 1024)
    segment: Annotated[int, Field(ge=0)] | None = None  # steps between checkpoints; default: least memory; 0: none
    # reverse mode's scan unrolled this many steps a loop iteration: on a GPU, where a batch of 1024 is bound by kernel
    # launches, segment = 0 and unroll = 8 took 2.3x a forward on an H200 (unroll 1: 4.2x); on a CPU it is slower
    unroll: Annotated[int, Field(ge=1, le=MAX_UNROLL)] = 1  # reverse mode's steps a loop iteration; 8 with segment = 0 on a GPU
    # how the gradient is computed (``gradient_fn``): forward mode, one tangent per tuned gain (1.4-1.7x a forward
    # for one gain, 1.7-2.2x for three, a forward's memory); reverse mode 4-8x whatever the count of gains (2.3x
    # with segment = 0 and unroll = 8 on an H200)
    gradient: Literal["auto", "forward", "reverse"] = "auto"  # auto: forward up to FORWARD_MODE_MAX_GAINS gains
    # independent runs, run k on training scenarios drawn with train.seed + k (the held-out set is shared): the
    # spread of the tuned gains over them says how much the result depends on which scenarios were drawn
    training_seeds: Annotated[int, Field(ge=1, le=64)] = 1  # independent runs; summary.json reports their spread


class QuickTuneSpec(_Strict):
    """``tdpa-jax tune --quick``: a small variant (fewer scenarios, shorter windows, fewer iterations)."""

    train_scenarios: Annotated[int, Field(ge=1)] | None = None  # --quick: fewer training scenarios
    holdout_scenarios: Annotated[int, Field(ge=1)] | None = None
    train_duration: Pos | None = None  # s: shorter windows
    holdout_duration: Pos | None = None  # s
    steps: Annotated[int, Field(ge=1)] | None = None  # fewer iterations


class TuneSpec(_Strict):
    name: str
    description: str = ""
    train: dict  # a sweep config (sweep.md): the training scenarios
    holdout: dict  # a sweep config: the held-out scenarios, judged with the exact PC law
    tune: dict[str, float]  # gain -> start value (the kind's tunable gains; K, k_R, K_T in (0, 2))
    # a number for a schedule is that constant gain, exactly; gains not named stay at their start values
    compare: dict[str, dict[str, float]] = {}  # label -> gains ([tune]'s names): held-out beside initial and tuned
    objective: ObjectiveSpec = ObjectiveSpec()
    optimizer: OptimizerSpec = OptimizerSpec()
    quick: QuickTuneSpec = QuickTuneSpec()

    def config_hash(self) -> str:
        return hashlib.sha256(json.dumps(self.model_dump(), sort_keys=True).encode()).hexdigest()[:16]


RANGES = {"convergent": "in (0, 2) (3.49)", "positive": "> 0",
          "schedule": "in (0, 2) (3.49): the constant gain the schedule starts from"}


def _sweep(raw: dict, which: str, name: str, base_dir):
    from .sampling import parse_sweep

    try:
        sweep = parse_sweep({"name": f"{name}-{which}", **raw}, base_dir)
    except StudyError as err:
        raise StudyError(f"[{which}]: {err}") from None
    if sweep.study_kind().tune is None:
        raise StudyError(f"[{which}]: field 'base': '{sweep.kind}' studies have no tunable gains")
    return sweep


def _quick_raw(raw: dict, which: str, scenarios, duration) -> dict:
    raw = dict(raw)
    if scenarios:
        raw["scenarios"] = scenarios
    if duration:
        raw["sim"] = {**raw.get("sim", {}), "duration": duration}
    return raw


def _is_optimiser(fn) -> bool:
    """An optax function that builds an optimiser from a learning rate (``chain`` and friends do not)."""
    import inspect

    if not callable(fn):
        return False
    try:
        return "learning_rate" in inspect.signature(fn).parameters
    except (TypeError, ValueError):
        return False


def parse_tune(raw: dict, base_dir: Path | None = None, quick: bool = False):
    """(TuneSpec, train SweepSpec, holdout SweepSpec); every check before anything compiles.
    ``quick``: the config's ``[quick]`` variant."""
    try:
        spec = TuneSpec.model_validate(raw)
    except ValidationError as err:
        raise StudyError("invalid tuning config:\n  " + "\n  ".join(_format(err, ""))) from None
    if quick:
        q = spec.quick
        if q == QuickTuneSpec():  # --quick would silently run the whole tuning
            raise StudyError(f"field 'quick': --quick runs the config's small variant, but '{spec.name}' has no "
                             f"[quick] table; add one (any of {', '.join(QuickTuneSpec.model_fields)}) or leave "
                             "--quick out")
        spec = spec.model_copy(update={
            "train": _quick_raw(spec.train, "train", q.train_scenarios, q.train_duration),
            "holdout": _quick_raw(spec.holdout, "holdout", q.holdout_scenarios, q.holdout_duration),
            "optimizer": spec.optimizer.model_copy(update={"steps": q.steps} if q.steps else {})})
    train = _sweep(spec.train, "train", spec.name, base_dir)
    holdout = _sweep(spec.holdout, "holdout", spec.name, base_dir)
    if holdout.kind != train.kind:
        raise StudyError(f"field 'holdout.base': a '{holdout.kind}' study, train's is a '{train.kind}' study")
    support = train.study_kind().tune
    if not spec.tune:
        raise StudyError(f"field 'tune': name at least one parameter ({', '.join(support.tunables)})")
    for key, value in spec.tune.items():
        if key not in support.tunables:
            raise StudyError(f"field 'tune.{key}': not a tunable parameter of '{train.kind}' studies; allowed: "
                             f"{', '.join(support.tunables)}")
        _check_gain(f"tune.{key}", "start value", value, support.tunables[key])
    for label, gains in spec.compare.items():
        # holdout.csv's columns are <policy>_<term>, and the terms are read off the initial_ columns
        if not COMPARE_LABEL.fullmatch(label) or label in ("initial", "tuned") or label.startswith("initial_"):
            raise StudyError(f"field 'compare.{label}': a policy label is letters, digits and _ (not 'initial' or "
                             "'tuned', the names of the tuning's own gains, nor starting with 'initial_'), 1 to 40 "
                             "characters")
        for key, value in gains.items():
            if key not in spec.tune:
                raise StudyError(f"field 'compare.{label}.{key}': not a tuned gain; allowed: {', '.join(spec.tune)}")
            _check_gain(f"compare.{label}.{key}", "value", value, support.tunables[key])
    schedules = [key for key in spec.tune if support.tunables[key] == "schedule"]
    if schedules and spec.optimizer.training_seeds > 1:
        raise StudyError(f"field 'optimizer.training_seeds': {spec.optimizer.training_seeds} runs, but "
                         f"'tune.{schedules[0]}' is a schedule (an array of parameters with no median): allowed 1")
    if getattr(train.sim, "plant", None) == "mujoco" and \
            resolved_gradient_mode(spec.optimizer.gradient, parameter_count(spec)) == "reverse":
        raise StudyError("field 'optimizer.gradient': reverse mode cannot differentiate MuJoCo's constraint solver (a "
                         "while loop in every step of train.sim.plant = 'mujoco'); allowed: 'forward', or 'auto' with at "
                         f"most {FORWARD_MODE_MAX_GAINS} tuned parameters (or train.sim.plant = 'controller-model')")
    if not support.rotation:
        for key in ("rot_drift_rms", "rot_drift_final"):
            if getattr(spec.objective, key):
                raise StudyError(f"field 'objective.{key}': weighs the rotation drift of the SE(3) kinds; a "
                                 f"'{train.kind}' study has none (allowed: 0)")
    if spec.optimizer.temperature and not support.relaxation:
        raise StudyError(f"field 'optimizer.temperature': '{train.kind}' studies have no smooth PC relaxation "
                         "(allowed: 0, the exact law)")
    import optax

    if not _is_optimiser(getattr(optax, spec.optimizer.name, None)):
        raise StudyError(f"field 'optimizer.name': {spec.optimizer.name!r} is not an optax optimiser taking a "
                         "learning_rate (e.g. adam, adamw, sgd, lion, rmsprop)")
    for key in ("dt", "dof", "pc"):  # the durations may differ: train on short windows
        if getattr(train.sim, key, None) != getattr(holdout.sim, key, None):
            raise StudyError(f"field 'holdout.sim.{key}': must equal train's ({getattr(train.sim, key)})")
    return spec, train, holdout


COMPARE_LABEL = re.compile(r"[A-Za-z0-9_]{1,40}")  # a holdout.csv column prefix: <label>_<term>


def _check_gain(field: str, what: str, value, constraint: str):
    convergent = constraint in ("convergent", "schedule")
    if not np.isfinite(value) or value <= 0 or (convergent and value >= 2):
        raise StudyError(f"field '{field}': {what} {value} must be {RANGES[constraint]}")


def builtin_tunes() -> dict[str, Path]:
    return {p.stem: p for p in sorted(BUILTIN_DIR.glob("*.toml"))}


def load_tune(path_or_name: str, quick: bool = False, overrides: dict | None = None):
    """(spec, train, holdout) of a tuning TOML path or built-in name; ``overrides`` (the CLI's ``--set``,
    ``config.parse_overrides``) are merged over its table before validation.

    Example::

        >>> import tdpa_jax
        >>> spec, train, holdout = tdpa_jax.load_tune("tune-1dof-wall", quick=True)
        >>> spec.tune, train.base, holdout.base
        ({'K': 0.0025}, 'ch3-1dof-wall', 'ch3-1dof-wall')
    """
    return load_config(path_or_name, builtin_tunes(), "tuning config",
                       lambda raw, folder: parse_tune(raw, folder, quick), overrides)


# ------------------------------------------------------------------ parameters and objective
def to_unconstrained(values: dict[str, float], exactly_constant: bool = False) -> dict:
    """theta from gain values (inverse of ``constrain``); a schedule's start value K gives the parameters
    of a schedule that is K everywhere to first order (``schedule.constant``), or exactly (no hidden
    weights: a constant policy to compare with)."""
    from ..core import schedule

    out = {}
    for key, v in values.items():
        if key in SCHEDULES:
            out[key] = schedule.constant(float(v), spread=0.0 if exactly_constant else schedule.SPREAD)
        else:
            out[key] = float(np.log(v / (2.0 - v))) if key in CONVERGENT_GAINS else float(v + np.log(-np.expm1(-v)))
    return out


def summary_gains(gains: dict) -> dict[str, float]:
    """One number a tuned gain, for the history and the figures: a schedule by its K at rest (no drift,
    no stored energy, no force, no delay; the whole function is in summary.json's ``tuned_schedules``)."""
    from ..core import schedule

    at_rest = schedule.features(np.zeros(1), np.zeros(1), np.zeros(1), 0.0)
    return {k: float(schedule.gain(v, at_rest)) if k in SCHEDULES else float(v) for k, v in gains.items()}


def constrain(theta: dict):
    """Gain values from theta: K, k_R, K_T = 2 sigmoid (in (0, 2), (3.49)), controller gains softplus (> 0).
    (Every kind's "convergent" tunables are these three names, ``kinds.base.TuneSupport``.)"""
    import jax
    import jax.numpy as jnp

    out = {}
    for key, t in theta.items():
        if key in SCHEDULES:  # the schedule keeps itself inside (3.49) (core.schedule.gain)
            out[key] = t
            continue
        t = jnp.clip(t, -THETA_LIMIT, THETA_LIMIT)
        out[key] = 2.0 * jax.nn.sigmoid(t) if key in CONVERGENT_GAINS else jax.nn.softplus(t)
    return out


def parameter_count(spec) -> int:
    """The tuned parameters' count: one a constant gain, a schedule's every knot."""
    return sum(int(np.size(v)) for v in to_unconstrained(spec.tune).values())


def resolved_gradient_mode(mode: str, n_gains: int) -> str:
    """"forward" or "reverse" for ``optimizer.gradient`` = mode with n_gains tuned gains."""
    if mode not in ("auto", "forward", "reverse"):
        raise ValueError(f"gradient = {mode!r}: allowed values 'auto', 'forward', 'reverse'")
    if mode == "auto":
        return "forward" if n_gains <= FORWARD_MODE_MAX_GAINS else "reverse"
    return mode


def gradient_fn(fn, mode: str, n_gains: int):
    """``jax.value_and_grad(fn, has_aux=True)`` for ``fn(theta, *args) -> (J, aux)``, theta a dict of scalars.

    mode "reverse": reverse mode (through ``scanning.checkpointed_scan``: the outer pass, a segment replay
    and the backward pass). mode "forward": the same derivative by forward mode, one jvp per gain,
    vmapped over the tangents so the primal rollout runs once; no backward pass and no stored residuals,
    so it costs a fraction of a forward per gain on top of the forward (measured: 1.4-1.45x a forward for
    one gain, 1.74x for three, reverse 5.5x on a CPU; 1.71x, 2.17x and 8.3x on an H100) and a forward's
    memory. "auto": forward up to ``FORWARD_MODE_MAX_GAINS`` gains (what the tuners have: K, slave_kp, slave_kd; k_R, K_T), else
    reverse. Both give the exact derivative of the rollout between PC switching events."""
    import jax
    from jax.flatten_util import ravel_pytree

    if resolved_gradient_mode(mode, n_gains) == "reverse":
        return jax.value_and_grad(fn, has_aux=True)

    def value_and_grad(theta, *args):
        flat, unravel = ravel_pytree(theta)

        def with_value(x):
            J, aux = fn(unravel(x), *args)
            return J, (J, aux)

        dJ, (J, aux) = jax.jacfwd(with_value, has_aux=True)(flat)
        return (J, aux), unravel(dJ)

    return value_and_grad


def in_groups(fn, group: int | None, batch: int):
    """``fn(theta, params)`` vmapped over the ``batch`` scenarios (params' leading axis), or with ``group`` below
    ``batch`` mapped over groups of at most that many (``lax.map``; the same per-scenario results): on a CPU whose
    batched LAPACK kernels fan out over a larger batch and can wait for each other for ever (``sweep.fanning_lapack``)."""
    import jax

    if group is None or group >= batch:
        return jax.vmap(fn, in_axes=(None, 0))
    return lambda theta, params: jax.lax.map(lambda one: fn(theta, one), params, batch_size=group)


class Problem:
    """The compiled pieces of one tuning config, for any kind with ``TuneSupport``: the training loss and
    gradient, and exact-law evaluations on the training and held-out scenarios.

    The scenarios are arguments of the compiled programs, not constants inside them, so another draw of
    the training scenarios (``with_training``, a training seed) runs the same programs; and the gains are
    made strongly typed before each call, so a Python float start and the optimiser's arrays share one
    compilation (a weakly typed scalar is another program to jit)."""

    def __init__(self, spec: TuneSpec, train, holdout, group: int | None = None):
        """``group``: the most scenarios a batched call takes (default: below a CPU's LAPACK fan-out,
        ``lapack_groups``; elsewhere all of them)."""
        import jax
        import jax.numpy as jnp

        from .sampling import sweep_study

        kind = train.study_kind()
        self.spec, self.kind, support = spec, kind, kind.tune
        self.train_sweep, self.holdout_sweep = train, holdout
        n_parameters = parameter_count(spec)
        self.gradient_mode = resolved_gradient_mode(spec.optimizer.gradient, n_parameters)
        programs = [kind.sweep.program(sweep, sweep_study(sweep)) for sweep in (train, holdout)]
        self.train_params, self.holdout_params = (self._params(sw, pr) for sw, pr in zip((train, holdout), programs))
        exact, held_out = (support.configure(program.loop, tuple(spec.tune)) for program in programs)
        training = exact._replace(config=exact.config._replace(pc_temperature=float(spec.optimizer.temperature))) \
            if support.relaxation else exact
        self.training_config, self.exact_config, self.holdout_config = training.config, exact.config, held_out.config
        self.holdout_loop, self.dof = held_out, getattr(exact.config, "dof", None)
        self.support = support
        weights = spec.objective
        # checkpoints only where reverse mode stores residuals: forward mode and the evaluations run a plain
        # scan (segment 0), which also spares them the memory-optimal segment's trace of the step's vjp
        training_segment = spec.optimizer.segment if self.gradient_mode == "reverse" else 0
        training_unroll = spec.optimizer.unroll if self.gradient_mode == "reverse" else 1

        def one_on(loop, segment=0, unroll=1):
            return lambda theta, prm: support.objective(loop, prm, constrain(theta), weights, segment, unroll)

        gradient = gradient_fn(one_on(training, training_segment, training_unroll), self.gradient_mode, n_parameters)
        self.groups = (group, group) if group else self.lapack_groups(gradient)  # (evaluations, gradient)

        def batch_loss(theta, params, loop, batch):
            """Mean objective, and every term per scenario with the scenario's objective beside them."""
            J, terms = in_groups(one_on(loop), self.groups[0], batch)(theta, params)
            return jnp.mean(J), {**terms, "objective": J}

        robust = spec.optimizer.robust_clip

        def value_and_grad(theta, params):
            """Mean objective and its gradient from per-scenario gradients; with ``robust_clip`` r, each
            scenario's gradient is clipped per parameter to r x the median |gradient| over the batch first."""
            (J, terms), grads = in_groups(gradient, self.groups[1], train.scenarios)(theta, params)
            if robust:  # per parameter: the median over the scenarios (axis 0; a schedule has many parameters)
                bounds = {k: robust * jnp.median(jnp.abs(g), axis=0) for k, g in grads.items()}
                grads = {k: jnp.clip(g, -bounds[k], bounds[k]) for k, g in grads.items()}
            return (jnp.mean(J), terms), {k: jnp.mean(g, axis=0) for k, g in grads.items()}

        self._value_and_grad = jax.jit(value_and_grad)
        self._evaluate_train = jax.jit(lambda th, prm: batch_loss(th, prm, exact, train.scenarios))
        self._evaluate_holdout = jax.jit(lambda th, prm: batch_loss(th, prm, held_out, holdout.scenarios))

    def lapack_groups(self, gradient) -> tuple[int | None, int | None]:
        """(evaluations, gradient): the most scenarios a batched call takes where the kind's LAPACK kernels could
        stall this CPU (``sweep.fanning_lapack``, a kind with ``cpu_lapack_call``): that size for the evaluations
        (the kind's rollout), and below the fan-out of the gradient's own program, traced for one scenario (forward
        mode batches the kernels over the tangents: a SAM tuning of two gains fans out from ~46 scenarios, not
        170); (None, None) elsewhere."""
        import jax

        from .sweep import fanning_lapack, lapack_fanout_batch

        if self.kind.cpu_lapack_call is None or not fanning_lapack(jax.local_devices()):
            return None, None
        one = jax.tree.map(lambda x: x[0], self.train_params)
        theta = _strongly_typed(to_unconstrained(self.spec.tune))
        fanout = lapack_fanout_batch(jax.make_jaxpr(gradient)(theta, one).jaxpr)
        return self.kind.cpu_lapack_call, None if fanout is None else max(1, fanout - 1)

    def value_and_grad(self, theta):
        """((mean training objective, per-scenario terms), gradient) at theta (the training law)."""
        return self._value_and_grad(_strongly_typed(theta), self.train_params)

    def evaluate_train(self, theta):
        """(mean objective, per-scenario terms) on the training scenarios with the exact law."""
        return self._evaluate_train(_strongly_typed(theta), self.train_params)

    def evaluate_holdout(self, theta):
        """(mean objective, per-scenario terms) on the held-out scenarios with the exact law."""
        return self._evaluate_holdout(_strongly_typed(theta), self.holdout_params)

    def with_training(self, train) -> "Problem":
        """The same compiled programs on another draw of the training sweep (a different ``seed``, nothing
        else changed: the loop and the shapes are the same, so nothing is traced or compiled again)."""
        import copy

        from .sampling import sweep_study

        if train.model_copy(update={"seed": self.train_sweep.seed}) != self.train_sweep:
            raise ValueError("Problem.with_training: the training sweep may differ only in its seed")
        other = copy.copy(self)
        other.train_sweep = train
        other.train_params = self._params(train, self.kind.sweep.program(train, sweep_study(train)))
        return other

    @staticmethod
    def _params(sweep, program):
        import jax

        from ..kinds import scenario
        from .sampling import sample

        values, keys = sample(sweep, np.arange(sweep.scenarios))
        return jax.tree.map(lambda x: scenario._as_jnp(np.asarray(x)), program.params(values, keys))


def _strongly_typed(theta):
    """theta with every leaf a strongly typed array of its own dtype: ``jnp.asarray(0.5)`` is weakly typed, and
    jit compiles a weak and a strong scalar of the same dtype as two programs."""
    import jax
    import jax.numpy as jnp

    return jax.tree.map(lambda x: jnp.asarray(x, dtype=jnp.result_type(x)), theta)


def optimizer(spec: OptimizerSpec):
    import optax

    lr, n = spec.learning_rate, spec.steps
    schedule = {"constant": lambda: lr,
                "cosine": lambda: optax.cosine_decay_schedule(lr, n),
                "exponential": lambda: optax.exponential_decay(lr, n, 0.1),
                "warmup_cosine": lambda: optax.warmup_cosine_decay_schedule(0.0, lr, max(1, n // 10), n)}[spec.schedule]()
    opt = getattr(optax, spec.name)(learning_rate=schedule)
    return optax.chain(optax.clip_by_global_norm(spec.clip_norm), opt) if spec.clip_norm else opt


# ------------------------------------------------------------------ checkpoints
def run_hash(spec: TuneSpec) -> str:
    """The checkpoint's hash: the config and the float type the run computes in (``--precision``), so
    a resume cannot continue a float64 run in float32 or the reverse."""
    from .sweep import resolved_precision

    return f"{spec.config_hash()}-{resolved_precision(None)}"


def _save_checkpoint(path: Path, config_hash: str, iteration: int, theta, opt_state, history: list[dict]):
    import jax

    leaves = jax.tree.leaves(opt_state)
    arrays = {f"opt_{i}": np.asarray(x) for i, x in enumerate(leaves)}
    arrays.update({f"theta_{k}": np.asarray(v) for k, v in theta.items()})
    meta = json.dumps({"config_hash": config_hash, "iteration": iteration, "history": history})

    def writer(tmp):
        with open(tmp, "wb") as f:
            np.savez(f, meta=np.array(meta), **arrays)

    atomic_write(path, writer=writer)


def _load_checkpoint(path: Path, config_hash: str, theta_template, opt_template, steps: int):
    """(iteration, theta, optimiser state, history) of a checkpoint, validated before resuming: the
    config hash, 0 <= iteration <= steps, one history row per iteration, parameters and optimiser
    state of the template's shapes and finite. Anything else is a StudyError naming the file."""
    import zipfile

    import jax
    import jax.numpy as jnp

    def bad(why):
        return StudyError(f"{path}: {why}; delete the checkpoint to start over, or use another --out")

    try:
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data["meta"]))
            arrays = {k: np.asarray(data[k]) for k in data.files if k != "meta"}
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, json.JSONDecodeError) as err:
        raise bad(f"not a readable tuning checkpoint ({type(err).__name__}: {err})") from None
    if not isinstance(meta, dict) or not {"config_hash", "iteration", "history"} <= set(meta):
        raise bad("incomplete checkpoint metadata (needs config_hash, iteration, history)")
    if meta["config_hash"] != config_hash:
        raise StudyError(f"{path}: made by a different tuning config or precision (hash {meta['config_hash']}, this one "
                         f"{config_hash}); use another --out or delete the checkpoint")
    iteration, history = meta["iteration"], meta["history"]
    if not isinstance(iteration, int) or isinstance(iteration, bool) or not 0 <= iteration <= steps:
        raise bad(f"iteration {iteration!r} outside the allowed range [0, {steps}] (optimizer.steps)")
    if not isinstance(history, list) or len(history) != iteration:
        raise bad(f"{len(history) if isinstance(history, list) else 'no'} history rows for iteration {iteration}")
    leaves, treedef = jax.tree.flatten(opt_template)
    expected = {f"theta_{k}": np.shape(v) for k, v in theta_template.items()}
    expected.update({f"opt_{i}": np.shape(x) for i, x in enumerate(leaves)})
    for key, shape in expected.items():
        if key not in arrays:
            raise bad(f"missing array '{key}'")
        if arrays[key].shape != shape:
            raise bad(f"array '{key}' has shape {arrays[key].shape}, expected {shape}")
        if np.issubdtype(arrays[key].dtype, np.floating) and not np.all(np.isfinite(arrays[key])):
            raise bad(f"array '{key}' is not finite")
    theta = {k: jnp.asarray(arrays[f"theta_{k}"]) for k in theta_template}
    opt_state = jax.tree.unflatten(treedef, [jnp.asarray(arrays[f"opt_{i}"]) for i in range(len(leaves))])
    return iteration, theta, opt_state, history


# ------------------------------------------------------------------ the run
def _scalar_terms(terms) -> dict:
    return {k: float(np.mean(np.asarray(v))) for k, v in terms.items()}


def run_tune(spec: TuneSpec, train, holdout, out_dir: Path, progress: bool = True, problem: Problem | None = None,
             stop_after: int | None = None) -> dict:
    """Run (or resume) the tuning into out_dir; returns summary.json's content.

    With ``optimizer.training_seeds`` = N > 1, N independent runs go to DIR/seed-K (each resumable, each
    with the outputs of a single run) and DIR/summary.json reports every run, the spread of the tuned
    gains and of their held-out objective, and as ``tuned_gains`` the per-gain median over the runs,
    evaluated with the exact law on the held-out scenarios (and on run 0's training scenarios).
    ``stop_after`` ends the run after that many iterations of this call (as if killed right after a
    checkpoint): for tests of resumption.

    Example (two iterations on eight short scenarios, one seed)::

        >>> import tdpa_jax
        >>> spec, train, holdout = tdpa_jax.load_tune("tune-1dof-wall", overrides=tdpa_jax.parse_overrides([
        ...     "optimizer.steps=2", "optimizer.training_seeds=1", "train.scenarios=8", "holdout.scenarios=8",
        ...     "train.sim.duration=0.5", "holdout.sim.duration=0.5"]))
        >>> tuned = tdpa_jax.run_tune(spec, train, holdout, "runs/tune", progress=False)
        >>> tuned["iterations"], sorted(tuned["tuned_gains"])
        (2, ['K'])
    """
    out_dir = Path(out_dir)
    check_out_dir(out_dir)
    seeds = spec.optimizer.training_seeds
    if seeds == 1:
        return _run_one(spec, train, holdout, out_dir, progress, problem, stop_after)[0]
    results, histories, first_problem = [], [], None
    for k in range(seeds):
        seed_train = train.model_copy(update={"seed": train.seed + k})
        if k > 0:  # the first run's programs, on this seed's draw of the training scenarios
            problem = first_problem.with_training(seed_train)
        result, run_problem, history = _run_one(spec, seed_train, holdout, out_dir / f"seed-{k}", progress, problem,
                                                stop_after)
        if "stopped_at" in result:
            return {"stopped_at": result["stopped_at"], "seed": k}
        results.append(result)
        histories.append(history)
        first_problem = first_problem or run_problem
    return _combine_seeds(spec, train, results, histories, first_problem, out_dir)


def _spread(values) -> dict:
    values = np.asarray(values, float)
    return {"min": float(values.min()), "median": float(np.median(values)), "max": float(values.max()),
            "mean": float(values.mean()), "std": float(values.std())}


def _evaluate(problem: "Problem", theta_start, theta) -> tuple[dict, dict]:
    """Exact-law objective and terms of the start and the tuned gains on the training and held-out sets
    (means), and the held-out set's per scenario: {"initial_<term>" / "tuned_<term>": array}."""
    rows, per_scenario = {}, {}
    for label, th in (("initial", theta_start), ("tuned", theta)):
        for which, fn in (("train", problem.evaluate_train), ("holdout", problem.evaluate_holdout)):
            J, terms = fn(th)
            rows[f"{label}_{which}"] = {**_scalar_terms(terms), "objective": float(J)}
            if which == "holdout":
                per_scenario.update({f"{label}_{k}": _per_scenario(v) for k, v in terms.items()})
    for label, th in compare_thetas(problem.spec).items():  # the [compare] policies: held-out only
        J, terms = problem.evaluate_holdout(th)
        per_scenario.update({f"{label}_{k}": _per_scenario(v) for k, v in terms.items()})
    return rows, per_scenario


def _comparison_entry(spec: TuneSpec, per_scenario: dict) -> dict:
    """summary.json's "comparison" (the [compare] policies, the initial and the tuned gains), if any."""
    if not spec.compare:
        return {}
    policies = [*spec.compare, "initial", "tuned"]
    return {"comparison": comparison(per_scenario, policies), "paired_objective": paired_objective(per_scenario, policies)}


def compare_thetas(spec: TuneSpec) -> dict:
    """theta of each ``[compare]`` policy: its gains, the others at [tune]'s start values."""
    return {label: {k: np.asarray(v) for k, v in to_unconstrained({**spec.tune, **gains}, exactly_constant=True).items()}
            for label, gains in spec.compare.items()}


def comparison(per_scenario: dict, policies) -> dict:
    """{policy: {term: held-out mean (the passivity margin: its minimum)}} from holdout.csv's columns."""
    terms = [k[len("initial_"):] for k in per_scenario if k.startswith("initial_")]
    terms = sorted(terms, key=lambda t: t != "objective")  # the objective first
    reduce = lambda term, v: float(np.min(v) if term == "min_passivity_margin" else np.mean(v))  # noqa: E731
    return {p: {t: reduce(t, per_scenario[f"{p}_{t}"]) for t in terms if f"{p}_{t}" in per_scenario} for p in policies}


def paired_objective(per_scenario: dict, policies, resamples: int = 2000) -> dict:
    """The tuned gains against each other policy, scenario by scenario on the held-out set: the share of
    scenarios where the tuned objective is lower, the mean difference (tuned - other) and its 95 %
    bootstrap interval (resampling scenarios, seed 0): whether "tuned beats it" is more than chance."""
    rng = np.random.default_rng(0)
    tuned = np.asarray(per_scenario["tuned_objective"], float)
    out = {}
    for policy in policies:
        if policy == "tuned":
            continue
        diff = tuned - np.asarray(per_scenario[f"{policy}_objective"], float)
        means = diff[rng.integers(0, diff.size, (resamples, diff.size))].mean(axis=1)
        out[policy] = {"tuned_lower_fraction": float(np.mean(diff < 0)), "mean_difference": float(diff.mean()),
                       "ci95": [float(np.quantile(means, 0.025)), float(np.quantile(means, 0.975))]}
    return out


def comparison_markdown(table: dict, paired: dict, name: str, scenarios: int) -> bytes:
    """comparison.md: one row a policy, one column a term (held-out means; the margin's minimum), and
    the tuned gains' paired objective differences."""
    terms = list(next(iter(table.values())))
    lines = [f"# {name}: policies on the {scenarios} held-out scenarios (exact PC law)", "",
             "Means over the held-out scenarios (`min_passivity_margin`: the minimum); lower is better for every "
             "term but the margin. `initial` and `tuned` are the tuning's own gains, the others its `[compare]` "
             "policies. Per scenario: holdout.csv; figure: comparison.png.", "",
             "| policy | " + " | ".join(terms) + " |", "|---|" + "---|" * len(terms)]
    lines += [f"| {p} | " + " | ".join(f"{row[t]:.4g}" for t in terms) + " |" for p, row in table.items()]
    lines += ["", "The tuned gains against each policy, scenario by scenario (objective, tuned - other; 95 % "
              "bootstrap interval of the mean over scenarios: an interval containing 0 is no evidence either way):", "",
              "| against | tuned lower in | mean difference | 95 % interval |", "|---|---|---|---|"]
    lines += [f"| {p} | {100 * r['tuned_lower_fraction']:.0f} % | {r['mean_difference']:.4g} | "
              f"[{r['ci95'][0]:.4g}, {r['ci95'][1]:.4g}] |" for p, r in paired.items()]
    return ("\n".join(lines) + "\n").encode()


def _per_scenario(values) -> np.ndarray:
    """One number a scenario (a term with more axes is averaged over them)."""
    values = np.asarray(values, float)
    return values.reshape(values.shape[0], -1).mean(axis=1)


HOLDOUT = "holdout.csv"  # every held-out scenario's objective and terms, initial and tuned gains


def _holdout_files(spec: TuneSpec, per_scenario: dict) -> dict[str, bytes]:
    """holdout.csv and holdout_before_after.png: the held-out distribution before and after tuning; with
    ``[compare]`` policies, comparison.md and comparison.png beside them."""
    from ..io import plots

    buf = io.StringIO()
    writer = csv.writer(buf)
    writer.writerow(["scenario", *per_scenario])
    n = len(next(iter(per_scenario.values())))
    writer.writerows([i, *(repr(float(v[i])) for v in per_scenario.values())] for i in range(n))
    files = {HOLDOUT: buf.getvalue().encode(), "holdout_before_after.png": plots.encode(plots.holdout_figure(per_scenario))}
    if spec.compare:
        policies = [*spec.compare, "initial", "tuned"]
        files["comparison.md"] = comparison_markdown(comparison(per_scenario, policies),
                                                     paired_objective(per_scenario, policies), spec.name, n)
        files["comparison.png"] = plots.encode(plots.comparison_figure(per_scenario, policies))
    return files


def _combine_seeds(spec: TuneSpec, train, results: list, histories: list, problem: "Problem", out_dir: Path) -> dict:
    """DIR/summary.json of a several-seed tuning: every run, the spread, the median gains evaluated
    (``problem``: run 0's, for its training scenarios and the shared held-out set)."""
    median = {k: float(np.median([r["tuned_gains"][k] for r in results])) for k in spec.tune}
    theta_start = {k: np.asarray(v) for k, v in to_unconstrained(spec.tune).items()}
    theta_median = {k: np.asarray(v) for k, v in to_unconstrained(median).items()}
    rows, per_scenario = _evaluate(problem, theta_start, theta_median)
    holdout_objectives = [r["evaluation"]["tuned_holdout"]["objective"] for r in results]
    summary = {
        **{k: results[0][k] for k in ("name", "kind", "description", "config_hash", "precision", "config", "devices",
                                      "git_commit", "initial_gains", "iterations", "gradient_mode", "versions")},
        "training_seeds": [train.seed + k for k in range(len(results))],
        "tuned_gains": median,
        "evaluation": rows,  # the median gains; train: run 0's training scenarios
        "tuned_beats_initial_on_holdout": rows["tuned_holdout"]["objective"] < rows["initial_holdout"]["objective"],
        "runs": [{"seed": train.seed + k, "tuned_gains": r["tuned_gains"], "training_loss_last": r["training_loss_last"],
                  "holdout_objective": r["evaluation"]["tuned_holdout"]["objective"],
                  "holdout_improves": r["tuned_beats_initial_on_holdout"]} for k, r in enumerate(results)],
        "spread": {**{k: _spread([r["tuned_gains"][k] for r in results]) for k in spec.tune},
                   "tuned_holdout_objective": _spread(holdout_objectives)},
        **_comparison_entry(spec, per_scenario),
    }
    from ..io import plots

    labelled = {f"seed {train.seed + k}": history for k, history in enumerate(histories)}
    files = {"summary.json": strict_json(summary) + b"\n",
             "tuning.png": plots.encode(plots.tuning_figure(labelled, sorted(median))),
             **_before_after(spec, problem, theta_start, theta_median), **_holdout_files(spec, per_scenario)}
    for name, data in files.items():
        atomic_write(out_dir / name, data)
    return summary


def _run_one(spec: TuneSpec, train, holdout, out_dir: Path, progress: bool, problem: "Problem | None",
             stop_after: int | None):
    """One optimisation into out_dir: (summary.json's content or {"stopped_at": n}, its Problem, its history)."""
    import jax.numpy as jnp
    from tqdm.auto import tqdm  # a widget in a notebook, text elsewhere

    problem = problem or Problem(spec, train, holdout)
    opt = optimizer(spec.optimizer)
    theta_start = {k: jnp.asarray(v) for k, v in to_unconstrained(spec.tune).items()}
    theta, opt_state = theta_start, opt.init(theta_start)
    start, history = 0, []
    ckpt = out_dir / "checkpoint.npz"
    if ckpt.exists():
        start, theta, opt_state, history = _load_checkpoint(ckpt, run_hash(spec), theta, opt_state,
                                                            spec.optimizer.steps)
    n = spec.optimizer.steps
    seconds = []  # wall time of each iteration of this call (not of a resumed run's earlier ones)
    bar = tqdm(total=n, initial=start, desc=f"tune {spec.name} seed {train.seed} ({problem.gradient_mode} mode)", unit="it",
               disable=not progress)
    for it in range(start, n):
        t0 = time.perf_counter()
        (loss, _), grads = problem.value_and_grad(theta)
        if not (np.isfinite(float(loss)) and all(np.all(np.isfinite(np.asarray(g))) for g in grads.values())):
            bar.close()
            raise StudyError(f"iteration {it}: the objective or its gradient is not finite (loss {float(loss)}); the "
                             f"checkpoint keeps the last finite iterate: lower optimizer.learning_rate or shorten "
                             f"the training window (train.sim.duration)")
        updates, opt_state = opt.update(grads, opt_state, theta)
        gains = summary_gains(constrain(theta))
        grad_norm = float(np.sqrt(sum(float(np.sum(np.square(g))) for g in grads.values())))
        history.append({"iteration": it, "loss": float(loss), "grad_norm": grad_norm, **gains})
        seconds.append(time.perf_counter() - t0)  # the floats above waited for the device; the first compiles
        theta = {k: theta[k] + updates[k] for k in theta}
        bar.set_postfix(loss=f"{float(loss):.4g}", **{k: f"{v:.4g}" for k, v in gains.items()})
        bar.update(1)
        done = it + 1
        if done % spec.optimizer.checkpoint_every == 0 or done == n:
            _save_checkpoint(ckpt, run_hash(spec), done, theta, opt_state, history)
        if stop_after is not None and done - start >= stop_after and done < n:
            bar.close()
            return {"stopped_at": done}, problem, history
    bar.close()
    return finalize(spec, problem, theta_start, theta, history, out_dir, seconds), problem, history


def finalize(spec: TuneSpec, problem: Problem, theta_start, theta, history, out_dir: Path,
             seconds: list[float] = ()) -> dict:
    """Exact-law evaluation of the start and tuned gains on train and holdout; write the outputs."""
    from .sweep import resolved_precision

    t0 = time.perf_counter()
    rows, per_scenario = _evaluate(problem, theta_start, theta)
    evaluation_s = time.perf_counter() - t0
    tuned = summary_gains(constrain(theta))
    result = {
        "name": spec.name, "kind": problem.kind.name, "description": spec.description, "config_hash": spec.config_hash(),
        "precision": resolved_precision(None), "config": resolved_config(problem), **_provenance(),
        "initial_gains": dict(spec.tune), "tuned_gains": tuned, "iterations": len(history),
        **({"tuned_schedules": {k: np.asarray(v).tolist() for k, v in constrain(theta).items() if k in SCHEDULES}}
           if any(k in SCHEDULES for k in theta) else {}),
        "gradient_mode": problem.gradient_mode,
        "training_loss_first": history[0]["loss"] if history else None,
        "training_loss_last": history[-1]["loss"] if history else None,
        "evaluation": rows,
        "tuned_beats_initial_on_holdout": rows["tuned_holdout"]["objective"] < rows["initial_holdout"]["objective"],
        **_comparison_entry(spec, per_scenario),
        "timing": _timing(seconds, evaluation_s),
    }
    files = {"summary.json": strict_json(result) + b"\n", "history.csv": _history_csv(history)}
    from ..io import plots

    files["tuning.png"] = plots.encode(plots.tuning_figure(history, sorted(tuned)))
    files.update(_before_after(spec, problem, theta_start, theta))
    files.update(_holdout_files(spec, per_scenario))
    for name, data in files.items():
        atomic_write(Path(out_dir) / name, data)
    return result


def resolved_config(problem: Problem) -> dict:
    """The tuning as it ran: its config and the resolved training and held-out sweeps (bases merged)."""
    return {"tune": problem.spec.model_dump(mode="json"), "train": problem.train_sweep.model_dump(mode="json"),
            "holdout": problem.holdout_sweep.model_dump(mode="json")}


def _provenance() -> dict:
    """devices, git commit and package versions of a tuning (``storage.provenance``)."""
    from ..io.storage import provenance

    record = provenance(("tdpa_jax", "jax", "jaxlib", "optax", "numpy"))
    del record["precision"]  # the result has it (resolved_precision)
    return record


def _timing(seconds: list[float], evaluation_s: float) -> dict:
    """Wall times [s] of this call: its first iteration (it compiles the gradient), the median of the
    others, and the exact-law evaluation (it compiles the rollouts). Timings are not results: they stay
    out of history.csv, which a resumed run reproduces byte for byte."""
    return {"iterations_timed": len(seconds), "first_iteration_s": seconds[0] if seconds else None,
            "iteration_s_median": float(np.median(seconds[1:])) if len(seconds) > 1 else None,
            "evaluation_s": evaluation_s}


def _history_csv(history: list[dict]) -> bytes:
    if not history:
        return b""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(history[0]))
    writer.writeheader()
    writer.writerows(history)
    return buf.getvalue().encode()


BEFORE_AFTER = "before_after.npz"  # the traces of before_after.png, "<policy>/<field>" (initial, tuned, [compare])


def _before_after(spec, problem: Problem, theta_start, theta) -> dict[str, bytes]:
    """Held-out scenario 0 with the initial and the tuned gains (exact law): the kind's figure and its
    traces (``tdpa-jax plot`` redraws the figure from them)."""
    import jax

    from ..io import plots

    loop = problem.holdout_loop._replace(config=problem.holdout_config._replace(record_every=10))
    first = jax.tree.map(lambda x: x[0], problem.holdout_params)
    policies = {**compare_thetas(spec), "initial": theta_start, "tuned": theta}
    traces = {label: problem.support.trajectory(loop, first, constrain(th)) for label, th in policies.items()}
    buf = io.BytesIO()
    np.savez_compressed(buf, **{f"{label}/{k}": v for label, trace in traces.items() for k, v in trace.items()})
    files = {"before_after.png": plots.encode(problem.support.figure(traces, before_after_title(spec.name))),
             BEFORE_AFTER: buf.getvalue()}
    schedules = [k for k in theta if k in SCHEDULES]
    if schedules and problem.support.schedule_inputs is not None:  # what the learned gains do
        typical = problem.support.schedule_inputs(traces["tuned"], first)
        record = {name: {"typical_inputs": typical[name],
                         "policies": {label: np.asarray(th[name]).tolist() for label, th in policies.items()}}
                  for name in schedules}
        files[SCHEDULE] = strict_json(record) + b"\n"
        files["schedule.png"] = plots.encode(schedule_figure(record))
    return files


SCHEDULE = "schedule.json"  # per learned schedule: its parameters per policy and its inputs' typical values


def schedule_figure(record: dict):
    """schedule.png from schedule.json's content: one row of panels a learned schedule."""
    from ..io import plots

    return plots.schedule_figure({name: ({k: np.asarray(v) for k, v in entry["policies"].items()}, entry["typical_inputs"])
                                  for name, entry in record.items()})


def before_after_title(name: str) -> str:
    return f"{name}: held-out scenario 0 (the whole held-out set: holdout_before_after.png)"

"""Gradient-based tuning of compensator and controller gains with optax: ``tdpa-jax tune CONFIG --out DIR``.

A tuning config (TOML) names the task and its scenarios as two sweeps (the keys of sweep configs:
``base``, ``scenarios``, ``seed``, ``sim``, ``defaults``, ``params``): ``[train]`` for the gradient and
``[holdout]`` (other delays and losses) for validation; ``[tune]`` the parameters and their start
values; ``[objective]`` the weights; ``[optimizer]`` the optax optimiser by name and its schedule.

Tunable (1-DoF/3-DoF P-F loop of ``teleop``), each reparametrised so that every iterate is valid:
  K        the gain-K compensator (3.32), comp_gain = K I; K = 2 sigmoid(theta) in (0, 2) (3.49)
  slave_kp slave PD stiffness, softplus(theta) > 0
  slave_kd slave PD damping, softplus(theta) > 0
Every training scenario uses the tuned values (the sampled compensator type is replaced by gain-K).

Objective per scenario, averaged over the batch (weights from ``[objective]``):
  w_rms drift_rms + w_final |drift_final| + w_peak (P_p(F_s) + P_p(F_m)) + w_rate P_p(dF_s/dt)
  + w_passivity max(-min margin, 0),   P_p(x) = (mean_k |x_k|^p)^(1/p), a smooth peak (p = ``peak_power``).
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
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import Field, ValidationError

from .config import NonNeg, Pos, StudyError, _format, _Strict, check_out_dir, read_toml
from .storage import atomic_write, package_versions, strict_json

BUILTIN_DIR = Path(__file__).parent / "studies" / "tune"
THETA_LIMIT = 30.0  # |theta| clip: K stays in [2 sigmoid(-30), 2 sigmoid(30)], strictly inside (0, 2)
FORWARD_MODE_MAX_GAINS = 3  # ``gradient_fn``: forward mode up to this many tuned gains (bench/RESULTS.md)
CONVERGENT_GAINS = ("K", "k_R", "K_T")  # compensator gains, 2 sigmoid(theta) in (0, 2) (3.49); others softplus


class ObjectiveSpec(_Strict):
    drift_rms: NonNeg = 100.0  # per m
    drift_final: NonNeg = 100.0
    force_peak: NonNeg = 0.01  # per N, slave + master smooth peaks
    force_rate: NonNeg = 0.0  # per N/s
    passivity: NonNeg = 1000.0  # per J of negative margin
    peak_power: Annotated[float, Field(ge=2.0, le=64.0)] = 8.0


class OptimizerSpec(_Strict):
    name: str = "adam"  # any optax optimiser taking learning_rate
    learning_rate: Pos = 0.1
    schedule: Literal["constant", "cosine", "exponential", "warmup_cosine"] = "constant"
    steps: Annotated[int, Field(ge=1)] = 50
    clip_norm: Pos | None = 1.0  # global gradient-norm clipping (of the batch mean)
    # per-scenario clipping to r x the batch median |gradient| (per parameter) before averaging: the closed loop's
    # sensitivity explodes in a few scenarios now and then (gradients 1e3 x the median), which steered Adam at random
    robust_clip: NonNeg = 3.0  # 0: off
    temperature: NonNeg = 0.0  # J: 0 trains with the exact PC law (recommended, see the module docstring)
    checkpoint_every: Annotated[int, Field(ge=1)] = 5
    segment: Annotated[int, Field(ge=1)] | None = None  # checkpointed-scan segment (default ~sqrt(steps))
    # how the gradient is computed (``gradient_fn``): forward mode, one tangent per tuned gain (1.4-1.7x a forward
    # for one gain, 1.7-2.2x for three, a forward's memory); reverse mode 4-8x whatever the count of gains
    gradient: Literal["auto", "forward", "reverse"] = "auto"  # auto: forward up to FORWARD_MODE_MAX_GAINS gains


class TuneSpec(_Strict):
    name: str
    description: str = ""
    train: dict
    holdout: dict
    tune: dict[str, float]
    objective: ObjectiveSpec = ObjectiveSpec()
    optimizer: OptimizerSpec = OptimizerSpec()

    def config_hash(self) -> str:
        return hashlib.sha256(json.dumps(self.model_dump(), sort_keys=True).encode()).hexdigest()[:16]


PARAMETERS = {"K": "(0, 2)", "slave_kp": "> 0", "slave_kd": "> 0"}


def _sweep(raw: dict, which: str, name: str, base_dir):
    from .sampling import parse_sweep

    try:
        sweep = parse_sweep({"name": f"{name}-{which}", **raw}, base_dir)
    except StudyError as err:
        raise StudyError(f"[{which}]: {err}") from None
    if sweep.kind != "teleop":  # the SE(3) kinds are tuned from Python (tune_se3) for now
        raise StudyError(f"[{which}]: field 'base': `tdpa-jax tune` tunes 'teleop' studies (1-DoF and 3-DoF); "
                         f"'{sweep.kind}' studies are tuned from Python with tdpa_jax.tune_se3 (README)")
    return sweep


def _is_optimiser(fn) -> bool:
    """An optax function that builds an optimiser from a learning rate (``chain`` and friends do not)."""
    import inspect

    if not callable(fn):
        return False
    try:
        return "learning_rate" in inspect.signature(fn).parameters
    except (TypeError, ValueError):
        return False


def parse_tune(raw: dict, base_dir: Path | None = None):
    """(TuneSpec, train SweepSpec, holdout SweepSpec); every check before anything compiles."""
    try:
        spec = TuneSpec.model_validate(raw)
    except ValidationError as err:
        raise StudyError("invalid tuning config:\n  " + "\n  ".join(_format(err, ""))) from None
    if not spec.tune:
        raise StudyError(f"field 'tune': name at least one parameter ({', '.join(PARAMETERS)})")
    for key, value in spec.tune.items():
        if key not in PARAMETERS:
            raise StudyError(f"field 'tune.{key}': not a tunable parameter; allowed: {', '.join(PARAMETERS)}")
        if not np.isfinite(value) or value <= 0 or (key == "K" and value >= 2):
            raise StudyError(f"field 'tune.{key}': start value {value} must be {PARAMETERS[key]}")
    import optax

    if not _is_optimiser(getattr(optax, spec.optimizer.name, None)):
        raise StudyError(f"field 'optimizer.name': {spec.optimizer.name!r} is not an optax optimiser taking a "
                         "learning_rate (e.g. adam, adamw, sgd, lion, rmsprop)")
    train = _sweep(spec.train, "train", spec.name, base_dir)
    holdout = _sweep(spec.holdout, "holdout", spec.name, base_dir)
    for key in ("dt", "dof", "pc"):  # the durations may differ: train on short windows
        if getattr(train.sim, key) != getattr(holdout.sim, key):
            raise StudyError(f"field 'holdout.sim.{key}': must equal train's ({getattr(train.sim, key)})")
    return spec, train, holdout


def builtin_tunes() -> dict[str, Path]:
    return {p.stem: p for p in sorted(BUILTIN_DIR.glob("*.toml"))}


def load_tune(path_or_name: str):
    builtins = builtin_tunes()
    path = builtins.get(path_or_name, Path(path_or_name))
    raw = read_toml(path, f"tuning config (built-ins: {', '.join(builtins)})", StudyError)
    try:
        return parse_tune(raw, path.parent)
    except StudyError as err:
        raise StudyError(f"{path}: {err}") from None


# ------------------------------------------------------------------ parameters and objective
def to_unconstrained(values: dict[str, float]) -> dict[str, float]:
    """theta from gain values (inverse of ``constrain``)."""
    out = {}
    for key, v in values.items():
        out[key] = float(np.log(v / (2.0 - v))) if key in CONVERGENT_GAINS else float(v + np.log(-np.expm1(-v)))
    return out


def constrain(theta: dict):
    """Gain values from theta: K, k_R, K_T = 2 sigmoid (in (0, 2), (3.49)), controller gains softplus (> 0)."""
    import jax
    import jax.numpy as jnp

    out = {}
    for key, t in theta.items():
        t = jnp.clip(t, -THETA_LIMIT, THETA_LIMIT)
        out[key] = 2.0 * jax.nn.sigmoid(t) if key in CONVERGENT_GAINS else jax.nn.softplus(t)
    return out


def apply_gains(params, gains: dict, dof: int):
    """Params with the tuned gains set on every scenario (batched leaves keep their batch axis)."""
    import jax.numpy as jnp

    if "K" in gains:
        eye = jnp.eye(dof, dtype=params.comp_gain.dtype)
        params = params._replace(comp_gain=jnp.broadcast_to(gains["K"] * eye, params.comp_gain.shape))
    pd = params.slave_pd
    if "slave_kp" in gains:
        pd = pd._replace(stiffness=jnp.broadcast_to(gains["slave_kp"], pd.stiffness.shape).astype(pd.stiffness.dtype))
    if "slave_kd" in gains:
        pd = pd._replace(damping=jnp.broadcast_to(gains["slave_kd"], pd.damping.shape).astype(pd.damping.dtype))
    return params._replace(slave_pd=pd)


def smooth_peak(acc, n: float, p: float, eps: float = 1e-30):
    """P_p = (acc / n + eps)^(1/p) of an accumulated sum of |x_k|^p over n steps: a smooth peak measure
    (eps > 0 keeps its gradient finite where acc = 0)."""
    return (acc / n + eps) ** (1.0 / p)


def root(x):
    """sqrt(x + 1e-24): a norm from its square, with a finite gradient at 0 (unlike sqrt(.)^2 chains)."""
    import jax.numpy as jnp

    return jnp.sqrt(x + 1e-24)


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


def objective(config, params, weights: ObjectiveSpec, segment=None):
    """(J, terms) of one scenario; differentiable (checkpointed scan), exact law when config.pc_temperature == 0."""
    import jax.numpy as jnp

    from . import teleop
    from .scanning import checkpointed_scan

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
    state, acc_slave, acc_master, acc_rate, _ = checkpointed_scan(body, start, config.steps, segment)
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
    terms.update(peak_slave_force=s.peak_slave_force, peak_master_force=s.peak_master_force,
                 min_passivity_margin=s.min_passivity_margin)
    return J, terms


class Problem:
    """The compiled pieces of one tuning config: the training loss and gradient, and exact-law evaluations."""

    def __init__(self, spec: TuneSpec, train, holdout):
        import jax
        import jax.numpy as jnp

        from .kinds.teleop import sweep_loop_config

        self.spec, self.dof = spec, train.sim.dof
        self.gradient_mode = resolved_gradient_mode(spec.optimizer.gradient, len(spec.tune))
        self.train_params = self._params(train)
        self.holdout_params = self._params(holdout)
        cfg = sweep_loop_config(train, record_every=0)
        self.training_config = cfg._replace(pc_temperature=float(spec.optimizer.temperature))
        self.exact_config = cfg
        self.holdout_config = sweep_loop_config(holdout, record_every=0)
        weights, segment = spec.objective, spec.optimizer.segment

        def one(theta, prm, config):
            return objective(config, apply_gains(prm, constrain(theta), self.dof), weights, segment)

        def batch_loss(theta, params, config):
            J, terms = jax.vmap(one, in_axes=(None, 0, None))(theta, params, config)
            return jnp.mean(J), terms

        robust = spec.optimizer.robust_clip

        def value_and_grad(theta):
            """Mean objective and its gradient from per-scenario gradients; with ``robust_clip`` r, each
            scenario's gradient is clipped per parameter to r x the median |gradient| over the batch first."""
            gradient = gradient_fn(one, self.gradient_mode, len(spec.tune))
            per_scenario = jax.vmap(gradient, in_axes=(None, 0, None))
            (J, terms), grads = per_scenario(theta, self.train_params, self.training_config)
            if robust:
                grads = {k: jnp.clip(g, -robust * jnp.median(jnp.abs(g)), robust * jnp.median(jnp.abs(g)))
                         for k, g in grads.items()}
            return (jnp.mean(J), terms), {k: jnp.mean(g) for k, g in grads.items()}

        self.value_and_grad = jax.jit(value_and_grad)
        self.evaluate_train = jax.jit(lambda th: batch_loss(th, self.train_params, self.exact_config))
        self.evaluate_holdout = jax.jit(lambda th: batch_loss(th, self.holdout_params, self.holdout_config))

    @staticmethod
    def _params(sweep):
        import jax

        from . import scenario
        from .sweep import ChunkRunner

        host, _ = ChunkRunner(sweep, chunk_size=sweep.scenarios).params(np.arange(sweep.scenarios))
        return jax.tree.map(lambda x: scenario._as_jnp(np.asarray(x)), host)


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

    ``stop_after`` ends the run after that many iterations of this call (as if killed right after a
    checkpoint): for tests of resumption."""
    import jax.numpy as jnp
    from tqdm import tqdm

    out_dir = Path(out_dir)
    check_out_dir(out_dir)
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
    bar = tqdm(total=n, initial=start, desc=f"tune {spec.name} ({problem.gradient_mode} mode)", unit="it",
               disable=not progress)
    for it in range(start, n):
        (loss, _), grads = problem.value_and_grad(theta)
        if not (np.isfinite(float(loss)) and all(np.all(np.isfinite(np.asarray(g))) for g in grads.values())):
            bar.close()
            raise StudyError(f"iteration {it}: the objective or its gradient is not finite (loss {float(loss)}); the "
                             f"checkpoint keeps the last finite iterate: lower optimizer.learning_rate or shorten "
                             f"the training window (train.sim.duration)")
        updates, opt_state = opt.update(grads, opt_state, theta)
        gains = {k: float(v) for k, v in constrain(theta).items()}
        grad_norm = float(np.sqrt(sum(float(g) ** 2 for g in grads.values())))
        history.append({"iteration": it, "loss": float(loss), "grad_norm": grad_norm, **gains})
        theta = {k: theta[k] + updates[k] for k in theta}
        bar.set_postfix(loss=f"{float(loss):.4g}", **{k: f"{v:.4g}" for k, v in gains.items()})
        bar.update(1)
        done = it + 1
        if done % spec.optimizer.checkpoint_every == 0 or done == n:
            _save_checkpoint(ckpt, run_hash(spec), done, theta, opt_state, history)
        if stop_after is not None and done - start >= stop_after and done < n:
            bar.close()
            return {"stopped_at": done}
    bar.close()
    return finalize(spec, problem, theta_start, theta, history, out_dir)


def finalize(spec: TuneSpec, problem: Problem, theta_start, theta, history, out_dir: Path) -> dict:
    """Exact-law evaluation of the start and tuned gains on train and holdout; write the outputs."""
    from .sweep import resolved_precision

    rows = {}
    for label, th in (("initial", theta_start), ("tuned", theta)):
        for which, fn in (("train", problem.evaluate_train), ("holdout", problem.evaluate_holdout)):
            J, terms = fn(th)
            rows[f"{label}_{which}"] = {"objective": float(J), **_scalar_terms(terms)}
    tuned = {k: float(v) for k, v in constrain(theta).items()}
    result = {
        "name": spec.name, "description": spec.description, "config_hash": spec.config_hash(),
        "precision": resolved_precision(None),
        "initial_gains": dict(spec.tune), "tuned_gains": tuned, "iterations": len(history),
        "gradient_mode": problem.gradient_mode,
        "training_loss_first": history[0]["loss"] if history else None,
        "training_loss_last": history[-1]["loss"] if history else None,
        "evaluation": rows,
        "tuned_beats_initial_on_holdout": rows["tuned_holdout"]["objective"] < rows["initial_holdout"]["objective"],
        "versions": package_versions(("tdpa_jax", "jax", "jaxlib", "optax", "numpy")),
    }
    files = {"summary.json": strict_json(result) + b"\n", "history.csv": _history_csv(history)}
    from . import plots

    files["tuning.png"] = plots.tuning_figure(history, sorted(tuned))
    files["before_after.png"] = _before_after(spec, problem, theta_start, theta)
    for name, data in files.items():
        atomic_write(Path(out_dir) / name, data)
    return result


def _history_csv(history: list[dict]) -> bytes:
    if not history:
        return b""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(history[0]))
    writer.writeheader()
    writer.writerows(history)
    return buf.getvalue().encode()


def _before_after(spec, problem: Problem, theta_start, theta) -> bytes:
    """Positions and forces of held-out scenario 0 with the initial and the tuned gains (exact law)."""
    import jax

    from . import plots, teleop

    cfg = problem.holdout_config._replace(record_every=10)
    first = jax.tree.map(lambda x: x[0], problem.holdout_params)
    traces = {}
    for label, th in (("initial", theta_start), ("tuned", theta)):
        params = apply_gains(first, constrain(th), problem.dof)
        traces[label] = jax.tree.map(np.asarray, jax.jit(teleop.rollout, static_argnums=0)(cfg, params)[2])
    return plots.before_after_figure(traces, f"{spec.name}: held-out scenario 0")

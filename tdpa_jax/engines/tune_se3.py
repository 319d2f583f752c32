"""Gradient tuning of the SE(3) drift compensator gains k_R and K_T (3.39) on a Cartesian teleoperation
study: the device slave of ``device_study`` or the SAM of ``sam_teleop_study`` (any ``se3_teleop`` slave).

The 1-DoF/3-DoF tuner (``tune``, ``tdpa-jax tune``) covers K of (3.32) and the slave PD; this is its SE(3)
counterpart, as a library call (the notebook ``studies/gain_tuning.ipynb`` walks through both):

    groups, make_slave = study_problem(study)     # a cartesian-teleop or sam-teleop StudySpec
    indices, params, in_axes, config = groups[("coupled", False)]
    result = tune_gains(make_slave, config, params, in_axes, len(indices), {"k_R": 0.02, "K_T": 0.02})

Parameters: k_R = 2 sigmoid(theta_R) and K_T = 2 sigmoid(theta_T) I_3, so every iterate lies inside
(3.49)'s convergent range (0, 2) (``tune.constrain``); every case of the batch gets the tuned values.
Objective per case, averaged over the batch (``SE3Weights``, ``kinds.se3_common.loop_objective``):
  w_rms rms |p_E| + w_final |p_E(T)| + w_rot_rms rms angle(R_E) + w_rot_final angle(R_E(T))
  + w_peak (P_p(|f_s|) + P_p(|f_m|)) + w_rate P_p(|df_s/dt|) + w_passivity max(-min margin, 0),
with P_p(x) = (mean_k x_k^p)^(1/p) a smooth peak of the force parts of the slave and master wrenches.
``tdpa-jax tune`` tunes the same objective from a config (``tune``, built-ins tune-6dof-hug and
tune-sam-teleop), with the slave's gains too.
The gradient is by forward mode (two tangents; ``tune.gradient_fn``), or by reverse mode through
``scanning.checkpointed_scan`` with ``gradient="reverse"``; the PC law is the exact one (the SE(3) loop has
no relaxation), so a gradient is the exact derivative between PC switching events. Evaluate the tuned
gains with the study runner on the full horizon: short training windows keep the gradients informative
(the closed loop's sensitivity grows with the horizon, see ``tune``).
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..loops import se3_teleop
from ..kinds import se3_common
from .tune import MAX_UNROLL, OptimizerSpec, constrain, gradient_fn, optimizer as make_optimizer, resolved_gradient_mode, to_unconstrained

GAINS = ("k_R", "K_T")


class SE3Weights(NamedTuple):
    """The objective's weights (``kinds.se3_common.loop_objective``; the fields of ``tune.ObjectiveSpec``)."""

    drift_rms: float = 100.0  # per m of position drift
    drift_final: float = 100.0
    rot_drift_rms: float = 10.0  # per rad of rotation drift
    rot_drift_final: float = 10.0
    force_peak: float = 0.01  # per N of smooth peak force, slave + master
    force_rate: float = 0.0  # per N/s of smooth peak slave force rate
    passivity: float = 1000.0  # per J of negative passivity margin
    peak_power: float = 8.0


def study_problem(study):
    """(groups {(pc, filter): (indices, params, in_axes, config)}, make_slave) of a cartesian-teleop or
    sam-teleop study, every check done, nothing compiled."""
    kind = getattr(study, "kind", None)
    if kind == "cartesian-teleop":
        from ..kinds.device_study import build_with_slave
    elif kind == "sam-teleop":
        from ..kinds.sam_teleop_study import build_with_slave
    else:
        raise ValueError(f"study '{study.name}' is of kind {kind!r}; SE(3) tuning needs 'cartesian-teleop' or 'sam-teleop'")
    built = build_with_slave(study)
    return built.groups, built.make_slave


def with_gains(params: se3_teleop.SE3TeleopParams, gains: dict):
    """Params of one case with k_R and/or K_T (scalar, K_T I_3) replaced."""
    return se3_common.with_gains(params, gains, {})


def objective(slave, config: se3_teleop.SE3TeleopConfig, params: se3_teleop.SE3TeleopParams,
              weights: SE3Weights = SE3Weights(), segment: int | None = None, unroll: int = 1):
    """(J, terms) of one case (``kinds.se3_common.loop_objective``)."""
    return se3_common.loop_objective(slave, config, params, weights, segment, unroll)


def batch_loss_fn(make_slave, config, in_axes, batch: int, weights: SE3Weights = SE3Weights(), segment=None,
                  unroll: int = 1):
    """theta, params -> (mean J, per-case terms): the tuned gains set on every case of a batch of ``batch``
    (``segment``, ``unroll``: the scan's, ``scanning.checkpointed_scan``)."""
    def one(theta, params):
        params = with_gains(params, constrain(theta))
        return objective(make_slave(params), config, params, weights, segment, unroll)

    def loss(theta, params):
        J, terms = jax.vmap(one, in_axes=(None, in_axes), axis_size=batch)(theta, params)
        return jnp.mean(J), terms

    return loss


def tune_gains(make_slave, config, params, in_axes, batch: int, start: dict, iterations: int = 20, learning_rate: float = 0.3,
               optimizer: str = "adam", weights: SE3Weights = SE3Weights(), segment=None, progress=None,
               gradient: str = "auto", unroll: int = 1):
    """Optimise ``start``'s gains (a subset of k_R, K_T, values in (0, 2)) with an optax optimiser by name.

    Returns {"history": [{"iteration", "loss", "k_R", "K_T"}...] (the gains before each step, then the
    final ones), "gains": final values}. ``progress(i, loss, gains)`` is called each iteration. ``gradient``:
    "auto" (forward mode for these at most two gains), "forward" or "reverse" (``tune.gradient_fn``). Reverse mode
    only: ``segment`` (checkpoint segment length, 0 none) and ``unroll`` (steps a loop iteration, 1-64; on a GPU
    ``segment=0, unroll=8`` as ``tdpa-jax tune``'s ``optimizer.unroll``, bench/RESULTS.md session 25)."""
    import optax

    unknown = set(start) - set(GAINS)
    if unknown or not start:
        raise ValueError(f"tunable SE(3) gains are {GAINS}; got {sorted(start)}")
    for key, value in start.items():
        if not 0.0 < float(value) < 2.0:
            raise ValueError(f"start value '{key}' = {value}: allowed range (0, 2) (3.49)")
    if isinstance(unroll, bool) or not isinstance(unroll, (int, np.integer)) or not 1 <= unroll <= MAX_UNROLL:
        raise ValueError(f"unroll = {unroll!r}: allowed an integer in [1, {MAX_UNROLL}] (steps a loop iteration)")
    reverse = resolved_gradient_mode(gradient, len(start)) == "reverse"
    # checkpoints and unrolling: reverse mode only (forward mode carries its tangents through the plain scan)
    loss = batch_loss_fn(make_slave, config, in_axes, batch, weights, segment if reverse else 0, unroll if reverse else 1)
    value_and_grad = jax.jit(gradient_fn(loss, gradient, len(start)))
    dtype = params.K_trans.dtype
    theta = {k: jnp.asarray(v, dtype) for k, v in to_unconstrained({k: float(v) for k, v in start.items()}).items()}
    opt = make_optimizer(OptimizerSpec(name=optimizer, learning_rate=learning_rate, clip_norm=None))  # constant rate
    opt_state = opt.init(theta)
    history = []
    for i in range(iterations + 1):
        (value, _), grad = value_and_grad(theta, params)
        gains = {k: float(v) for k, v in constrain(theta).items()}
        history.append({"iteration": i, "loss": float(value), **gains})
        if progress is not None:
            progress(i, float(value), gains)
        if i == iterations:
            break
        if not all(np.isfinite(np.asarray(g)).all() for g in jax.tree.leaves(grad)):
            raise FloatingPointError(f"non-finite gradient at iteration {i}: {grad}")
        updates, opt_state = opt.update(grad, opt_state, theta)
        theta = optax.apply_updates(theta, updates)
    return {"history": history, "gains": {k: history[-1][k] for k in start}}


def evaluator(make_slave, config, in_axes, batch: int):
    """A jitted (params, gains) -> (Summary, trajectory or None): the exact rollout of every case with the
    gains set (traced, so one compilation serves any gains), every ``config.record_every``-th step recorded."""
    def one(prm, gains):
        prm = with_gains(prm, gains)
        return se3_teleop.rollout(make_slave(prm), config, prm)[1:]

    return jax.jit(jax.vmap(one, in_axes=(in_axes, None), axis_size=batch))


def evaluate(make_slave, config, params, in_axes, batch: int, gains: dict):
    """``evaluator`` for one set of gains, results as numpy."""
    gains = {k: jnp.asarray(v, params.K_trans.dtype) for k, v in gains.items()}
    return jax.tree.map(np.asarray, evaluator(make_slave, config, in_axes, batch)(params, gains))

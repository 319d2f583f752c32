"""Scenarios: validated case specs -> ``teleop.Params`` arrays, and batching with an ``in_axes`` tree.

``stack`` batches only the leaves that differ between cases (the brax / mujoco_playground domain
randomisation pattern): shared leaves stay unbatched (``in_axes`` None), so a batch of 9 cases does
not carry 9 copies of everything.
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from . import channel, devices, teleop
from .config import CaseSpec, ChannelSpec, SimSpec, StudySpec, gain_matrix


def _vec(val, n):
    arr = np.asarray(val, dtype=float)
    return np.broadcast_to(arr, (n,)).copy() if arr.ndim == 0 else arr


def _steps(ms: float, dt: float) -> int:
    return int(round(ms * 1e-3 / dt))


def max_delay_steps(study: StudySpec) -> int:
    """The ring size - 1: sim.max_delay_ms, or the largest delay any case can draw."""
    ms = study.sim.max_delay_ms if study.sim.max_delay_ms is not None else max(study.one_way_delays_ms, default=0.0)
    return max(1, int(math.ceil(ms * 1e-3 / study.sim.dt - 1e-9)))


def channel_params(spec: ChannelSpec, default_delay_ms: float, sim: SimSpec, key) -> channel.ChannelParams:
    dt = sim.dt
    base = default_delay_ms if spec.delay_ms is None else spec.delay_ms
    if spec.delay_trace_ms:
        hold = max(1, int(round(spec.trace_dt / dt)))
        trace = np.repeat([_steps(ms, dt) for ms in spec.delay_trace_ms], hold)
    else:
        trace = np.zeros(1)
    gilbert = spec.loss_model == "gilbert_elliott"
    return channel.ChannelParams(
        delay_steps=np.int32(_steps(base, dt)),
        jitter_steps=np.int32(_steps(spec.jitter_ms, dt)),
        delay_trace=trace.astype(np.int32),
        p_good_to_bad=np.float64(spec.p_good_to_bad if gilbert else 0.0),
        p_bad_to_good=np.float64(spec.p_bad_to_good if gilbert else 1.0),
        loss_good=np.float64(spec.loss),
        loss_bad=np.float64(spec.loss_bad if gilbert else spec.loss),
        key=np.asarray(jax.random.key_data(key)),
    )


def compensator_gain(case: CaseSpec, n: int) -> np.ndarray:
    """K of V_ad = K x_err / dT: 0 (none), I (accumulator), validated K (gain-K)."""
    if case.compensator == "none":
        return np.zeros((n, n))
    if case.compensator == "accumulator":
        return np.eye(n)
    return gain_matrix(case.K, n)


def case_params(case: CaseSpec, sim: SimSpec) -> teleop.Params:
    """One case as numpy-backed Params (converted to jnp arrays of the default dtype by ``stack``)."""
    n = sim.dof
    key_fwd, key_bwd = jax.random.split(jax.random.key(case.seed))
    op = case.operator
    if op.waypoints:
        wp = np.asarray(op.waypoints, dtype=float)
        wp_t, wp_x = wp[:, 0], wp[:, 1:]
    else:
        wp_t, wp_x = np.array([0.0]), np.zeros((1, n))
    normal = np.eye(n)[0] if case.wall.normal is None else np.asarray(case.wall.normal, float)
    return teleop.Params(
        dt=np.float64(sim.dt),
        x0=_vec(case.x0, n),
        master=devices.DeviceParams(_vec(case.master.mass, n), _vec(case.master.damping, n)),
        slave=devices.DeviceParams(_vec(case.slave.mass, n), _vec(case.slave.damping, n)),
        operator=devices.OperatorParams(
            stiffness=_vec(op.stiffness, n), damping=_vec(op.damping, n), offset=_vec(op.offset, n),
            amplitude=_vec(op.amplitude, n), frequency=_vec(op.frequency, n), phase=_vec(op.phase, n),
            waypoint_times=wp_t, waypoint_positions=wp_x,
        ),
        wall=devices.WallParams(
            np.float64(case.wall.position), normal, np.float64(case.wall.stiffness), np.float64(case.wall.damping)
        ),
        slave_pd=devices.PDParams(_vec(case.slave_pd.stiffness, n), _vec(case.slave_pd.damping, n)),
        comp_gain=compensator_gain(case, n),
        forward=channel_params(case.channel.forward, case.rtt_ms / 2.0, sim, key_fwd),
        backward=channel_params(case.channel.backward, case.rtt_ms / 2.0, sim, key_bwd),
    )


def _as_jnp(x):
    x = np.asarray(x)
    if np.issubdtype(x.dtype, np.floating):
        return jnp.asarray(x, dtype=jnp.result_type(float))
    return jnp.asarray(x)


def stack(params_list: list[teleop.Params]):
    """Stack cases into one batched Params; returns (params, in_axes) with in_axes 0 or None per leaf.

    Leaves of different shapes across cases (waypoint counts, trace lengths) are padded by
    repeating their last entry, which leaves the interpolation and the hold semantics unchanged.
    """
    leaves_list = [jax.tree_util.tree_leaves(p) for p in params_list]
    treedef = jax.tree_util.tree_structure(params_list[0])
    stacked, axes = [], []
    for column in zip(*leaves_list):
        column = [np.asarray(c) for c in column]
        if all(c.shape == column[0].shape and np.array_equal(c, column[0]) for c in column):
            stacked.append(_as_jnp(column[0]))
            axes.append(None)
            continue
        if any(c.shape != column[0].shape for c in column):
            length = max(c.shape[0] for c in column)
            column = [np.concatenate([c, np.repeat(c[-1:], length - c.shape[0], axis=0)]) for c in column]
        stacked.append(_as_jnp(np.stack(column)))
        axes.append(0)
    return jax.tree_util.tree_unflatten(treedef, stacked), jax.tree_util.tree_unflatten(treedef, axes)


def loop_config(study: StudySpec, **overrides) -> teleop.LoopConfig:
    sim = study.sim
    cfg = teleop.LoopConfig(
        dof=sim.dof, coupled=sim.pc == "coupled", max_delay_steps=max_delay_steps(study),
        steps=sim.steps, record_every=sim.record_every, drift_from_slave_velocity=sim.drift_from_slave_velocity,
    )
    return cfg._replace(**overrides)


def study_params(study: StudySpec):
    """(batched Params, in_axes) for every case of the study."""
    return stack([case_params(c, study.sim) for c in study.cases])

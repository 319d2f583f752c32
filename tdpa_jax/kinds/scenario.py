"""Scenarios: case parameters -> ``teleop.Params`` arrays, and batching with an ``in_axes`` tree.

Every case parameter has a dotted name (``rtt_ms``, ``channel.forward.loss``, ``slave.mass``, ...;
the fields of ``config.CaseSpec``). A batch of cases is a table of *columns*: one numpy array per
dotted name with a leading batch axis. ``batch_params`` turns columns into Params with vectorised
numpy, so a study of nine validated cases and a sweep of a million sampled scenarios go through the
same conversion (units, delays in steps, compensator gains, loss models).

``unbatch_shared`` then keeps batched only the leaves that differ between cases (the brax /
mujoco_playground domain-randomisation pattern) and returns the matching ``in_axes`` tree.
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from ..core import channel, trajectory
from ..devices import euclidean, human
from ..loops import teleop
from ..io.config import (COMPENSATORS, LOSS_MODELS, CaseSpec, SimSpec, StudyError, StudySpec, as_gain_matrix,
                         channel_is_random)


# ----------------------------------------------------------------------------- columns
def _flatten(d: dict, prefix=""):
    for key, val in d.items():
        if isinstance(val, dict):
            yield from _flatten(val, f"{prefix}{key}.")
        else:
            yield f"{prefix}{key}", val


def _pad_ragged(values: list) -> np.ndarray:
    """Stack rows of different lengths by repeating each row's last entry (hold semantics)."""
    arrays = [np.asarray(v, dtype=float) for v in values]
    length = max(a.shape[0] for a in arrays)
    return np.stack([np.concatenate([a, np.repeat(a[-1:], length - a.shape[0], axis=0)]) for a in arrays])


def category_codes(values, labels) -> np.ndarray:
    """The index of each of ``values`` in ``labels`` (a compensator, a loss model, ...), vectorised over the
    distinct values: a sweep's chunk has 10^5 scenarios but a handful of labels (a Python loop over them took
    2/3 of building a chunk's parameters). A value not in ``labels`` raises ValueError, as ``labels.index``."""
    distinct, inverse = np.unique(np.asarray(values), return_inverse=True)
    return np.array([labels.index(v) for v in distinct], dtype=int)[inverse.reshape(-1)]


def case_columns(cases: list[CaseSpec], dof: int) -> dict[str, np.ndarray]:
    """Validated cases -> columns (dotted name -> array with a leading batch axis)."""
    rows = [dict(_flatten(c.model_dump())) for c in cases]
    cols: dict[str, np.ndarray] = {}
    for key in rows[0]:
        values = [r[key] for r in rows]
        if key == "name":
            continue
        if key == "compensator":
            cols[key] = category_codes(values, COMPENSATORS)
        elif key.endswith("loss_model"):
            cols[key] = category_codes(values, LOSS_MODELS)
        elif key.endswith("delay_ms"):
            cols[key] = np.array([np.nan if v is None else v for v in values], dtype=float)
        elif key == "K":
            cols[key] = np.stack([as_gain_matrix(v, dof) for v in values])
        elif key == "wall.normal":
            cols[key] = np.stack([np.eye(dof)[0] if v is None else np.asarray(v, float) for v in values])
        elif key == "operator.human.retract_force":
            cols[key] = np.array([np.inf if v is None else float(v) for v in values])
        elif key.endswith("force_limit"):
            cols[key] = np.stack([np.broadcast_to(np.inf if v is None else np.asarray(v, float), (dof,)) for v in values])
        elif key.endswith("delay_trace_ms"):
            cols[key] = _pad_ragged([v if v else [0.0] for v in values])
        elif key == "operator.waypoints":
            cols[key] = _pad_ragged([v if v else [[0.0] + [0.0] * dof] for v in values])
        elif any(isinstance(v, list) for v in values) and not all(isinstance(v, list) for v in values):
            cols[key] = np.stack([np.broadcast_to(np.asarray(v, float), (dof,)) for v in values])  # scalar or per-axis
        else:
            cols[key] = np.asarray(values)
    return cols


# ----------------------------------------------------------------------------- params
def _per_axis(col, batch, n):
    """(batch,) or (batch, n) -> (batch, n)."""
    col = np.asarray(col, dtype=float)
    return np.broadcast_to(col[:, None], (batch, n)).copy() if col.ndim == 1 else col


def _steps(ms, dt):
    """Delays in ms as int32 steps; beyond 2^30 steps (longer than any run: the ring clips every delay
    to the run length) they saturate, so sums of two stay inside int32."""
    return np.minimum(np.round(np.asarray(ms) * 1e-3 / dt), 2**30).astype(np.int32)


def channel_params(cols, direction, keys, sim):
    """One direction's ChannelParams from columns (rtt_ms, channel.DIRECTION.*) and per-case raw keys."""
    c = lambda name: cols[f"channel.{direction}.{name}"]
    dt = sim.dt
    base_ms = np.where(np.isnan(c("delay_ms")), cols["rtt_ms"] / 2.0, c("delay_ms"))
    hold = np.maximum(1, np.round(c("trace_dt") / dt)).astype(int)
    if np.any(hold != hold[0]):
        raise StudyError(f"field 'channel.{direction}.trace_dt': must be the same for every case of a batch, got "
                         f"{sorted(set(np.asarray(c('trace_dt')).tolist()))}")
    trace = np.repeat(_steps(c("delay_trace_ms"), dt), hold[0], axis=1)
    gilbert = c("loss_model") == LOSS_MODELS.index("gilbert_elliott")
    return channel.ChannelParams(
        delay_steps=_steps(base_ms, dt),
        jitter_steps=_steps(c("jitter_ms"), dt),
        delay_trace=trace.astype(np.int32),
        p_good_to_bad=np.where(gilbert, c("p_good_to_bad"), 0.0),
        p_bad_to_good=np.where(gilbert, c("p_bad_to_good"), 1.0),
        loss_good=np.asarray(c("loss"), float),
        loss_bad=np.where(gilbert, c("loss_bad"), c("loss")),
        key=keys,
    )


def compensator_gains(cols, batch, n):
    """K of V_ad = K x_err / dT per case: 0 (none), I (accumulator), the K column (gain-K)."""
    code = np.asarray(cols["compensator"])[:, None, None]
    K = np.asarray(cols["K"], dtype=float)
    if K.ndim == 1:
        K = K[:, None, None] * np.eye(n)
    elif K.ndim == 2:
        K = K[:, :, None] * np.eye(n)
    return np.where(code == 0, 0.0, np.where(code == 1, np.eye(n), K))


OPERATOR_SALT = 0x4855  # the human operator's key: the scenario's forward-channel key folded with this


def human_params(cols, forward_keys, amplitude, waypoint_positions) -> human.HumanParams:
    """The human-like operator's parameters: fractions of the scripted excursion made absolute per axis
    (the sinusoid's amplitude or the waypoints' range), the key from the scenario's own key."""
    h = lambda name: np.asarray(cols[f"operator.human.{name}"], dtype=float)  # noqa: E731
    excursion = np.maximum(np.abs(amplitude), np.ptp(waypoint_positions, axis=1))
    keys = jax.vmap(lambda k: jax.random.key_data(jax.random.fold_in(jax.random.wrap_key_data(k), OPERATOR_SALT)))(
        jnp.asarray(forward_keys, jnp.uint32))
    return human.HumanParams(
        enabled=h("enabled"), key=np.asarray(keys), scale_low=h("scale_low"), scale_high=h("scale_high"),
        amplitude_jitter=h("amplitude_jitter"), frequency_jitter=h("frequency_jitter"),
        pause_probability=h("pause_probability"), pause_s=h("pause_s"),
        wobble_amplitude=h("wobble")[:, None] * excursion, wobble_low_hz=h("wobble_low_hz"), wobble_high_hz=h("wobble_high_hz"),
        push_gain=h("push_gain"), push_leak_s=h("push_leak_s"), push_max=h("push_max")[:, None] * excursion,
        retract_force=h("retract_force"), retract_depth=h("retract_depth")[:, None] * excursion, retract_s=h("retract_s"))


def channel_keys(seeds) -> tuple[np.ndarray, np.ndarray]:
    """Raw (forward, backward) PRNG keys from per-case integer seeds."""
    keys = jax.vmap(lambda s: jax.random.key_data(jax.random.split(jax.random.key(s))))(jnp.asarray(seeds, jnp.uint32))
    keys = np.asarray(keys)
    return keys[:, 0], keys[:, 1]


def batch_params(cols: dict[str, np.ndarray], sim: SimSpec, keys=None) -> teleop.Params:
    """Columns -> Params with every leaf batched (numpy). ``keys``: (forward, backward) raw keys;
    default: from the ``seed`` column."""
    n, batch = sim.dof, len(cols["rtt_ms"])
    keys = channel_keys(cols["seed"]) if keys is None else keys
    ax = lambda name: _per_axis(cols[name], batch, n)
    wp = np.asarray(cols["operator.waypoints"], dtype=float)
    scalar = lambda name: np.asarray(cols[name], dtype=float)
    return teleop.Params(
        dt=np.full(batch, sim.dt),
        x0=ax("x0"),
        master=euclidean.DeviceParams(ax("master.mass"), ax("master.damping"), ax("master.force_limit")),
        slave=euclidean.DeviceParams(ax("slave.mass"), ax("slave.damping"), ax("slave.force_limit")),
        operator=euclidean.OperatorParams(
            stiffness=ax("operator.stiffness"), damping=ax("operator.damping"), offset=ax("operator.offset"),
            amplitude=ax("operator.amplitude"), frequency=ax("operator.frequency"), phase=ax("operator.phase"),
            waypoint_times=wp[:, :, 0], waypoint_positions=wp[:, :, 1:],
        ),
        human=human_params(cols, keys[0], ax("operator.amplitude"), wp[:, :, 1:]),
        wall=euclidean.WallParams(scalar("wall.position"), np.asarray(cols["wall.normal"], float),
                                scalar("wall.stiffness"), scalar("wall.damping")),
        slave_pd=euclidean.PDParams(ax("slave_pd.stiffness"), ax("slave_pd.damping"), scalar("slave_pd.feedforward")),
        comp_gain=compensator_gains(cols, batch, n),
        forward=channel_params(cols, "forward", keys[0], sim),
        backward=channel_params(cols, "backward", keys[1], sim),
    )


def _as_jnp(x, float_dtype=None):
    """A jnp array of ``x``; a float one in ``float_dtype`` (default: jax's default float)."""
    x = np.asarray(x)
    if np.issubdtype(x.dtype, np.floating):
        return jnp.asarray(x, dtype=float_dtype or jnp.result_type(float))
    return jnp.asarray(x)


def unbatch_shared(params: teleop.Params):
    """Leaves equal across the batch become unbatched; returns (jnp params, in_axes of 0 / None).

    The first leaf (``dt``) stays batched when every leaf is shared (one case, or identical cases),
    so the batch keeps its size and vmap has an axis to map."""
    leaves, treedef = jax.tree_util.tree_flatten(params)
    shared = [bool(np.all(np.asarray(leaf) == np.asarray(leaf)[:1])) for leaf in leaves]
    if all(shared):
        shared[0] = False
    out = [_as_jnp(np.asarray(leaf)[0] if same else leaf) for leaf, same in zip(leaves, shared)]
    axes = [None if same else 0 for same in shared]
    return jax.tree_util.tree_unflatten(treedef, out), jax.tree_util.tree_unflatten(treedef, axes)


def max_delay_steps(study: StudySpec) -> int:
    """The ring size - 1: sim.max_delay_ms, or the largest delay any case can draw, at most the run's
    step count (a packet delayed by more never arrives within the run, as one delayed by exactly
    that many steps, so the results are the same and the ring stays as small as the run)."""
    ms = study.sim.max_delay_ms if study.sim.max_delay_ms is not None else max(study.one_way_delays_ms, default=0.0)
    return max(1, min(int(math.ceil(ms * 1e-3 / study.sim.dt - 1e-9)), study.sim.steps))


def loop_config(study: StudySpec, **overrides) -> teleop.LoopConfig:
    sim = study.sim
    cfg = teleop.LoopConfig(
        dof=sim.dof, coupled=sim.pc == "coupled", max_delay_steps=max_delay_steps(study),
        steps=sim.steps, record_every=sim.record_every, drift_from_slave_velocity=sim.drift_from_slave_velocity,
        random_channel=any(channel_is_random(c) for c in study.cases),
        human_operator=any(c.operator.human.enabled for c in study.cases),
    )
    return cfg._replace(**overrides)


def study_params(study: StudySpec):
    """(batched Params, in_axes) for every case of the study."""
    return unbatch_shared(batch_params(case_columns(study.cases, study.sim.dof), study.sim))


def stack(trees: list):
    """Per-scenario parameter trees -> one tree with every leaf batched (numpy)."""
    return jax.tree.map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *trees)


def stack_cases(cases):
    """Per-case parameter trees -> (batched params, in_axes): leaves equal across cases stay unbatched."""
    return unbatch_shared(stack(cases))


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


def pose_waypoints(ref):
    """A ``config.ReferenceSpec`` as ``trajectory.PoseWaypoints`` arrays."""
    return trajectory.PoseWaypoints(np.array(ref.times, float), np.array(ref.translations, float), np.array(ref.rotations, float))

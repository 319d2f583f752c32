"""Study configuration: TOML -> validated case specifications, before anything is compiled.

A study file has four tables:

```toml
name = "ch3-1dof-wall"            # required
description = "..."
[sim]                             # static structure (one compilation): dt, duration, dof, pc, ...
[defaults]                        # case parameters shared by every case
[grid]                            # optional: cartesian product, dotted keys allowed ("wall.stiffness")
[[cases]]                         # optional: explicit cases (each also crossed with the grid)
```

Validation (pydantic, ``extra="forbid"``, no NaN/inf) rejects unknown keys and out-of-range values
with the dotted field path and the allowed range; ``StudyError`` carries one message per problem.
"""
from __future__ import annotations

import copy
import itertools
import math
import os
import re
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

NonNeg = Annotated[float, Field(ge=0.0)]
Pos = Annotated[float, Field(gt=0.0)]
Prob = Annotated[float, Field(ge=0.0, le=1.0)]
MAX_STEPS = 2**31 - 2  # the loops count steps in int32


COMPENSATORS = ("none", "accumulator", "gain")  # CaseSpec.compensator, in the order of its integer code
LOSS_MODELS = ("bernoulli", "gilbert_elliott")  # ChannelSpec.loss_model, likewise


class StudyError(ValueError):
    """A configuration error; the message names the offending field and the allowed range."""


class _Strict(BaseModel):
    # strict: no silent coercion (TOML's `duration = true` is not 1 s, `scenarios = 1e12` not an int)
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, validate_default=True, strict=True)


class SimSpec(_Strict):
    dt: Pos = 0.001  # s: the sample time dT of loop, channel and PCs
    duration: Pos = 10.0  # s
    dof: Literal[1, 3] = 1  # 1: rotary devices (rad, N m), 3: translational (m, N)
    pc: Literal["coupled", "concatenated"] = "coupled"  # the PO-PC construction (section 3.3)
    record_every: Annotated[int, Field(ge=0)] = 10  # trajectory decimation for figures (0: none)
    max_delay_ms: NonNeg | None = None  # ring size; default: the largest delay any case can draw
    drift_from_slave_velocity: bool = False  # integrate x~_sd from the slave's velocity instead of V_sd
    # the explicit-stability pre-check (check_explicit_stability): "error" refuses a case beyond the
    # bound before compiling, "warn" runs it (its `stable` verdict will tell), "off" skips the check
    stability_check: Literal["error", "warn", "off"] = "error"

    @property
    def steps(self) -> int:
        return int(round(self.duration / self.dt))

    @model_validator(mode="after")
    def _step_count(self):
        if not 1 <= self.steps <= MAX_STEPS:
            raise ValueError(f"duration / dt = {self.duration:g} / {self.dt:g} rounds to {self.steps} steps; allowed range "
                             f"[1, {MAX_STEPS}] steps (the step counter is int32): change sim.duration or sim.dt")
        return self


class ChannelSpec(_Strict):
    """One direction. ``delay_ms`` defaults to half the case's ``rtt_ms``."""

    delay_ms: NonNeg | None = None  # ms, one way; default rtt_ms / 2
    jitter_ms: NonNeg = 0.0  # extra delay, uniform in [0, jitter_ms]
    delay_trace_ms: list[NonNeg] = []  # extra delay over time, zero-order hold at trace_dt
    trace_dt: Pos = 0.001  # s: the trace's sample time
    loss: Prob = 0.0  # Bernoulli loss probability (the good state's loss for Gilbert-Elliott)
    loss_model: Literal["bernoulli", "gilbert_elliott"] = "bernoulli"
    p_good_to_bad: Prob = 0.0  # Gilbert-Elliott: per packet, good -> bad
    p_bad_to_good: Prob = 1.0  # per packet, bad -> good (mean burst length 1 / p_bad_to_good)
    loss_bad: Prob = 1.0  # loss probability in the bad state


class ChannelsSpec(_Strict):
    forward: ChannelSpec = ChannelSpec()
    backward: ChannelSpec = ChannelSpec()


class DeviceSpec(_Strict):
    mass: Pos | list[Pos] = 0.02  # kg m^2 (rotary) or kg, per axis
    damping: NonNeg | list[NonNeg] = 0.05  # N m s/rad or N s/m, per axis
    # the actuator's peak torque/force per axis (N m or N; None: unlimited): commands beyond it are
    # clipped as the motor would, the passivity observers count the force actually applied
    force_limit: Pos | list[Pos] | None = None


class HumanSpec(_Strict):
    """The human-like operator (``devices.human``), drawn per case from its seed (in sweeps: from the
    scenario's key). Relative sizes are fractions of the scripted target's excursion per axis (the
    sinusoid's amplitude, or the waypoints' range)."""

    enabled: bool = False  # false: the scripted operator exactly
    scale_low: Pos = 0.5  # the arm impedance K_h, B_h: the nominal values x log-uniform [scale_low, scale_high]
    scale_high: Pos = 2.0
    amplitude_jitter: Annotated[float, Field(ge=0.0, lt=1.0)] = 0.15  # the excursion x 1 + U(-j, j) per axis
    frequency_jitter: Annotated[float, Field(ge=0.0, lt=1.0)] = 0.15  # the target's time x 1 + U(-j, j)
    pause_probability: Prob = 0.5  # each of three instants holds the motion with this probability
    pause_s: NonNeg = 0.5  # s, the length of a hold
    wobble: NonNeg = 0.05  # extra low-amplitude movements: two sinusoids, each up to this fraction of the excursion
    wobble_low_hz: Pos = 1.0  # their frequencies, log-uniform in [low, high]
    wobble_high_hz: Pos = 4.0
    push_gain: NonNeg = 0.5  # 1/s: pushing harder while the master falls short of the target (leaky integral)
    push_leak_s: Pos = 2.0  # s
    push_max: NonNeg = 0.2  # the push's limit, a fraction of the excursion
    retract_force: Pos | None = None  # N m or N: above this felt force the hand retracts (None: never)
    retract_depth: NonNeg = 0.1  # how far, a fraction of the excursion
    retract_s: NonNeg = 0.5  # s, how long

    @model_validator(mode="after")
    def _ranges(self):
        if self.scale_low > self.scale_high:
            raise ValueError(f"scale_low ({self.scale_low}) must not exceed scale_high ({self.scale_high})")
        if self.wobble_low_hz > self.wobble_high_hz:
            raise ValueError(f"wobble_low_hz ({self.wobble_low_hz}) must not exceed wobble_high_hz ({self.wobble_high_hz})")
        return self


class OperatorSpec(_Strict):
    stiffness: NonNeg | list[NonNeg] = 5.0  # N m/rad or N/m: the hand's spring to the target
    damping: NonNeg | list[NonNeg] = 0.2  # N m s/rad or N s/m
    offset: float | list[float] = 0.0  # rad or m: target = offset + amplitude sin(2 pi frequency t + phase)
    amplitude: float | list[float] = 0.0  # rad or m (0: the operator holds still)
    frequency: NonNeg | list[NonNeg] = 0.0  # Hz
    phase: float | list[float] = 0.0  # rad
    waypoints: list[list[float]] = []  # [[t, x_1..x_n], ...], t increasing
    human: HumanSpec = HumanSpec()  # a human-like operator on top of this target (off by default)

    @field_validator("waypoints")
    @classmethod
    def _increasing(cls, v):
        times = [w[0] for w in v]
        if any(b <= a for a, b in zip(times, times[1:])):
            raise ValueError("waypoint times must be strictly increasing")
        return v


class WallSpec(_Strict):
    position: float = 1.5  # rad or m along the normal
    normal: list[float] | None = None  # unit normal (dof > 1); default +x
    stiffness: NonNeg = 0.0  # N m/rad or N/m; 0: no wall
    damping: NonNeg = 0.0  # N m s/rad or N s/m, while penetrated


class PDSpec(_Strict):
    stiffness: NonNeg | list[NonNeg] = 10.0  # K_p: N m/rad or N/m
    damping: NonNeg | list[NonNeg] = 0.3  # K_d: N m s/rad or N s/m
    # weight c of the reference velocity in the damping term, K_d (c V_sd - V_s): 0 (default) damps the
    # measured velocity, a passive termination; 1 is Fig. 3.5 verbatim, whose one-step-late V_sd can
    # make the slave port active (devices.pd_force; the termination audit flags it)
    feedforward: Prob = 0.0


class CaseSpec(_Strict):
    name: str = ""
    rtt_ms: NonNeg = 0.0  # ms: round-trip delay, split evenly unless channel.*.delay_ms is set
    compensator: Literal["none", "accumulator", "gain"] = "none"  # drift compensation (3.31) / (3.32)
    K: float | list[float] | list[list[float]] = 0.0025  # gain-K (3.32) / K_T (3.39): eig in (0, 2)
    x0: float | list[float] = 0.0  # rad or m: both devices start at rest here
    seed: Annotated[int, Field(ge=0)] = 0  # the channel's random draws (jitter, loss)
    channel: ChannelsSpec = ChannelsSpec()
    master: DeviceSpec = DeviceSpec()
    slave: DeviceSpec = DeviceSpec()
    operator: OperatorSpec = OperatorSpec()
    wall: WallSpec = WallSpec()
    slave_pd: PDSpec = PDSpec()


def operator_is_idle(case: CaseSpec) -> bool:
    """The scripted operator holds the master where it starts: no waypoints and a constant target
    (amplitude or frequency 0) equal to x0. Such a case runs with every metric 0 unless something else
    (a wall penetrated at the start) moves it."""
    op = case.operator
    if op.waypoints:
        return False
    amplitude, frequency = np.asarray(op.amplitude, float), np.asarray(op.frequency, float)
    constant = np.all((amplitude == 0) | (frequency == 0))
    target = np.asarray(op.offset, float) + amplitude * np.sin(np.asarray(op.phase, float))
    return bool(constant and np.all(target == np.asarray(case.x0, float)))


class StudySpec(_Strict):
    name: str
    description: str = ""
    sim: SimSpec = SimSpec()
    cases: list[CaseSpec]

    @property
    def one_way_delays_ms(self) -> list[float]:
        return [max(_max_delay_ms(c, "forward"), _max_delay_ms(c, "backward")) for c in self.cases]


def as_gain_matrix(K, n: int) -> np.ndarray:
    """A scalar, n diagonal values or an (n, n) matrix as an (n, n) matrix (no range check)."""
    arr = np.asarray(K, dtype=float)
    mat = arr * np.eye(n) if arr.ndim == 0 else (np.diag(arr) if arr.ndim == 1 else arr)
    if mat.shape != (n, n):
        raise StudyError(f"field 'K': expected a scalar, {n} diagonal values or an {n}x{n} matrix, got shape {arr.shape}")
    return mat


def check_open_interval(field: str, values, low=0.0, high=2.0, why="for convergence (3.49)"):
    """Every value in the open interval (low, high), else StudyError naming the field."""
    vals = np.atleast_1d(np.asarray(values, dtype=float))
    if not np.all((vals > low) & (vals < high)):
        raise StudyError(f"field '{field}': must lie in the open interval ({low:g}, {high:g}) {why}, got {vals.tolist()}")


def gain_matrix(K, n: int) -> np.ndarray:
    """K (or K_T) as an (n, n) symmetric matrix with eigenvalues in (0, 2) (3.49); else StudyError."""
    mat = as_gain_matrix(K, n)
    if not np.allclose(mat, mat.T):
        raise StudyError("field 'K': the gain matrix must be symmetric (its eigenvalues must be real)")
    check_open_interval("K", np.linalg.eigvalsh(mat), why="(its eigenvalues) for convergence (3.49)")
    return mat


def rotational_gain(k_R) -> float:
    """k_R of the SE(3) compensator (3.39), in (0, 2) (3.49); else StudyError."""
    check_open_interval("k_R", k_R)
    return float(k_R)


def channel_is_random(case) -> bool:
    """Whether a case's channel can lose packets or jitter in either direction (else its delays are
    deterministic and the rollout may skip the per-packet draws, ``channel.sample_phase``)."""
    for ch in (case.channel.forward, case.channel.backward):
        if ch.jitter_ms > 0 or ch.loss > 0:
            return True
        if ch.loss_model == "gilbert_elliott" and ch.p_good_to_bad > 0 and ch.loss_bad > 0:
            return True
    return False


def _max_delay_ms(case: CaseSpec, direction: str) -> float:
    ch: ChannelSpec = getattr(case.channel, direction)
    base = case.rtt_ms / 2.0 if ch.delay_ms is None else ch.delay_ms
    return base + ch.jitter_ms + max(ch.delay_trace_ms, default=0.0)


def _deep_merge(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for key, val in over.items():
        if isinstance(val, dict) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], val)
        else:
            out[key] = copy.deepcopy(val)
    return out


def parse_overrides(items: list[str]) -> dict:
    """``--set KEY=VALUE`` items -> one nested dict to merge over a config file's table. KEY is a TOML key
    (dotted, quoted parts allowed: ``params."channel.forward.loss"``), VALUE a TOML value (``5``, ``[1, 2]``,
    ``"none"``, ``true``); a VALUE that is not TOML is taken as a string (``compensator=gain``).

    Example::

        >>> import tdpa_jax
        >>> tdpa_jax.parse_overrides(["sim.duration=2", "defaults.compensator=gain"])
        {'sim': {'duration': 2}, 'defaults': {'compensator': 'gain'}}
    """
    import tomllib

    merged: dict = {}
    for item in items:
        quoted, split = None, -1
        for i, ch in enumerate(item):  # the first '=' outside quotes
            if ch in "\"'" and quoted in (None, ch):
                quoted = None if quoted else ch
            elif ch == "=" and quoted is None:
                split = i
                break
        key, value = item[:split].strip(), item[split + 1:].strip()
        if split <= 0 or not value:
            raise StudyError(f"--set {item!r}: needs KEY=VALUE, e.g. --set sim.duration=5 or --set defaults.rtt_ms=200")
        try:
            table = tomllib.loads(f"{key} = {value}")
        except tomllib.TOMLDecodeError:
            try:
                table = tomllib.loads(f"{key} = {_toml_string(value)}")
            except tomllib.TOMLDecodeError:
                raise StudyError(f"--set {item!r}: '{key}' is not a TOML key (dotted names; quote a part that "
                                 f"holds dots: params.\"channel.forward.loss\"=0.1)") from None
        merged = _deep_merge(merged, table)
    return merged


def load_config(path_or_name: str, builtins: dict, what: str, parse, overrides: dict | None = None):
    """A built-in config by name or a TOML path, ``overrides`` (``parse_overrides``) merged over its table,
    validated by ``parse(raw, folder)``; every failure is a StudyError naming the file."""
    from .storage import read_toml

    path = builtins.get(path_or_name, Path(path_or_name))
    raw = _deep_merge(read_toml(path, f"{what} (built-ins: {', '.join(builtins)})", StudyError), overrides or {})
    try:
        return parse(raw, path.parent)
    except StudyError as err:
        raise StudyError(f"{path}: {err}") from None


def _toml_string(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _dotted(key: str, val) -> dict:
    for part in reversed(key.split(".")):
        val = {part: val}
    return val


def _format(err: ValidationError, where: str) -> list[str]:
    msgs = []
    for e in err.errors():
        loc = ".".join(str(p) for p in e["loc"] if not str(p).startswith(("float", "list", "int")))
        msg = e["msg"]
        msgs.append(f"{where}field '{loc}': {msg} (got {e.get('input')!r})")
    return msgs


def _reject_nonfinite(obj, path=""):
    """TOML allows nan/inf literals; reject them anywhere with the key path."""
    if isinstance(obj, float) and not math.isfinite(obj):
        raise StudyError(f"field '{path.lstrip('.')}': NaN and infinite values are not allowed (got {obj})")
    if isinstance(obj, dict):
        for k, v in obj.items():
            _reject_nonfinite(v, f"{path}.{k}")
    if isinstance(obj, list):
        for i, v in enumerate(obj):
            _reject_nonfinite(v, f"{path}[{i}]")


def _grid_label(key: str, val) -> str:
    """'rtt_ms', 100 -> 'rtt100'; 'compensator', 'gain' -> 'gain'; characters that are unsafe in a
    file name (a list value's brackets and spaces) mapped to '_'."""
    if isinstance(val, str):
        label = val
    else:
        short = key.split(".")[-1].removesuffix("_ms")
        label = f"{short}{val:g}" if isinstance(val, (int, float)) else f"{short}{val}"
    return re.sub(r"[^A-Za-z0-9_.,+=@-]+", "_", label).strip("_") or "v"


SAFE_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.,+=@-]{0,127}")


def check_name(field: str, name: str):
    """Study and case names become file and directory names (``case-<name>.png``, ``tdpa-runs/<study>``):
    letters, digits and _ . , + = @ -, not starting with '.' or '-', no '..', at most 128 characters."""
    if not isinstance(name, str) or not SAFE_NAME.fullmatch(name) or ".." in name:
        raise StudyError(f"field '{field}': {name!r} is not a safe file name: use letters, digits and _ . , + = @ - "
                         "(not starting with '.' or '-', no '..', 1 to 128 characters)")


TOP_KEYS = {"name", "description", "kind", "sim", "defaults", "grid", "cases"}


def expand_cases(raw: dict, case_model, sim_model, file_names: bool = True):
    """defaults x cases x grid -> ([validated cases], validated sim); raises StudyError listing every problem.

    Shared by every kind of study: ``case_model`` and ``sim_model`` are the pydantic models.
    ``file_names``: the study and case names must be safe file names (``check_name``); False only for
    internal validation studies, whose case names are labels in messages and name no file."""
    _reject_nonfinite(raw)
    unknown = sorted(set(raw) - TOP_KEYS)
    if unknown:
        raise StudyError(f"unknown top-level key(s) {unknown}; allowed: {sorted(TOP_KEYS)}")
    if not raw.get("name"):
        raise StudyError("field 'name': a study needs a name")
    if file_names:
        check_name("name", raw["name"])
    grid = raw.get("grid", {})
    for key, values in grid.items():
        if not isinstance(values, list) or not values:
            raise StudyError(f"field 'grid.{key}': a grid axis needs a non-empty list of values")
    defaults = raw.get("defaults", {})
    explicit = raw.get("cases") or [{}]
    errors, cases = [], []
    for i, case in enumerate(explicit):
        for combo in itertools.product(*grid.values()):
            merged = _deep_merge(defaults, case)
            for key, val in zip(grid, combo):
                merged = _deep_merge(merged, _dotted(key, val))
            suffix = "-".join(_grid_label(k, v) for k, v in zip(grid, combo))
            merged["name"] = "-".join(filter(None, [merged.get("name", ""), suffix])) or f"case{i}"
            try:
                if file_names:
                    check_name(f"cases[{i}].name", merged["name"])
                cases.append(case_model.model_validate(merged))
            except ValidationError as err:
                errors += _format(err, f"case '{merged['name']}': ")
            except StudyError as err:
                errors.append(f"case '{merged['name']}': {err}")
    try:
        sim = sim_model.model_validate(raw.get("sim", {}))
    except ValidationError as err:
        errors += _format(err, "sim: ")
        sim = None
    if errors:
        raise StudyError("invalid study:\n  " + "\n  ".join(errors))
    return cases, sim


def parse_study(raw: dict, file_names: bool = True) -> StudySpec:
    """Expand defaults x cases x grid and validate everything; raises StudyError. ``file_names``:
    see ``expand_cases``."""
    if raw.get("kind", "teleop") != "teleop":
        raise StudyError(f"field 'kind': this parser reads 'teleop' studies, got {raw.get('kind')!r}")
    cases, sim = expand_cases(raw, CaseSpec, SimSpec, file_names)
    study = StudySpec(name=raw["name"], description=raw.get("description", ""), sim=sim, cases=cases)
    _check_dimensions(study)
    for direction in ("forward", "backward"):
        trace_dts = sorted({getattr(c.channel, direction).trace_dt for c in study.cases})
        if len(trace_dts) > 1:
            raise StudyError(f"field 'channel.{direction}.trace_dt': must be the same for every case of a study "
                             f"(one delay-trace grid a batch), got {trace_dts}")
    check_explicit_stability(study)
    if sim.max_delay_ms is not None:
        for case, d in zip(study.cases, study.one_way_delays_ms):
            if d > sim.max_delay_ms + 1e-9:
                raise StudyError(
                    f"case '{case.name}': a one-way delay of up to {d} ms (delay + jitter + trace) exceeds "
                    f"the channel buffer: 'sim.max_delay_ms' = {sim.max_delay_ms}; allowed range [0, {sim.max_delay_ms}]"
                )
    return study


def _check_dimensions(study: StudySpec):
    n = study.sim.dof
    for case in study.cases:
        for path, val in [
            ("x0", case.x0), ("master.mass", case.master.mass), ("slave.mass", case.slave.mass),
            ("operator.offset", case.operator.offset), ("operator.amplitude", case.operator.amplitude),
            ("slave_pd.stiffness", case.slave_pd.stiffness), ("wall.normal", case.wall.normal),
        ]:
            if isinstance(val, list) and len(val) != n:
                raise StudyError(f"case '{case.name}': field '{path}' has {len(val)} values, the study has dof = {n}")
        for w in case.operator.waypoints:
            if len(w) != n + 1:
                raise StudyError(f"case '{case.name}': field 'operator.waypoints' rows must be [t, x_1..x_{n}]")
        if case.compensator == "gain":
            try:
                gain_matrix(case.K, n)
            except StudyError as err:
                raise StudyError(f"case '{case.name}': {err}") from None
        if case.wall.normal is not None and not np.isclose(np.linalg.norm(case.wall.normal), 1.0, atol=1e-6):
            raise StudyError(f"case '{case.name}': field 'wall.normal' must be a unit vector")


def step_spectral_radius(mass, implicit_damping, stiffness, explicit_damping, dt) -> float:
    """Spectral radius of one axis' semi-implicit Euler step (``devices.device_step``) under an
    explicit spring-damper: V+ = (V + dt (-k x - b V) / m) / (1 + dt d / m), x+ = x + dt V+."""
    s = 1.0 / (1.0 + dt * implicit_damping / mass)
    keep = s * (1.0 - dt * explicit_damping / mass)
    step = np.array([[1.0 - s * dt * dt * stiffness / mass, dt * keep], [-s * dt * stiffness / mass, keep]])
    return float(np.max(np.abs(np.linalg.eigvals(step))))


def _largest_stable_stiffness(mass, implicit_damping, explicit_damping, dt) -> float:
    """The stiffness beyond which the step above diverges (bisection; 0 if none is stable)."""
    stable = lambda k: step_spectral_radius(mass, implicit_damping, k, explicit_damping, dt) <= 1.0 + 1e-12
    if not stable(0.0):
        return 0.0
    low, high = 0.0, 4.0 * mass / dt**2 + 1.0  # the undamped bound; implicit damping extends it
    while stable(high):
        if high > 1e30:
            return float("inf")
        low, high = high, 2.0 * high
    for _ in range(60):
        mid = 0.5 * (low + high)
        low, high = (mid, high) if stable(mid) else (low, mid)
    return low


def _axis(value, i):
    return value[i] if isinstance(value, list) else value


def check_explicit_stability(study: StudySpec, warn=None):
    """The explicit-stability pre-check of the Euclidean loop, before anything is compiled.

    Per case and axis, the linear spring-dampers each device feels are explicit in the loop, the
    device's own damping implicit (``devices.device_step``): the slave feels its PD and, in contact,
    the wall (worst case: both on every axis); the master feels the operator impedance and, through
    F_s at zero delay, the slave PD. A step whose spectral radius exceeds 1 diverges (a 1e6 N m/rad
    wall on a 0.02 kg m^2 slave at dT = 1 ms grew to 1e22 J). ``sim.stability_check = "error"``
    raises StudyError naming the case, the field and its allowed range; "warn" calls ``warn(message)``
    (default: warnings.warn) and lets the run's ``stable`` verdict tell; "off" skips the check."""
    mode, dt = study.sim.stability_check, study.sim.dt
    if mode == "off":
        return
    for case in study.cases:
        wall_k = case.wall.stiffness
        wall_b = case.wall.damping if wall_k > 0 else 0.0
        for i in range(study.sim.dof):
            kp, kd = _axis(case.slave_pd.stiffness, i), _axis(case.slave_pd.damping, i)
            sides = [
                ("slave", _axis(case.slave.mass, i), _axis(case.slave.damping, i), kp + wall_k, kd + wall_b,
                 "slave_pd.stiffness + wall.stiffness" if wall_k > 0 else "slave_pd.stiffness"),
                ("master", _axis(case.master.mass, i), _axis(case.master.damping, i),
                 _axis(case.operator.stiffness, i) + kp, _axis(case.operator.damping, i) + kd,
                 "operator.stiffness + slave_pd.stiffness"),
            ]
            for side, mass, damping, k, b, field in sides:
                radius = step_spectral_radius(mass, damping, k, b, dt)
                if radius <= 1.0 + 1e-12:
                    continue
                k_max = _largest_stable_stiffness(mass, damping, b, dt)
                msg = (f"case '{case.name}': the {side} (axis {i}) is beyond the explicit-stability bound at "
                       f"sim.dt = {dt:g}: field '{field}' = {k:g} with {side}.mass = {mass:g} and explicit damping "
                       f"{b:g} gives a step spectral radius {radius:.3g} > 1 (the run diverges); allowed range "
                       f"[0, {k_max:.4g}] at this mass, damping and dt (lower the stiffness or sim.dt, raise the "
                       f"mass, or set sim.stability_check = \"warn\" to run it anyway)")
                if mode == "error":
                    raise StudyError(msg)
                if warn is None:
                    import warnings

                    warnings.warn(msg, stacklevel=2)
                else:
                    warn(msg)


def check_out_dir(out_dir: Path):
    """An output directory may be missing or a writable directory, never a file; checked before
    anything is computed (the nearest existing parent of a missing one must be writable)."""
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise StudyError(f"--out {out_dir}: exists and is not a directory")
    existing = next(p for p in [out_dir, *out_dir.absolute().parents] if p.exists())
    if not existing.is_dir() or not os.access(existing, os.W_OK | os.X_OK):
        raise StudyError(f"--out {out_dir}: {existing} is not writable; choose another --out")


RUN_RECORD = "run.json"  # a study run's provenance and file list (``euclidean_study.write_all``)


def check_run_dir(out_dir: Path, study_name: str):
    """``check_out_dir``, and a folder that holds another study's run (its run.json, or the summary.json
    of a run before run.json existed) is refused: the outputs of two studies are never mixed."""
    import json

    out_dir = Path(out_dir)
    check_out_dir(out_dir)
    for record in (RUN_RECORD, "summary.json"):
        try:
            previous = json.loads((out_dir / record).read_text()).get("study")
        except (OSError, ValueError, AttributeError):
            continue
        if previous is not None and previous != study_name:
            raise StudyError(f"--out {out_dir}: holds the results of study '{previous}' ({record}); choose another "
                             f"--out or delete that folder (a run replaces only its own study's files)")
        return


def check_writable_file(path: Path, field: str):
    """A file to be written: not a directory, and its nearest existing folder writable."""
    path = Path(path)
    if path.is_dir():
        raise StudyError(f"{field} {path}: is a directory, expected a file")
    existing = next(p for p in path.absolute().parents if p.exists())
    if not existing.is_dir() or not os.access(existing, os.W_OK | os.X_OK):
        raise StudyError(f"{field} {path}: {existing} is not a writable folder")


# ----------------------------------------------------------------------------- shared by the SE(3) and SAM kinds
Gain = float | list[float] | list[list[float]]  # scalar, diagonal or matrix; definiteness checked below


class ReferenceSpec(_Strict):
    """Tool-pose offsets from the initial pose through waypoints (min-jerk blends, holds outside)."""

    times: list[NonNeg] = [0.0, 1.0, 4.0, 5.0, 8.0]
    translations: list[list[float]] = [[0, 0, 0], [0, 0, 0], [0.6, 0.2, -0.4], [0.6, 0.2, -0.4], [0, 0, 0]]
    rotations: list[list[float]] = [[0, 0, 0], [0, 0, 0], [0, 0.3, 0.3], [0, 0.3, 0.3], [0, 0, 0]]


def symmetric_gain(field: str, K, definite: bool) -> np.ndarray:
    """A 6x6 gain (scalar, diagonal or matrix) that is symmetric and positive (semi-)definite, else StudyError."""
    try:
        mat = as_gain_matrix(K, 6)
    except StudyError as err:
        raise StudyError(str(err).replace("'K'", f"'{field}'")) from None
    if not np.allclose(mat, mat.T):
        raise StudyError(f"field '{field}': the gain matrix must be symmetric")
    eig = np.linalg.eigvalsh(mat)
    if (eig.min() <= 0) if definite else (eig.min() < 0):
        kind = "positive definite" if definite else "positive semi-definite"
        raise StudyError(f"field '{field}': must be {kind} (eigenvalues {'> 0' if definite else '>= 0'}), got eigenvalues {eig.round(6).tolist()}")
    return mat


def check_reference(ref: ReferenceSpec, where: str = "reference"):
    if len(ref.times) < 2 or np.any(np.diff(ref.times) <= 0):
        raise StudyError(f"field '{where}.times': needs at least 2 strictly increasing times, got {ref.times}")
    for field in ("translations", "rotations"):
        rows = getattr(ref, field)
        if len(rows) != len(ref.times) or any(len(r) != 3 for r in rows):
            raise StudyError(f"field '{where}.{field}': needs one [x, y, z] row per time ({len(ref.times)}), got {rows}")

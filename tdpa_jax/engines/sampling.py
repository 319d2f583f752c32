"""Sweep configurations and scenario sampling for Monte Carlo studies.

A sweep file starts from a study of any kind, its ``[sim]`` and its first case as ``[defaults]``
(``base = "ch3-1dof-wall"``, ``base = "ch5-sam-teleop"`` or a path; both may be overridden), and
declares per case parameter (the dotted case fields of the base's kind, ``kinds``):

```toml
[params]
"wall.stiffness" = 500.0                                  # fixed
"slave_pd.stiffness" = { grid = [5.0, 10.0, 20.0] }       # grid: scenario i takes point i mod G
rtt_ms = { dist = "uniform", low = 0, high = 1000 }
K = { dist = "log_uniform", low = 1e-4, high = 1.0 }
"slave.mass" = { dist = "normal", mean = 0.02, std = 0.004, low = 0.01, high = 0.03 }  # truncated
compensator = { dist = "choice", values = ["none", "accumulator", "gain"] }
"channel.backward.loss" = { same_as = "channel.forward.loss" }
```

Scenario i draws from ``fold_in(fold_in(key(seed), i), crc32(name))`` for each parameter: a result
never depends on chunk size, device count, or which other parameters are swept. Delays in ms are
rounded to the step grid at sampling time, so the results table holds the value the rollout used
(``rtt_ms`` to even steps, since it is split equally between the two directions).

Every distribution's support (low/high, grid points, choices) is validated against the field's
allowed range with the kind's study validator before anything is compiled; a field that changes the
compiled structure (the SE(3) kinds' ``pc``, ``master_filter.enabled``) is refused, naming it.
"""
from __future__ import annotations

import functools
import hashlib
import json
import zlib
from pathlib import Path
from typing import Annotated, Any, Literal

import jax
import jax.numpy as jnp
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from ..io.config import StudyError, _deep_merge, _dotted, _format, _reject_nonfinite, load_config
from ..kinds import BUILTIN_DIR, DEFAULT_KIND, KINDS, get_kind, load_study, resolve_study


MAX_SCENARIOS = 2**31 - 1


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)


class Distribution(_Strict):
    dist: Literal["uniform", "log_uniform", "normal", "choice"] | None = None  # one of dist, grid, same_as
    low: float | None = None  # bounds of uniform and log_uniform (0 < low), truncation of normal
    high: float | None = None
    mean: float | None = None  # normal
    std: Annotated[float, Field(ge=0.0)] | None = None  # normal
    values: list[Any] | None = None  # choice: drawn with equal probability
    grid: list[Any] | None = None  # the values in turn, scenario i taking grid[i % len(grid)]
    same_as: str | None = None  # another swept parameter's value, scenario by scenario

    @model_validator(mode="after")
    def _shape(self):
        kinds = [self.dist is not None, self.grid is not None, self.same_as is not None]
        if sum(kinds) != 1:
            raise ValueError("give exactly one of 'dist', 'grid' or 'same_as'")
        if self.grid is not None and not self.grid:
            raise ValueError("a grid needs at least one point")
        if self.dist in ("uniform", "log_uniform", "normal"):
            if self.low is None or self.high is None:
                raise ValueError(f"'{self.dist}' needs 'low' and 'high'")
            if self.low > self.high:
                raise ValueError(f"low ({self.low}) must not exceed high ({self.high})")
        if self.dist == "log_uniform" and self.low is not None and self.low <= 0:
            raise ValueError(f"log_uniform needs 0 < low, got low = {self.low}")
        if self.dist == "normal" and (self.mean is None or self.std is None):
            raise ValueError("'normal' needs 'mean' and 'std' (and the bounds 'low', 'high')")
        if self.dist == "choice" and not self.values:
            raise ValueError("'choice' needs a non-empty list 'values'")
        return self

    def support(self) -> list:
        """The values whose validity implies the validity of every draw."""
        if self.grid is not None:
            return list(self.grid)
        if self.dist == "choice":
            return list(self.values)
        return [self.low, self.high]


class CheckSpec(_Strict):
    """Tolerances of ``tdpa-jax check``: |now - baseline| <= atol + rtol |baseline| per scenario."""

    rtol: Annotated[float, Field(ge=0.0)] = 1e-6  # relative tolerance per metric and scenario
    atol: Annotated[float, Field(ge=0.0)] = 1e-9  # absolute tolerance
    metrics: list[str] | None = None  # default: every metric
    per_metric: dict[str, dict[str, Annotated[float, Field(ge=0.0)]]] = {}  # {metric: {rtol, atol}} overrides


class QuickSpec(_Strict):
    scenarios: Annotated[int, Field(ge=1, le=MAX_SCENARIOS)] = 256  # --quick: fewer scenarios
    duration: Annotated[float, Field(gt=0.0)] | None = None  # s: a shorter sim.duration
    chunk_size: Annotated[int, Field(ge=1)] | None = None


class SweepSpec(_Strict):
    name: str  # the output's name (a safe file name)
    description: str = ""
    base: str | None = None  # the study (built-in or TOML path) whose [sim] and first case start the sweep
    kind: str = DEFAULT_KIND  # the base study's kind (``kinds``)
    scenarios: Annotated[int, Field(ge=1, le=MAX_SCENARIOS)]  # scenario ids are folded into the keys as uint32
    seed: Annotated[int, Field(ge=0)] = 0  # scenario i draws from (seed, i) alone
    chunk_size: Annotated[int, Field(ge=1, le=MAX_SCENARIOS)] = 1024  # scenarios a compiled batch (32768+ on a GPU)
    axes: list[str] = []  # two swept parameters for the maps
    sim: Any  # the kind's sim model, validated by parse_sweep
    defaults: dict = {}  # case fields over the base's first case
    params: dict[str, Any] = {}  # case field -> a value or a distribution (below)
    quick: QuickSpec = QuickSpec()
    check: CheckSpec = CheckSpec()

    def distributions(self) -> dict[str, Distribution | Any]:
        return {k: (Distribution.model_validate(v) if isinstance(v, dict) else v) for k, v in self.params.items()}

    def config_hash(self) -> str:
        config = self.model_dump()
        if config["kind"] == DEFAULT_KIND:  # as before kinds were plug-ins: Euclidean sweeps keep their hashes
            del config["kind"]
        return hashlib.sha256(json.dumps(config, sort_keys=True).encode()).hexdigest()[:16]

    def study_kind(self):
        return get_kind(self.kind)

    def base_case(self):
        return self.study_kind().case_model.model_validate(_deep_merge(self.defaults, {"name": "base"}))


SWEEP_KEYS = set(SweepSpec.model_fields)


def log_axes(axes: list[str], params: dict) -> list[str]:
    """The configured axes whose parameter is drawn log-uniformly (the maps draw them on a log scale)."""
    return [a for a in axes if isinstance(params.get(a), dict) and params[a].get("dist") == "log_uniform"]


def parse_sweep(raw: dict, base_dir: Path | None = None, quick: bool = False) -> SweepSpec:
    """Validate a sweep (merging its base study); raises StudyError naming the key."""
    _reject_nonfinite(raw)
    unknown = sorted(set(raw) - SWEEP_KEYS)
    if unknown:
        raise StudyError(f"unknown top-level key(s) {unknown}; allowed: {sorted(SWEEP_KEYS)}")
    raw = dict(raw)
    sim, defaults, kind = {}, {}, raw.get("kind", DEFAULT_KIND)
    if raw.get("base"):
        base_name = raw["base"]
        path = Path(base_name) if base_dir is None or Path(base_name).is_absolute() else base_dir / base_name
        base = load_study(path) if path.suffix == ".toml" and path.exists() else resolve_study(base_name)
        base_kind = getattr(base, "kind", DEFAULT_KIND)
        if "kind" in raw and raw["kind"] != base_kind:
            raise StudyError(f"field 'kind': {raw['kind']!r}, but the base study '{base_name}' is a {base_kind!r} study")
        kind = base_kind
        sim = base.sim.model_dump()
        defaults = base.cases[0].model_dump(exclude={"name"})
    study_kind = get_kind(kind)
    if study_kind.sweep is None:
        raise StudyError(f"field 'base': '{kind}' studies cannot be swept yet; kinds with sweeps: "
                         f"{', '.join(k for k, v in KINDS.items() if v.sweep is not None)}")
    raw["kind"] = kind
    try:
        raw["sim"] = study_kind.sim_model.model_validate(_deep_merge(sim, raw.get("sim", {})))
    except ValidationError as err:
        raise StudyError("invalid sweep:\n  " + "\n  ".join(_format(err, "sim: "))) from None
    raw["defaults"] = _deep_merge(defaults, raw.get("defaults", {}))
    for key in ("scenarios",):
        if key not in raw:
            raise StudyError(f"field '{key}': required")
    try:
        sweep = SweepSpec.model_validate(raw)
    except ValidationError as err:
        raise StudyError("invalid sweep:\n  " + "\n  ".join(_format(err, ""))) from None
    try:
        sweep.base_case()
    except ValidationError as err:
        raise StudyError(f"invalid sweep defaults for a '{sweep.kind}' study:\n  "
                         + "\n  ".join(_format(err, "defaults: "))) from None
    if quick:
        q = sweep.quick
        sim = sweep.sim.model_copy(update={"duration": q.duration} if q.duration else {})
        sweep = sweep.model_copy(update={"scenarios": q.scenarios, "sim": sim, "chunk_size": q.chunk_size or sweep.chunk_size})
    _validate_params(sweep)
    return sweep


def builtin_sweeps() -> dict[str, Path]:
    return {p.stem: p for p in sorted((BUILTIN_DIR / "sweeps").glob("*.toml"))}


def load_sweep(path_or_name: str, quick: bool = False, overrides: dict | None = None) -> SweepSpec:
    """A sweep TOML path, or a built-in sweep name (listed by ``tdpa-jax studies``); ``overrides``
    (``config.parse_overrides``: the CLI's ``--set``) are merged over its table before validation.

    Example::

        >>> import tdpa_jax
        >>> sweep = tdpa_jax.load_sweep("mc-1dof-stability", quick=True)  # its [quick] table: 128 scenarios
        >>> sweep.scenarios, sweep.axes
        (128, ['rtt_ms', 'channel.forward.loss'])
    """
    if quick and overrides:  # an explicit --set wins over the [quick] table's size
        sizes = {"scenarios": overrides.get("scenarios"), "chunk_size": overrides.get("chunk_size"),
                 "duration": (overrides.get("sim") or {}).get("duration")}
        overrides = {**overrides, "quick": {**overrides.get("quick", {}),
                                            **{k: v for k, v in sizes.items() if v is not None}}}
    return load_config(path_or_name, builtin_sweeps(), "sweep config",
                       lambda raw, folder: parse_sweep(raw, folder, quick), overrides)


def _validate_params(sweep: SweepSpec):
    kind = sweep.study_kind()
    support = kind.sweep
    dists = {}
    for name, spec in sweep.params.items():
        kind.check_field(name, "params")
        if name in support.static_fields:
            raise StudyError(f"params.{name}: cannot be swept: {support.static_fields[name]} (one compilation a "
                             f"sweep); run one sweep per value, setting it in [defaults]")
        try:
            dists[name] = Distribution.model_validate(spec) if isinstance(spec, dict) else spec
        except ValidationError as err:
            raise StudyError("params: " + "; ".join(_format(err, f"'{name}' "))) from None
    for name, d in dists.items():
        if isinstance(d, Distribution) and d.same_as is not None and d.same_as not in dists:
            raise StudyError(f"params.{name}: same_as '{d.same_as}' is not a swept parameter")
        if isinstance(d, Distribution) and name in support.categorical and d.dist not in (None, "choice"):
            raise StudyError(f"params.{name}: a categorical parameter takes 'choice' or 'grid', not '{d.dist}'")
    base = sweep.base_case()
    for name, (other, value) in support.requires.items():
        if name in dists and other not in dists and getattr(base, other) != value:
            raise StudyError(f"params.{name} is swept but the {other} is fixed at '{getattr(base, other)}', "
                             f"which ignores {name}: set defaults.{other} = \"{value}\" or sweep '{other}'")
    for axis in sweep.axes:
        if axis not in dists:
            raise StudyError(f"field 'axes': '{axis}' is not a swept parameter ({', '.join(dists)})")
    # Every support point, set alone on the base case (with the setting it requires), must be valid.
    cases = [_deep_merge(sweep.defaults, {"name": "defaults"})]
    for name, d in dists.items():
        values = d.support() if isinstance(d, Distribution) and d.same_as is None else ([] if isinstance(d, Distribution) else [d])
        for v in values:
            over = _dotted(name, v)
            if name in support.requires:
                other, value = support.requires[name]
                over = _deep_merge(over, _dotted(other, value))
            cases.append(_deep_merge(_deep_merge(sweep.defaults, over), {"name": f"params.{name} = {v!r}"}))
    # delays are checked against the buffer (sim.max_delay_ms) through the kind's study validator
    kind.parse({"name": sweep.name, "kind": sweep.kind, "sim": sweep.sim.model_dump(), "cases": cases}, file_names=False)


# ----------------------------------------------------------------------------- sampling
def host_device():
    """This process's CPU device, where a sweep's host-side jax work runs (the draws, the verdicts of a collected
    chunk): on a GPU, work given to the card queues behind the chunk it is running, so the next chunk's
    parameters waited for the running chunk, and a chunk's collection for the next one (the pipeline ran
    serially). The default device where no CPU backend is enabled (``JAX_PLATFORMS=cuda``)."""
    try:
        return jax.local_devices(backend="cpu")[0]
    except RuntimeError:
        return jax.local_devices()[0]


def on_host(tree):
    """``tree`` (numpy or jax arrays) committed to ``host_device()``: jax operations on it run there."""
    return jax.device_put(tree, host_device())


def _name_salt(name: str) -> int:
    return zlib.crc32(name.encode()) & 0x7FFFFFFF


# XLA's default optimisation level (3) spent 1.6 s of a sweep's first compile on these few threefry calls on a
# CPU; level 2 compiles them in 0.5 s and draws a chunk of 131072 in 0.04 s instead of 0.03 s, with the same
# bits (integer arithmetic and an exact bits-to-float conversion).
@functools.partial(jax.jit, compiler_options={"xla_backend_optimization_level": 2})
def _scenario_draws(seed, ids, salts):
    """Uniforms u[i, j] from fold_in(fold_in(key(seed), id_i), salt_j), and the channel keys of each
    scenario (split of fold_in(root_i, crc32("channel"))). One compiled function per shape."""
    uniform_dtype = jax.dtypes.canonicalize_dtype(jnp.float64)

    def one(i):
        root = jax.random.fold_in(jax.random.key(seed), i)
        # float64 draws where x64 is on; float32 without a truncation warning where it is off
        u = jax.vmap(lambda s: jax.random.uniform(jax.random.fold_in(root, s), (), uniform_dtype))(salts)
        channel_keys = jax.random.split(jax.random.fold_in(root, _name_salt("channel")))
        return u, jax.random.key_data(channel_keys)

    return jax.vmap(one)(ids)


def _draw(d: Distribution, u: np.ndarray):
    """Transform uniforms into the distribution's values (inverse CDF)."""
    if d.dist == "uniform":
        return d.low + u * (d.high - d.low)
    if d.dist == "log_uniform":
        return np.exp(np.log(d.low) + u * (np.log(d.high) - np.log(d.low)))
    if d.dist == "normal":
        if d.std == 0:
            return np.full(u.shape, np.clip(d.mean, d.low, d.high))
        from jax.scipy.special import ndtr, ndtri

        a, b = (np.asarray(ndtr(on_host((np.array([d.low, d.high]) - d.mean) / d.std))))
        z = np.asarray(ndtri(on_host(a + u * (b - a))))
        return np.clip(d.mean + d.std * z, d.low, d.high)
    idx = np.minimum((u * len(d.values)).astype(int), len(d.values) - 1)
    return np.asarray(d.values, dtype=object)[idx]


def _quantize_ms(name: str, values, dt: float):
    step_ms = dt * 1e3 * (2 if name == "rtt_ms" else 1)
    if name == "rtt_ms" or name.endswith(("delay_ms", "jitter_ms")):
        return np.round(np.asarray(values, float) / step_ms) * step_ms
    return values


def sample(sweep: SweepSpec, ids: np.ndarray, typical: bool = False):
    """The swept parameters' values for scenario ids (arrays of len(ids)) and the scenarios' raw
    (forward, backward) channel keys; both depend on (seed, i) only.

    ``typical``: every drawn value at its distribution's median (u = 0.5) and all-zero keys, of the same
    types and shapes, without drawing (nor compiling the draws): parameters to compile a chunk program from
    while the real scenarios are drawn (``ChunkRunner``). jax must run with x64 (the draws are float64);
    the CLI ensures it for its process.
    """
    dists = sweep.distributions()
    drawn = [n for n, d in dists.items() if isinstance(d, Distribution) and d.dist is not None]
    salts = on_host(np.asarray([_name_salt(n) for n in drawn] or [0], np.uint32))
    ids_on_host = on_host(np.asarray(ids, np.uint32))
    if typical:
        shapes = jax.eval_shape(_scenario_draws, sweep.seed, ids_on_host, salts)
        u, keys = np.full(shapes[0].shape, 0.5, shapes[0].dtype), np.zeros(shapes[1].shape, shapes[1].dtype)
    else:
        u, keys = map(np.asarray, _scenario_draws(sweep.seed, ids_on_host, salts))
    grid_names = [n for n, d in dists.items() if isinstance(d, Distribution) and d.grid is not None]
    grid_sizes = [len(dists[n].grid) for n in grid_names]
    out: dict[str, np.ndarray] = {}
    for name, d in dists.items():
        if not isinstance(d, Distribution):
            out[name] = np.full(len(ids), d, dtype=object if isinstance(d, (str, list)) else None)
        elif d.grid is not None:
            j = grid_names.index(name)
            stride = int(np.prod(grid_sizes[j + 1:], dtype=int))
            out[name] = np.asarray(d.grid, dtype=object)[(np.asarray(ids) // stride) % grid_sizes[j]]
        elif d.dist is not None:
            out[name] = _draw(d, u[:, drawn.index(name)])
    for name, d in dists.items():
        if isinstance(d, Distribution) and d.same_as is not None:
            out[name] = out[d.same_as]
    values = {k: _coerce(_quantize_ms(k, v, sweep.sim.dt)) for k, v in out.items()}
    return values, (keys[:, 0], keys[:, 1])


def _coerce(values):
    arr = np.asarray(values)
    if arr.dtype == object and arr.size and all(isinstance(v, (bool, np.bool_)) for v in arr.flat):
        return arr.astype(bool)  # a choice of true/false stays boolean (not 1.0/0.0)
    if arr.dtype == object:
        try:
            return arr.astype(float)
        except (TypeError, ValueError):
            return arr.astype(str)
    return arr


def sweep_study(sweep: SweepSpec):
    """The kind's one-case study of the sweep's sim and defaults (its static structure, the buffer size)."""
    study = sweep.study_kind().parse({"name": sweep.name, "kind": sweep.kind, "sim": sweep.sim.model_dump(),
                                      "cases": [sweep.base_case().model_dump()]})
    if hasattr(study.sim, "max_delay_ms") and study.sim.max_delay_ms is None:  # the kinds with a channel
        raise StudyError("sim.max_delay_ms: a sweep must fix the channel buffer (the largest one-way delay)")
    return study

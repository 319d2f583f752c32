"""Lowered programs kept on disk, so that a rerun skips tracing (issue 22, item 4).

JAX's persistent compilation cache keeps XLA's executables, but to look one up JAX must trace and lower
the program again, and for a SAM study that is most of a rerun's compile (tracing MJX and the
whole-body pass: ~2/3 of it on a CPU, bench/RESULTS.md). Here the lowered program is kept as a serialized
``jax.export.Exported``; a rerun deserializes it and compiles it, which the persistent cache answers.

The hazard is a stale program, which would give wrong physics silently, so the key is everything the
program is a function of:

- ``identity``: what the caller built the function from and this module cannot see: the resolved study
  config, the compiled group, and a digest of every MuJoCo model the function closes over
  (``model_digest``: the compiled MjModel, so an MJCF's includes and meshes count);
- every file of this package (its source, models and built-in studies): any edit is a miss;
- the versions of Python, jax, jaxlib, mujoco, mujoco-mjx and numpy, and jax's trace-time settings
  (x64, matmul precision, dtype promotion, ...: what ``jax.jit`` keys its own trace cache on);
- the backend and device kind the program is lowered for;
- the arguments' tree structure, shapes and dtypes.

XLA's flags are not in the key: they act when the program is compiled, which happens anew on every run
(the persistent cache's own key has them). The programs live in ``traces/`` inside JAX's persistent
compilation cache folder, wherever one is set (the CLI sets one by default and ``--no-compilation-cache``
turns both off; a library user who sets ``jax_compilation_cache_dir`` gets both), so they are cleared with
it. Like JAX's executables there, the files are trusted: each holds a pickled output tree structure.
"""
from __future__ import annotations

import hashlib
import json
import os
import pickle
import platform
import tempfile
from importlib import metadata
from pathlib import Path

import jax
import numpy as np

FORMAT = b"tdpa-jax-trace-1\n"  # bump when the file layout changes
PACKAGE = Path(__file__).resolve().parent.parent
VERSIONED = ("jax", "jaxlib", "mujoco", "mujoco-mjx", "numpy")


def folder() -> Path | None:
    """``traces/`` in JAX's persistent compilation cache folder, or None where no cache is set."""
    cache = jax.config.jax_compilation_cache_dir  # read only: the CLI (or the user) chose it
    return Path(cache) / "traces" if cache else None


def model_digest(model) -> str:
    """SHA-256 of a compiled ``mujoco.MjModel`` (its MJB bytes): the model as the program sees it."""
    import mujoco

    buffer = np.empty(mujoco.mj_sizeModel(model), np.uint8)
    mujoco.mj_saveModel(model, None, buffer)
    return hashlib.sha256(buffer.tobytes()).hexdigest()


def fingerprint(static) -> list:
    """A JSON-able text of a static pytree (a loop config, in_axes): its tree structure and every leaf,
    arrays by digest (``repr`` would abbreviate a large one)."""
    leaves, tree = jax.tree_util.tree_flatten(static)

    def leaf(x):
        if isinstance(x, (np.ndarray, np.generic, jax.Array)):
            x = np.asarray(x)
            return [str(x.dtype), list(x.shape), hashlib.sha256(np.ascontiguousarray(x).tobytes()).hexdigest()]
        return repr(x)

    return [str(tree), [leaf(x) for x in leaves]]


def program_identity(program: str, config, in_axes=None, **closes_over) -> dict:
    """The ``identity`` of rollout ``program`` built on the static ``config`` and ``in_axes``, with whatever
    else it closes over (``models_identity`` of its MuJoCo models, the specs it was built from)."""
    return {"program": program, "config": fingerprint(config), "in_axes": fingerprint(in_axes), **closes_over}


def models_identity(models) -> dict | str | bool | None:
    """``model_digest`` of a MuJoCo model, or of each model of a NamedTuple of them (``SamModels``, whose
    settings, Python bools, stand for themselves), None for None: what a program built on them closes over."""
    if models is None or isinstance(models, bool):
        return models
    if hasattr(models, "_asdict"):
        return {name: models_identity(model) for name, model in models._asdict().items()}
    return model_digest(models)


def package_digest() -> str:
    """SHA-256 over every file of this package (path and bytes), compiled bytecode left out."""
    digest = hashlib.sha256()
    for path in sorted(p for p in PACKAGE.rglob("*") if p.is_file() and "__pycache__" not in p.parts):
        digest.update(str(path.relative_to(PACKAGE)).encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()


def _trace_settings() -> list[str]:
    """jax's settings that change what a trace produces (the tuple ``jax.jit`` keys its trace cache on),
    as text; entries without a stable text (objects printed by address) are left out."""
    try:
        from jax._src.config import trace_context  # private, but it is exactly the list needed
        settings = trace_context()
    except (ImportError, AttributeError):  # a jax without it: the public settings that matter most
        settings = tuple(getattr(jax.config, name, None) for name in (
            "jax_enable_x64", "jax_default_matmul_precision", "jax_numpy_rank_promotion",
            "jax_numpy_dtype_promotion", "jax_default_prng_impl", "jax_threefry_partitionable"))
    return [text for text in map(repr, settings) if " at 0x" not in text]


def _version(name: str) -> str | None:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def key_text(identity: dict, args) -> str:
    """The key (as JSON text) of the program ``identity`` names, called with ``args``."""
    leaves, tree = jax.tree_util.tree_flatten(args)
    device = jax.devices()[0]
    return json.dumps({
        "format": FORMAT.decode().strip(),
        "identity": identity,
        "package": package_digest(),
        "versions": {"python": platform.python_version(), **{name: _version(name) for name in VERSIONED}},
        "trace_settings": _trace_settings(),
        "backend": [jax.default_backend(), device.platform, device.device_kind],
        "arguments": [str(tree), [[type(x).__name__, list(np.shape(x)), str(jax.dtypes.result_type(x))] for x in leaves]],
    }, sort_keys=True, default=str)


def _export(fn, args):
    """(``jax.export.Exported`` of ``fn`` on flat arguments, ``fn``'s output tree structure)."""
    _, in_tree = jax.tree_util.tree_flatten(args)
    out_trees = []

    def flat(*leaves):  # exported flat: its pytrees would need registering for serialization
        outs, out_tree = jax.tree_util.tree_flatten(fn(jax.tree_util.tree_unflatten(in_tree, leaves)))
        out_trees.append(out_tree)
        return outs

    exported = jax.export.export(jax.jit(flat))(*jax.tree_util.tree_leaves(args))
    return exported, out_trees[0]


def _read(path: Path, key: str):
    """(Exported, output tree) from ``path``, or None where it is missing, unreadable or another key's."""
    try:
        blob = path.read_bytes()
        if not blob.startswith(FORMAT):
            return None
        head = len(FORMAT) + 8
        size = int.from_bytes(blob[len(FORMAT):head], "little")
        stored_key, out_tree = pickle.loads(blob[head:head + size])
        if stored_key != key:  # a digest collision, or a file copied in from elsewhere
            return None
        return jax.export.deserialize(bytearray(blob[head + size:])), out_tree
    except Exception:  # noqa: BLE001 - a damaged entry is a miss: it is traced again and rewritten
        return None


def _write(path: Path, key: str, exported, out_tree) -> str | None:
    """Write the entry atomically (a reader sees the old file or the new, never half); None, or why not."""
    try:
        head = pickle.dumps((key, out_tree))
        blob = FORMAT + len(head).to_bytes(8, "little") + head + bytes(exported.serialize())
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
        with os.fdopen(fd, "wb") as f:
            f.write(blob)
        os.replace(tmp, path)
        return None
    except (OSError, ImportError, ValueError, TypeError, pickle.PicklingError) as err:
        return f"{type(err).__name__}: {err}"


def compile_program(fn, args, identity: dict | None):
    """(``fn`` compiled for ``args``, status): through ``compiled`` in ``folder()``; "off" (``fn.lower(args).compile()``)
    where ``identity`` is None or no persistent compilation cache is set."""
    cache = folder() if identity is not None else None
    if cache is None:
        return fn.lower(args).compile(), "off"
    return compiled(fn, args, identity, cache)


def compiled(fn, args, identity: dict, cache: Path):
    """``fn`` (a jitted function of one pytree) compiled for ``args``, its lowered program read from
    ``cache`` where the key matches, else traced and written there.

    Returns (callable args -> fn's outputs, "hit" | "miss" | "miss, not kept (why)" | "off (why)"). A
    program that ``jax.export`` cannot export (a custom call without a compatibility guarantee, say) is
    compiled as ``fn.lower(args).compile()``, which also raises any error of the trace itself."""
    key = key_text(identity, args)
    path = cache / (hashlib.sha256(key.encode()).hexdigest() + ".jaxexport")
    entry = _read(path, key)
    status = "hit"
    if entry is None:
        try:
            entry = _export(fn, args)
        except Exception as err:  # noqa: BLE001 - not exportable: compiled as usual (a trace error raises there)
            return fn.lower(args).compile(), f"off ({type(err).__name__}: {str(err).splitlines()[0][:120]})"
        failure = _write(path, key, *entry)
        status = "miss" if failure is None else f"miss, not kept ({failure})"
    exported, out_tree = entry
    program = jax.jit(exported.call).lower(*jax.tree_util.tree_leaves(args)).compile()

    def call(call_args):
        return jax.tree_util.tree_unflatten(out_tree, program(*jax.tree_util.tree_leaves(call_args)))

    return call, status

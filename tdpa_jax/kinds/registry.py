"""The registry of study kinds and the study loaders that dispatch through it.

Adding a kind: write its module (a ``StudyKind`` named ``KIND``, see ``kinds.base``) and list it in
``KINDS`` below; every engine (``tdpa-jax run``, ``sweep``, ``check``) then serves it.
"""
from __future__ import annotations

from pathlib import Path

from ..io.config import StudyError, _deep_merge
from ..io.storage import read_toml
from . import cartesian_teleop, sam_teleop, sam_wbc, teleop
from .base import StudyKind

KINDS: dict[str, StudyKind] = {k.KIND.name: k.KIND for k in (teleop, cartesian_teleop, sam_teleop, sam_wbc)}
DEFAULT_KIND = "teleop"
BUILTIN_DIR = Path(__file__).resolve().parent.parent / "studies"


def get_kind(name) -> StudyKind:
    """The kind called ``name``, or StudyError listing the kinds.

    Example::

        >>> import tdpa_jax
        >>> tdpa_jax.get_kind("sam-wbc").mjx  # its programs step MuJoCo MJX (slow compiles on a CPU)
        True
    """
    if name not in KINDS:
        raise StudyError(f"field 'kind': {name!r} is not a study kind; allowed: {', '.join(KINDS)}")
    return KINDS[name]


def kind_of(study) -> StudyKind:
    """The kind of a parsed study spec (the Euclidean StudySpec has no ``kind`` field)."""
    return get_kind(getattr(study, "kind", DEFAULT_KIND))


def parse_any_study(raw: dict, file_names: bool = True):
    """A study of any kind (top-level ``kind``, default "teleop"), validated by its kind."""
    return get_kind(raw.get("kind", DEFAULT_KIND)).parse(raw, file_names)


def study_table(path: Path, _seen: tuple = ()) -> dict:
    """A study file's table with its ``base`` resolved: ``base = "ch3-1dof-wall"`` (a built-in, or a TOML
    path relative to this file) is read first and this file's keys are merged over it (tables key by
    key, lists and values replaced: ``[[cases]]`` here replaces the base's cases)."""
    raw = read_toml(path, "study file", StudyError)
    if "base" not in raw:
        return raw
    base = raw.pop("base")
    builtins = builtin_studies()
    base_path = builtins[base] if base in builtins else (path.parent / str(base))
    if not base_path.exists():
        raise StudyError(f"{path}: field 'base': '{base}' is neither a built-in study nor a file "
                         f"({', '.join(builtins)})")
    if base_path.resolve() in _seen:
        raise StudyError(f"{path}: field 'base': '{base}' inherits from itself")
    return _deep_merge(study_table(base_path, _seen + (path.resolve(),)), raw)


def load_study(path: str | Path, overrides: dict | None = None):
    """Read and validate a study TOML of any kind (its ``base`` resolved, ``study_table``), ``overrides``
    (``config.parse_overrides``: the CLI's ``--set``) merged over it; every failure is a StudyError
    naming the file."""
    path = Path(path)
    raw = _deep_merge(study_table(path), overrides or {})
    try:
        return parse_any_study(raw)
    except StudyError as err:
        raise StudyError(f"{path}: {err}") from None


def builtin_studies() -> dict[str, Path]:
    return {p.stem: p for p in sorted(BUILTIN_DIR.glob("*.toml"))}


def resolve_study(name_or_path: str, overrides: dict | None = None):
    """A built-in study name or a TOML path (``overrides``: see ``load_study``).

    Example::

        >>> import tdpa_jax
        >>> study = tdpa_jax.resolve_study("ch3-1dof-wall", tdpa_jax.parse_overrides(["sim.duration=0.5"]))
        >>> study.name, len(study.cases), study.sim.duration
        ('ch3-1dof-wall', 9, 0.5)
    """
    builtins = builtin_studies()
    if name_or_path in builtins:
        return load_study(builtins[name_or_path], overrides)
    if Path(name_or_path).suffix == ".toml" or Path(name_or_path).exists():
        return load_study(name_or_path, overrides)
    raise StudyError(f"unknown study '{name_or_path}': not a TOML file and not a built-in ({', '.join(builtins)})")


def run_study(study, out_dir=None, figures: bool = True, progress=print) -> dict:
    """Run a parsed study of any kind with its kind's runner; writes into ``out_dir`` when given
    (summary.json, tables, figures) and returns the result dict.

    Example::

        >>> import tdpa_jax
        >>> study = tdpa_jax.resolve_study("ch3-1dof-wall", tdpa_jax.parse_overrides(["sim.duration=0.5"]))
        >>> result = tdpa_jax.run_study(study, "runs/wall", progress=lambda line: None)
        >>> all(case["passive"] for case in result["cases"])
        True
    """
    return kind_of(study).run(study, out_dir, figures=figures, progress=progress)


def study_from_dump(dump: dict):
    """A study of any kind from its ``model_dump()`` (run.json's config), validated again."""
    return parse_any_study({key: dump[key] for key in ("name", "description", "kind", "sim", "cases") if key in dump})


def with_duration(study, duration: float):
    """The same study (any kind) with sim.duration replaced, validated again (delays, ranges)."""
    raw = study.model_dump()
    raw["sim"]["duration"] = duration
    return study_from_dump(raw)

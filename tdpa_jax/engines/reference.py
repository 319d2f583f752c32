"""The configuration reference, generated from the validation models (so it cannot drift from them).

``docs/config/<kind>.md`` per study kind (``[sim]`` and every case field, as written in ``[defaults]``,
``[[cases]]``, ``[grid]`` and a sweep's ``[params]``) and ``docs/config/sweep.md`` / ``tune.md``: every
key with its type, default and allowed range from the pydantic model, and the note that the model's
source gives the field (its trailing comment: units, meaning). ``python3 -m tdpa_jax.engines.reference
docs/config`` rewrites them; a test holds the committed files to this output.
"""
from __future__ import annotations

import inspect
import json
import re
import sys
from pathlib import Path

from ..kinds import KINDS

_COMMENT = re.compile(r"^\s+(\w+)\s*:[^#]*#\s*(.+)$")


def _notes(model) -> dict[str, str]:
    """Field name -> the trailing comment of its line in the model's source (and its bases')."""
    notes = {}
    for cls in reversed(model.__mro__):
        if cls.__module__.startswith("tdpa_jax"):
            try:
                source = inspect.getsource(cls)
            except (OSError, TypeError):
                continue
            for line in source.splitlines():
                m = _COMMENT.match(line)
                if m:
                    notes[m.group(1)] = m.group(2).strip()
    return notes


_UNIT_TOKENS = {"N", "m", "s", "rad", "kg", "J", "W", "ms", "Hz", "deg", "1", "2", "3"}


def _unit(note: str, rotary: bool) -> str:
    """The unit a field's note starts with ("N m s/rad or N s/m", "[N/m]", "K_p: N m/rad or N/m", "ms:
    ..."): the rotary (first) or translational (second) alternative, or "" where the note names none."""
    if note.startswith("["):
        return note[1:note.index("]")] if "]" in note else ""
    for segment in re.split(r"[:;,]", re.sub(r"\(.*?\)", "", note))[:2]:
        alternatives = [a.strip() for a in segment.split(" or ")]
        if all(a and set(re.split(r"[\s/^*]+", a)) - {""} <= _UNIT_TOKENS for a in alternatives):
            return alternatives[0] if rotary or len(alternatives) == 1 else alternatives[1]
    return ""


def one_unit(label: str, rotary: bool) -> str:
    """A label's "[rotary unit or translational unit]" with the one that applies."""
    return re.sub(r"\[([^\]]+?) or ([^\]]+)\]", lambda m: f"[{m.group(1) if rotary else m.group(2)}]", label)


def parameter_labels(kind: str, keys, rotary: bool = True) -> dict[str, str]:
    """Axis labels for sweep parameters: ``key [unit]``, the unit read from the case model's field note
    (the one place units are written, the same the reference pages show); a key ending in ``_ms`` is in
    ms; a key without a unit (probabilities, gains in (0, 2), choices) keeps its name."""
    labels = {}
    for key in keys:
        unit = "ms" if key.endswith("_ms") else _unit(_field_note(KINDS[kind].case_model, key), rotary)
        labels[key] = f"{key} [{unit}]" if unit else key
    return labels


def _field_note(model, key: str) -> str:
    """The note of one dotted key (as ``_rows`` gives it), reading only the models on its path: the whole
    reference (every model's JSON schema and source) took 0.4 s of a sweep's figures."""
    *path, leaf = key.split(".")
    for name in path:
        info = model.model_fields.get(name)
        sub = info.annotation if info is not None and isinstance(info.annotation, type) else None
        if sub is None or not hasattr(sub, "model_fields"):
            return ""
        model = sub
    return _notes(model).get(leaf, "") if leaf in model.model_fields else ""


def _type(schema: dict, defs: dict) -> str:
    if "$ref" in schema:
        return defs[schema["$ref"].split("/")[-1]].get("title", "table")
    if "enum" in schema:
        return " \\| ".join(json.dumps(v) for v in schema["enum"])
    if "const" in schema:
        return json.dumps(schema["const"])
    if "anyOf" in schema:
        return " \\| ".join(_type(s, defs) for s in schema["anyOf"])
    kind = schema.get("type", "any")
    if kind == "array":
        return f"list of {_type(schema.get('items', {}), defs)}"
    return {"number": "float", "integer": "int", "boolean": "bool", "string": "str", "null": "none"}.get(kind, kind)


def _range(schema: dict) -> str:
    for sub in schema.get("anyOf", []):
        text = _range(sub)
        if text:
            return text
    low = (f">= {schema['minimum']}" if "minimum" in schema else
           f"> {schema['exclusiveMinimum']}" if "exclusiveMinimum" in schema else "")
    high = (f"<= {schema['maximum']}" if "maximum" in schema else
            f"< {schema['exclusiveMaximum']}" if "exclusiveMaximum" in schema else "")
    return ", ".join(p for p in (low, high) if p)


def _rows(model, prefix: str = "") -> list[tuple[str, str, str, str, str]]:
    """(dotted key, type, default, range, note) of every leaf; nested models are expanded."""
    schema = model.model_json_schema()
    defs = schema.get("$defs", {})
    notes = _notes(model)
    rows = []
    for name, info in model.model_fields.items():
        prop = schema["properties"][name]
        sub = info.annotation if isinstance(info.annotation, type) else None
        if sub is not None and hasattr(sub, "model_fields"):
            rows.extend(_rows(sub, f"{prefix}{name}."))
            continue
        default = "(required)" if info.is_required() else json.dumps(info.get_default(call_default_factory=True),
                                                                     default=str)
        rows.append((f"{prefix}{name}", _type(prop, defs), default, _range(prop), notes.get(name, "")))
    return rows


def _table(rows, leaves: dict | None = None) -> str:
    """The reference table; with ``leaves`` ({key: Params leaf paths}) a column naming where each key
    lands in the kind's parameter pytree."""
    cell = lambda text: str(text).replace("|", "\\|")  # noqa: E731
    if leaves is None:
        head = "| key | type | default | allowed | notes |\n| --- | --- | --- | --- | --- |\n"
        return head + "".join(f"| `{k}` | {t} | `{cell(d)}` | {cell(r)} | {cell(n)} |\n" for k, t, d, r, n in rows)
    head = "| key | type | default | allowed | Params leaves | notes |\n| --- | --- | --- | --- | --- | --- |\n"
    where = lambda k: ("" if k not in leaves else ", ".join(f"`{leaf}`" for leaf in leaves[k]) or "none")  # noqa: E731
    return head + "".join(f"| `{k}` | {t} | `{cell(d)}` | {cell(r)} | {where(k)} | {cell(n)} |\n"
                          for k, t, d, r, n in rows)


def _base_study_of(kind: str) -> str | None:
    """The first built-in study of ``kind`` (sorted by name), the context of its parameter map."""
    from ..kinds import builtin_studies, kind_of, resolve_study

    return next((name for name in builtin_studies() if kind_of(resolve_study(name)).name == kind), None)


def _probes(value) -> list:
    """Values to try in place of a numeric field's default, the first valid one used: large enough to
    survive rounding to whole steps (a delay in ms), small ones for bounded fields."""
    value = 0.0 if value is None else value
    if isinstance(value, int):
        return [value + 7, value + 1]
    return [1.5 * value + 10.0, 1.5 * value + 0.1, 0.5 * value + 0.01]


def parameter_leaves(kind: str) -> dict[str, list[str]]:
    """Where each numeric case field lands in the kind's parameter pytree (``teleop.Params``,
    ``SE3TeleopParams``, ``TrackingParams``): the leaves that change when a sweep sets the field, in the
    kind's first built-in study and in that study with each categorical field at each of its values
    (so ``K`` shows with ``compensator = "gain"``, the Gilbert-Elliott fields with that loss model).
    An empty list: the field changes no leaf there (it is static, or used only at parse time). Derived
    by perturbation through the sweep engine's own conversion, so it cannot drift from it."""
    import jax
    import numpy as np

    from .sampling import parse_sweep, sample, sweep_study

    support, base = KINDS[kind].sweep, _base_study_of(kind)
    if support is None or base is None:
        return {}
    sim = {"max_delay_ms": 300.0} if "max_delay_ms" in KINDS[kind].sim_model.model_fields else {}

    def flat(tree):
        return jax.tree_util.tree_flatten_with_path(tree)[0]

    sweep = parse_sweep({"name": "parameter-map", "base": base, "scenarios": 1, "sim": sim})
    contexts = [{}] + [{key: value} for key, values in support.categorical.items() for value in values]
    case = sweep.base_case().model_dump()
    leaves: dict[str, set[str]] = {}
    for context in contexts:
        program = support.program(sweep, sweep_study(sweep))
        values, keys = sample(sweep, np.arange(1))
        values = {**values, **{k: np.array([v]) for k, v in context.items()}}
        try:
            reference = flat(program.params(values, keys))
        except Exception:  # noqa: BLE001  (a combination the kind refuses: no map from it)
            continue
        for key, *_ in _rows(KINDS[kind].case_model):
            value = case
            for part in key.split("."):
                value = value.get(part) if isinstance(value, dict) else None
            if key in context or key == "seed" or isinstance(value, (bool, str, list, dict)):
                continue
            for probe in _probes(value):
                try:
                    changed = flat(program.params({**values, key: np.array([probe])}, keys))
                except Exception:  # noqa: BLE001  (outside the field's range: try a smaller probe)
                    continue
                leaves.setdefault(key, set()).update(
                    jax.tree_util.keystr(path).lstrip(".") for (path, a), (_, b) in zip(reference, changed)
                    if np.shape(a) == np.shape(b) and not np.allclose(np.asarray(a, float), np.asarray(b, float)))
                break
    return {key: sorted(found) for key, found in leaves.items()}


LEAVES_NOTE = ("*Params leaves*: where a numeric field lands in the parameter pytree that the kind's programs take "
               "(`engines.reference.parameter_leaves`, found by setting the field in a sweep of the kind's first "
               "built-in study, also with each categorical field at each value): \"none\" means it changes no "
               "leaf there (a static switch, or read once at parse time); `seed` is left out (a sweep's scenarios "
               "draw their keys from the sweep's own seed); list and text fields are not probed.\n\n")


def kind_page(name: str) -> str:
    kind = KINDS[name]
    skip = {"name"}
    return (f"# `kind = \"{name}\"` studies\n\n{kind.summary}. Generated from the validation models by "
            f"`python3 -m tdpa_jax.engines.reference docs/config`; do not edit by hand.\n\n"
            f"A study file holds `name`, `description`, `kind`, an optional `base` (a study to start from), "
            f"`[sim]`, `[defaults]`, `[[cases]]` and `[grid]`; `--set KEY=VALUE` overrides any key.\n\n"
            f"## `[sim]`\n\n{_table(_rows(kind.sim_model))}\n"
            f"## Case fields (`[defaults]`, `[[cases]]`, `[grid]`, and a sweep's `[params]`)\n\n"
            f"{LEAVES_NOTE if kind.sweep is not None else ''}"
            f"{_table([r for r in _rows(kind.case_model) if r[0] not in skip], parameter_leaves(name) or None)}")


def engine_pages() -> dict[str, str]:
    from .sampling import Distribution, SweepSpec
    from .tune import TuneSpec

    note = "Generated from the validation models; do not edit by hand."
    return {
        "sweep.md": f"# Sweep configs\n\n{note} `base` names the study whose `[sim]` and first case start the sweep; "
                    f"`[params]` maps case fields (see the kind's page) to a value or a distribution.\n\n"
                    f"{_table(_rows(SweepSpec))}\n## A `[params]` distribution\n\n{_table(_rows(Distribution))}",
        "tune.md": f"# Tuning configs\n\n{note} `[train]` and `[holdout]` are sweep configs (`sweep.md`).\n\n"
                   f"{_table(_rows(TuneSpec))}",
    }


def pages() -> dict[str, str]:
    return {**{f"{name}.md": kind_page(name) for name in KINDS}, **engine_pages()}


if __name__ == "__main__":
    folder = Path(sys.argv[1] if len(sys.argv) > 1 else "docs/config")
    folder.mkdir(parents=True, exist_ok=True)
    for file_name, text in pages().items():
        (folder / file_name).write_text(text)
        print(f"wrote {folder / file_name}")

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


def _table(rows) -> str:
    head = "| key | type | default | allowed | notes |\n| --- | --- | --- | --- | --- |\n"
    cell = lambda text: str(text).replace("|", "\\|")  # noqa: E731
    return head + "".join(f"| `{k}` | {t} | `{cell(d)}` | {cell(r)} | {cell(n)} |\n" for k, t, d, r, n in rows)


def kind_page(name: str) -> str:
    kind = KINDS[name]
    skip = {"name"}
    return (f"# `kind = \"{name}\"` studies\n\n{kind.summary}. Generated from the validation models by "
            f"`python3 -m tdpa_jax.engines.reference docs/config`; do not edit by hand.\n\n"
            f"A study file holds `name`, `description`, `kind`, an optional `base` (a study to start from), "
            f"`[sim]`, `[defaults]`, `[[cases]]` and `[grid]`; `--set KEY=VALUE` overrides any key.\n\n"
            f"## `[sim]`\n\n{_table(_rows(kind.sim_model))}\n"
            f"## Case fields (`[defaults]`, `[[cases]]`, `[grid]`, and a sweep's `[params]`)\n\n"
            f"{_table([r for r in _rows(kind.case_model) if r[0] not in skip])}")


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

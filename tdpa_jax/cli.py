"""The ``tdpa-jax`` command.

  tdpa-jax                      run the default study (ch3-1dof-wall) into ./tdpa-runs/ch3-1dof-wall
  tdpa-jax run STUDY [--out DIR] [--duration S] [--precision float32|float64] [--no-figures]
  tdpa-jax studies              list the built-in studies

STUDY is a built-in name or a TOML path. Bad input exits with status 2 and a message naming the
field and the allowed range, before anything is compiled or written.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

DEFAULT_STUDY = "ch3-1dof-wall"


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="tdpa-jax", description="Time-delayed teleoperation with TDPA, in JAX.")
    sub = p.add_subparsers(dest="command")
    run = sub.add_parser("run", help="run a study (built-in name or TOML path)")
    run.add_argument("study")
    run.add_argument("--out", type=Path, default=None, help="output directory (default ./tdpa-runs/STUDY)")
    run.add_argument("--duration", type=float, default=None, help="override sim.duration [s]")
    run.add_argument("--precision", choices=["float64", "float32"], default="float64")
    run.add_argument("--no-figures", action="store_true")
    sub.add_parser("studies", help="list the built-in studies")
    return p


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    if args.command is None:
        args = _parser().parse_args(["run", DEFAULT_STUDY])
    if args.command == "run":
        # The application (not the library) chooses the precision, before jax is imported.
        os.environ.setdefault("JAX_ENABLE_X64", "1" if args.precision == "float64" else "0")
    from .config import StudyError, builtin_studies, parse_study, resolve_study

    if args.command == "studies":
        for name, path in builtin_studies().items():
            study = resolve_study(str(path))
            first = study.description.strip().splitlines()[0] if study.description else ""
            print(f"{name:20s} {len(study.cases):3d} cases  {first}")
        return 0
    try:
        study = resolve_study(args.study)
        if args.duration is not None:
            raw = study.model_dump()
            raw["sim"]["duration"] = args.duration
            study = parse_study({"name": raw["name"], "description": raw["description"], "sim": raw["sim"], "cases": raw["cases"]})
        out = args.out if args.out is not None else Path("tdpa-runs") / study.name
        from .study import check_out_dir, run_study

        check_out_dir(out)
        run_study(study, out, figures=not args.no_figures)
    except StudyError as err:
        print(f"tdpa-jax: error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())

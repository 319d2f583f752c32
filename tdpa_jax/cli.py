"""The ``tdpa-jax`` command.

  tdpa-jax                      run the default study (ch3-1dof-wall) into ./tdpa-runs/ch3-1dof-wall
  tdpa-jax run STUDY [--out DIR] [--duration S] [--precision float32|float64] [--no-figures]
  tdpa-jax studies              list the built-in studies, sweeps and tuning configs
  tdpa-jax show NAME            print a built-in study, sweep or tuning config as TOML (to copy and edit)
  tdpa-jax plot DIR [--format png|pdf|svg] [--out DIR2]   redraw the figures of a run, sweep or tuning from its files
  tdpa-jax sweep CONFIG --out DIR [--quick] [--precision ...] [--distributed [--coordinator-address HOST:PORT
                 --num-processes N --process-id I]] [--no-progress] [--no-figures]
  tdpa-jax check CONFIG --baseline FILE [--update-baseline] [--quick]
  tdpa-jax tune CONFIG --out DIR [--quick] [--precision ...] [--no-progress]   tune gains by gradient (optax); rerun to resume
  tdpa-jax cache [--clear]      where the compilation cache is, what it holds; --clear empties it

STUDY is a built-in name or a TOML path, of any study kind (``tdpa_jax.kinds``); a sweep's or
check's CONFIG starts from such a study (``base``). Bad input exits with status 2 and a message
naming the field and the allowed range, before anything is compiled or written.

Compiled programs are kept in JAX's persistent compilation cache, by default in
``$XDG_CACHE_HOME/tdpa-jax/xla`` (``~/.cache/tdpa-jax/xla``): a rerun skips XLA's compilation (the
MJX programs take minutes on a CPU), and a study's lowered program is kept beside them in ``traces/``
(``io.trace_cache``): a rerun skips tracing too. ``--compilation-cache DIR`` or the environment variable
``TDPA_JAX_COMPILATION_CACHE`` choose another folder, ``off`` (or ``--no-compilation-cache``) disables
it; a ``JAX_COMPILATION_CACHE_DIR`` already set in the environment is the folder. Nothing caps its size
(every changed config adds programs, a SAM study's a few MB): ``tdpa-jax cache`` says what it holds,
``tdpa-jax cache --clear`` empties it.
"""
from __future__ import annotations

import argparse
import importlib.util
import logging
import os
import sys
from pathlib import Path

from . import __version__

DEFAULT_STUDY = "ch3-1dof-wall"


CACHE_ENV = "TDPA_JAX_COMPILATION_CACHE"


def _parser() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--compilation-cache", metavar="DIR", default=None,
                        help=f"JAX's persistent compilation cache folder, or 'off' (default: ${CACHE_ENV}, "
                             "else ~/.cache/tdpa-jax/xla)")
    common.add_argument("--no-compilation-cache", action="store_const", const="off", dest="compilation_cache",
                        help="compile everything afresh (same as --compilation-cache off)")
    common.add_argument("-v", "--verbose", action="store_true", help="more detail: debug lines and each XLA compilation")
    common.add_argument("-q", "--quiet", action="store_true", help="warnings and errors only (no status lines, no bars)")
    p = argparse.ArgumentParser(prog="tdpa-jax", description="Time-delayed teleoperation with TDPA, in JAX.")
    p.add_argument("--version", action="version", version=f"tdpa-jax {__version__}")
    sub = p.add_subparsers(dest="command")
    add = lambda name, **kw: sub.add_parser(name, parents=[common], **kw)
    overridable = argparse.ArgumentParser(add_help=False)
    overridable.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                             help="override one key of the config file, validated like the file; repeatable "
                                  "(TOML keys and values: --set sim.duration=5 --set defaults.rtt_ms=200 "
                                  "--set 'params.\"channel.forward.loss\"={dist=\"uniform\", low=0.0, high=0.1}')")
    add_cfg = lambda name, **kw: sub.add_parser(name, parents=[common, overridable], **kw)
    run = add_cfg("run", help="run a study (built-in name or TOML path): tdpa-jax run ch3-3dof --out runs/3dof",
                  epilog="example: tdpa-jax run ch3-1dof-wall --set defaults.slave_pd.damping=0.1 --out runs/wall")
    run.add_argument("study", help="a built-in study (tdpa-jax studies) or a study TOML path")
    run.add_argument("--out", type=Path, default=None, help="output directory (default ./tdpa-runs/STUDY)")
    run.add_argument("--duration", type=float, default=None, help="override sim.duration [s]")
    run.add_argument("--precision", choices=["float64", "float32"], default="float64",
                     help="the float type of the whole run (float32: faster on GPUs; the verdicts allow for its rounding)")
    run.add_argument("--no-figures", action="store_true", help="write the tables and trajectories, no PNGs")
    add("studies", help="list the built-in studies, sweeps, tuning and claims configs")
    show = add("show", help="print a built-in study, sweep or tuning config as TOML, to copy: tdpa-jax show "
                            "ch3-1dof-wall > my-study.toml")
    show.add_argument("name", help="a name that `tdpa-jax studies` lists")
    plot = add("plot", help="redraw every figure of a run, sweep or tuning from its files (nothing is recomputed): "
                            "tdpa-jax plot runs/wall --format pdf")
    plot.add_argument("dir", type=Path, help="the --out folder of a run, sweep or tune")
    plot.add_argument("--format", default="png", help="png (default), pdf or svg")
    plot.add_argument("--out", type=Path, default=None, help="where to write them (default: DIR itself)")
    sw = add_cfg("sweep", help="run (or resume) a Monte Carlo sweep into DIR",
                 epilog="example: tdpa-jax sweep mc-1dof-stability --out runs/mc --precision float32 (rerun to resume)")
    sw.add_argument("config", help="sweep TOML path or built-in sweep name")
    sw.add_argument("--out", type=Path, required=True, help="the sweep's folder: chunks, results.parquet, summary, maps")
    sw.add_argument("--quick", action="store_true", help="the config's small [quick] variant")
    sw.add_argument("--precision", choices=["float64", "float32"], default="float64",
                    help="the rollouts' float type (the draws are float64 either way)")
    sw.add_argument("--no-figures", action="store_true",
                    help="results, summary and manifest, no maps (draw them later: tdpa-jax plot DIR)")
    sw.add_argument("--distributed", action="store_true",
                    help="one process of a multi-process sweep: jax.distributed.initialize() with the three options "
                         "below, or auto-detected on a managed cluster (SLURM, ...) when none is given")
    sw.add_argument("--coordinator-address", default=os.environ.get("JAX_COORDINATOR_ADDRESS"), metavar="HOST:PORT",
                    help="process 0's address (default: $JAX_COORDINATOR_ADDRESS)")
    sw.add_argument("--num-processes", type=int, default=_env_int("JAX_NUM_PROCESSES"), metavar="N",
                    help="how many processes share the sweep (default: $JAX_NUM_PROCESSES)")
    sw.add_argument("--process-id", type=int, default=_env_int("JAX_PROCESS_ID"), metavar="I",
                    help="this process, 0 .. N-1 (default: $JAX_PROCESS_ID)")
    sw.add_argument("--no-progress", action="store_true", help="no progress bar")
    ck = add_cfg("check", help="regression check of a sweep's scenario set against a baseline",
                 epilog="example: tdpa-jax check studies/ci-check.toml --baseline studies/ci-baseline.json; "
                        "exit 0 when every metric is within the config's [check] tolerances, 1 otherwise")
    ck.add_argument("config", help="sweep TOML path or built-in sweep name: its scenarios are the check set")
    ck.add_argument("--baseline", type=Path, required=True, help="the baseline JSON (written by --update-baseline)")
    ck.add_argument("--update-baseline", action="store_true", help="write the baseline from this run instead of comparing")
    ck.add_argument("--quick", action="store_true", help="the config's small [quick] variant")
    tu = add_cfg("tune", help="tune gains by gradient over training scenarios (optax); rerun to resume",
                 epilog="example: tdpa-jax tune tune-1dof-wall --out runs/tune (tune-6dof-hug, tune-sam-teleop; --quick)")
    tu.add_argument("config", help="tuning TOML path or built-in name")
    tu.add_argument("--out", type=Path, required=True, help="the tuning's folder: checkpoint, history, summary, figures")
    tu.add_argument("--precision", choices=["float64", "float32"], default="float64",
                    help="the rollouts' float type (float32 with x64 off: draws and gradients in float32 too)")
    tu.add_argument("--quick", action="store_true", help="the config's small [quick] variant")
    tu.add_argument("--no-progress", action="store_true", help="no progress bar")
    cl = add_cfg("claims", help="where the thesis's chapter-3 claims hold over device, operator and PD parameters",
                 epilog="example: tdpa-jax claims claims-ch3-1dof-wall --out runs/claims (claims.md: one row a claim; --quick)")
    cl.add_argument("config", help="sensitivity TOML path or built-in name (claims-ch3-1dof-wall, claims-ch3-3dof)")
    cl.add_argument("--out", type=Path, required=True, help="folder for points.csv, claims.md, claims_map.png, summary.json")
    cl.add_argument("--quick", action="store_true", help="the config's small [quick] variant")
    cl.add_argument("--no-figures", action="store_true", help="no claims_map.png")
    cache = add("cache", help="where the compilation cache is and what it holds (--clear: empty it)",
                epilog="example: tdpa-jax cache --clear (the next run of each study compiles afresh)")
    cache.add_argument("--clear", action="store_true", help="delete the compiled programs and traces (nothing else)")
    return p


def _cache_files(folder: Path) -> dict[str, list[Path]]:
    """The files of a compilation cache folder that the cache wrote: XLA's executables (JAX names them
    ``*-cache``, with ``*-atime`` stamps) and the traced programs (``traces/*.jaxexport``)."""
    return {"compiled programs": sorted(folder.glob("*-cache")) + sorted(folder.glob("*-atime")),
            "traced programs": sorted((folder / "traces").glob("*.jaxexport"))}


def _cache(args) -> int:
    folder = _cache_folder(args.compilation_cache)
    if folder is None:
        print("the compilation cache is off (--compilation-cache off or $TDPA_JAX_COMPILATION_CACHE=off)")
        return 0
    files = _cache_files(folder)
    size = lambda paths: sum(p.stat().st_size for p in paths if p.exists())
    print(f"compilation cache: {folder}")
    for what, paths in files.items():
        print(f"  {what}: {len([p for p in paths if not p.name.endswith('-atime')])} ({size(paths) / 1e6:.1f} MB)")
    if args.clear:
        freed = size([p for paths in files.values() for p in paths])
        for p in (p for paths in files.values() for p in paths):
            p.unlink(missing_ok=True)
        print(f"cleared: {freed / 1e6:.1f} MB freed (other files in {folder} left alone)")
    return 0


def _claims(args) -> int:
    from .engines import sensitivity
    from .io.config import StudyError, check_out_dir, parse_overrides

    try:
        spec = sensitivity.load(args.config, quick=args.quick, overrides=parse_overrides(args.set))
        check_out_dir(args.out)
        sensitivity.run(spec, args.out, figures=not args.no_figures, progress=say)
    except StudyError as err:
        print(f"tdpa-jax: error: {err}", file=sys.stderr)
        return 2
    return 0


def _env_int(name: str):
    value = os.environ.get(name)
    try:
        return int(value) if value not in (None, "") else None
    except ValueError:
        return value  # reported by _distributed_options with the variable's name


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    if args.command is None:
        args = _parser().parse_args(["run", DEFAULT_STUDY])
    # The application (not the library) chooses the precision, before jax is imported. Sweeps and
    # checks always enable x64 (scenario draws are float64, the same at either precision); a float32
    # sweep builds and traces its chunk program with x64 off (engines.sweep.ChunkRunner.rollout_precision).
    os.environ.setdefault("JAX_ENABLE_X64", "0" if getattr(args, "precision", "float64") == "float32" and args.command in ("run", "tune") else "1")
    from .io.config import StudyError, parse_overrides
    from .kinds import builtin_studies, kind_of, resolve_study, with_duration

    _logging(args)

    try:
        _compilation_cache(args.compilation_cache)
    except StudyError as err:
        print(f"tdpa-jax: error: {err}", file=sys.stderr)
        return 2
    if args.command == "studies":
        for name, path in builtin_studies().items():
            study = resolve_study(str(path))
            first = study.description.strip().splitlines()[0] if study.description else ""
            print(f"study  {name:20s} {len(study.cases):7d} cases      [{kind_of(study).name}] {first}")
        from .engines.sampling import builtin_sweeps, load_sweep

        for name in builtin_sweeps():
            sweep = load_sweep(name)
            first = sweep.description.strip().splitlines()[0] if sweep.description else ""
            print(f"sweep  {name:20s} {sweep.scenarios:7d} scenarios  [{sweep.kind}] {first}")
        from .engines.tune import builtin_tunes, load_tune

        for name in builtin_tunes():
            spec = load_tune(name)[0]
            first = spec.description.strip().splitlines()[0] if spec.description else ""
            print(f"tune   {name:20s} {spec.optimizer.steps:7d} iterations {first}")
        from .engines.sensitivity import builtin_configs as builtin_claims, load as load_claims

        for name in builtin_claims():
            spec = load_claims(name)
            first = spec.description.strip().splitlines()[0] if spec.description else ""
            print(f"claims {name:20s} {spec.scenarios:7d} points     {first}")
        return 0
    if args.command == "show":
        return _show(args.name)
    if args.command == "plot":
        from .engines.replot import replot

        try:
            written = replot(args.dir, args.format, args.out, workers=_figure_workers())
        except StudyError as err:
            print(f"tdpa-jax: error: {err}", file=sys.stderr)
            return 2
        say(f"wrote {len(written)} figures to {args.out or args.dir}")
        return 0
    if args.command in ("sweep", "check"):
        return _sweep_or_check(args)
    if args.command == "tune":
        return _tune(args)
    if args.command == "claims":
        return _claims(args)
    if args.command == "cache":
        return _cache(args)
    try:
        study = resolve_study(args.study, parse_overrides(args.set))
        if args.duration is not None:
            study = with_duration(study, args.duration)
        out = args.out if args.out is not None else Path("tdpa-runs") / study.name
        # figures: False, or the processes that draw the per-case ones (plots.encode_all)
        figures = False if args.no_figures else _figure_workers()
        study_runner(study)(study, out, figures=figures, progress=say)  # checks --out before compiling
    except StudyError as err:
        print(f"tdpa-jax: error: {err}", file=sys.stderr)
        return 2
    return 0


LOG = logging.getLogger("tdpa_jax")


class _PrintHandler(logging.Handler):
    """Records as plain lines on the current sys.stdout (looked up at each line, as print does)."""

    def emit(self, record):
        print(record.getMessage(), flush=True)


def say(message: str):
    """The runners' progress lines as log records: "warning: ..." at WARNING, the rest at INFO."""
    if message.startswith("warning:"):
        LOG.warning(message)
    else:
        LOG.info(message)


def _logging(args):
    """-q: warnings only; -v: debug lines and JAX's log of every compilation (the application's choice)."""
    level = logging.WARNING if args.quiet else (logging.DEBUG if args.verbose else logging.INFO)
    if not LOG.handlers:
        LOG.addHandler(_PrintHandler())
        LOG.propagate = False
    LOG.setLevel(level)
    if args.verbose:
        import jax

        jax.config.update("jax_log_compiles", True)


def builtin_configs() -> dict[str, Path]:
    """Every built-in config by name: studies, sweeps, tuning configs (their names do not overlap: a test)."""
    from .engines.sampling import builtin_sweeps
    from .engines.sensitivity import builtin_configs as builtin_sensitivity
    from .engines.tune import builtin_tunes
    from .kinds import builtin_studies

    return {**builtin_studies(), **builtin_sweeps(), **builtin_tunes(), **builtin_sensitivity()}


def _show(name: str) -> int:
    """Print a built-in's TOML as shipped; an unknown name exits 2 with the closest names."""
    import difflib

    configs = builtin_configs()
    if name not in configs:
        close = difflib.get_close_matches(name, configs, n=3, cutoff=0.4)
        hint = f" (closest: {', '.join(close)})" if close else ""
        print(f"tdpa-jax: error: show: '{name}' is not a built-in{hint}; built-ins: {', '.join(sorted(configs))}",
              file=sys.stderr)
        return 2
    sys.stdout.write(configs[name].read_text())
    return 0


def study_runner(study):
    """The run function of a study's kind: ``run(study, out_dir or None, figures=...) -> result dict``.

    For the MJX kinds on a CPU this first switches XLA fusion off, so call it before jax computes anything."""
    from .kinds import kind_of

    kind = kind_of(study)
    if kind.mjx:
        _unfused_cpu_compilation()
    return kind.run


def _cache_folder(choice: str | None) -> Path | None:
    """The compilation cache folder for ``choice`` (a folder or "off"), else $TDPA_JAX_COMPILATION_CACHE,
    else a JAX_COMPILATION_CACHE_DIR set by the user, else the user cache folder; None: off."""
    choice = choice if choice is not None else os.environ.get(CACHE_ENV)
    if choice is None and os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return Path(os.environ["JAX_COMPILATION_CACHE_DIR"]).expanduser()
    if choice is not None and choice.strip().lower() in ("off", "none", "0", ""):
        return None
    return Path(choice).expanduser() if choice is not None else (
        Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "tdpa-jax" / "xla")


def _compilation_cache(choice: str | None):
    """Point JAX's persistent compilation cache at ``_cache_folder(choice)``."""
    from .io.config import StudyError

    folder = _cache_folder(choice)
    if folder is None:
        return
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise StudyError(f"--compilation-cache {folder}: cannot create the folder ({err.strerror}); choose another "
                         f"or 'off'") from None
    import jax

    jax.config.update("jax_compilation_cache_dir", str(folder))
    # every program, the small eager ones too: a warm default study 3.6 -> 2.9 s without figures (each
    # of its ~30 eager operations compiles in ~20 ms; read back from the cache in well under one), at
    # ~2.5 kB an entry. (No size cap: jax_compilation_cache_max_size needs the filelock package.)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)


def _figure_workers() -> int:
    """The processes that draw a run's per-case figures (``io.figure_workers``): the CPUs this process may
    use. On the default study, 2 cores: a warm run 6.1 s drawn in one process, 5.0 s in two
    (``bench/bench_default_study.py``, bench/RESULTS.md)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


# XLA flags for the MJX programs on a CPU-only machine (``cpu_mjx_xla_flags``): fusion off (the SAM
# rollouts compile in the same time and run about 4x faster unfused), and LLVM's expensive passes off
# (the SAM studies' first compile about 8 % shorter alone, the same numbers bit for bit and the same run time,
# bench/RESULTS.md session 18)
CPU_MJX_XLA_FLAGS = ("--xla_disable_hlo_passes=fusion", "--xla_llvm_disable_expensive_passes=true")


def cpu_mjx_xla_flags(flags: str) -> str:
    """``flags`` (an XLA_FLAGS value) with each of ``CPU_MJX_XLA_FLAGS`` added unless the user set it."""
    for flag in CPU_MJX_XLA_FLAGS:
        if flag.split("=")[0] not in flags:
            flags = (flags + " " + flag).strip()
    return flags


def _unfused_cpu_compilation():
    """On a CPU-only machine, compile the MJX programs with ``CPU_MJX_XLA_FLAGS`` (before jax is imported).

    Never on a GPU, where fusion is what makes it fast; and not for the 1-DoF/3-DoF studies, whose
    committed regression baselines were made with the default flags."""
    gpu = any(importlib.util.find_spec(p) for p in ("jax_cuda12_plugin", "jax_cuda13_plugin", "jax_rocm60_plugin"))
    if os.environ.get("JAX_PLATFORMS", "").strip().lower() == "cpu" or not gpu:
        os.environ["XLA_FLAGS"] = cpu_mjx_xla_flags(os.environ.get("XLA_FLAGS", ""))


def _tune(args) -> int:
    from .engines.tune import load_tune, run_tune
    from .io.config import StudyError, parse_overrides

    try:
        spec, train, holdout = load_tune(args.config, quick=args.quick, overrides=parse_overrides(args.set))
        if train.study_kind().mjx:
            _unfused_cpu_compilation()  # nothing has been computed yet
        result = run_tune(spec, train, holdout, args.out, progress=not (args.no_progress or args.quiet))
    except StudyError as err:
        print(f"tdpa-jax: error: {err}", file=sys.stderr)
        return 2
    ev = result["evaluation"]
    print(f"tuned {result['tuned_gains']} (from {result['initial_gains']}); held-out objective "
          f"{ev['initial_holdout']['objective']:.4g} -> {ev['tuned_holdout']['objective']:.4g}; results in {args.out}")
    if "comparison" in result:  # the [compare] policies on the same held-out scenarios
        print("held-out objective per policy: " + ", ".join(f"{policy} {row['objective']:.4g}"
                                                            for policy, row in result["comparison"].items())
              + " (comparison.md)")
    return 0


def _distributed_options(args):
    """(address, processes, id) for jax.distributed.initialize, or None to let it detect a managed cluster;
    StudyError naming the option where they are incomplete or out of range."""
    from .io.config import StudyError

    given = {"--coordinator-address": args.coordinator_address, "--num-processes": args.num_processes,
             "--process-id": args.process_id}
    if all(v is None for v in given.values()):
        return None
    missing = [k for k, v in given.items() if v is None]
    if missing:
        raise StudyError(f"{', '.join(missing)}: needed with the other distributed options (or their JAX_COORDINATOR_ADDRESS, "
                         "JAX_NUM_PROCESSES, JAX_PROCESS_ID variables); give all three, or none on a managed cluster")
    for option, value in (("--num-processes (JAX_NUM_PROCESSES)", args.num_processes),
                          ("--process-id (JAX_PROCESS_ID)", args.process_id)):
        if not isinstance(value, int):
            raise StudyError(f"{option}: {value!r} is not an integer")
    if args.num_processes < 1 or not 0 <= args.process_id < args.num_processes:
        raise StudyError(f"--process-id {args.process_id} with --num-processes {args.num_processes}: allowed range "
                         f"0 <= process id < number of processes, at least one process")
    if ":" not in args.coordinator_address:
        raise StudyError(f"--coordinator-address {args.coordinator_address!r}: expected HOST:PORT")
    return args.coordinator_address, args.num_processes, args.process_id


def _sweep_or_check(args) -> int:
    from .engines.sampling import load_sweep
    from .io.config import StudyError, parse_overrides

    try:
        sweep = load_sweep(args.config, quick=args.quick, overrides=parse_overrides(args.set))
        if sweep.study_kind().mjx:
            _unfused_cpu_compilation()  # nothing has been computed yet
        if args.command == "check":
            from .engines.check import run_check

            return run_check(sweep, args.baseline, update=args.update_baseline)
        import jax

        if args.distributed:
            options = _distributed_options(args)
            jax.distributed.initialize(*options) if options else jax.distributed.initialize()
        from .engines.sweep import run_sweep

        summary = run_sweep(sweep, args.out, progress=not (args.no_progress or args.quiet), precision=args.precision,
                            figures=not args.no_figures)
        if jax.process_index() != 0:
            print(f"process {jax.process_index()} of {jax.process_count()}: its chunks are written; process 0 merges them")
        if summary and "fraction_passive" in summary:
            t = summary["timing"]
            print(f"{summary['scenarios']} scenarios: {100 * summary['fraction_passive']:.2f} % passive, "
                  f"{t.get('scenarios_per_s', 0):.3g} scenarios/s, {t.get('instance_steps_per_s', 0):.3g} instance-steps/s; "
                  f"results in {args.out / 'results.parquet'}")
    except StudyError as err:
        print(f"tdpa-jax: error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The Monte Carlo sweep runner: chunked, sharded over every local device, resumable.

Layout of an output directory:

  manifest.json            written first: config hash, versions, git commit, devices, chunking
  chunks/chunk-NNNNN.parquet  one per chunk, each written atomically (temp file + rename)
  results.parquet          all scenarios in id order (``pandas.read_parquet(DIR / "results.parquet")``)
  summary.json             aggregates: fraction passive, quantiles, worst scenarios with ids
  *.png                    drift / peak force against the config's two axes, margin histogram

A chunk is a fixed-size batch (the last one padded by repeating its last scenario, the padding
dropped) placed on a 1-D device mesh with ``NamedSharding(mesh, P("batch"))``; ``shard_map`` runs
the vmapped rollout on each device's slice, and one compiled program serves every chunk. Scenario i depends on (seed, i) alone, so results do not depend on the
chunk size or the device count, and a rerun after a kill resumes from the chunks on disk and ends
with the same table bit for bit.

Multi-host: call ``jax.distributed.initialize()`` in every process (``tdpa-jax sweep --distributed``
does), all processes share DIR (a shared filesystem); process p runs the chunks c with
c % process_count == p on its local devices; all processes meet at a barrier when their chunks are
written, and process 0 merges them.
"""
from __future__ import annotations

import json
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from contextlib import nullcontext
from pathlib import Path

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from ..io import trace_cache
from ..kinds import scenario
from ..io.config import StudyError, check_out_dir
from ..io.storage import (DirectoryLocked, atomic_write, directory_lock, git_commit, package_versions,
                          remove_stale_temp_files, strict_json)
from ..kinds.base import compiling_line
from .sampling import SweepSpec, host_device, log_axes, on_host, sample, sweep_study


def metric_names(sweep: SweepSpec) -> list[str]:
    """The metric columns of a sweep's results table: its kind's Summary fields and verdicts."""
    support = sweep.study_kind().sweep
    return list(support.metrics) + [v for v in support.verdicts()[1] if v not in support.metrics]


def resolved_precision(precision: str | None) -> str:
    """The rollouts' float type: ``precision``, or jax's default float."""
    import jax.numpy as jnp

    return str(np.dtype(precision)) if precision else str(np.dtype(jnp.result_type(float)))


def results_hash(sweep: SweepSpec, precision: str | None = None) -> str:
    """The hash of everything that changes a sweep's results: the config, the rollouts' precision,
    and the float type of the scenario draws (float64 with x64 on, float32 without). Not the chunk
    size or the devices, which do not change them (module docstring)."""
    import hashlib

    import jax.numpy as jnp

    key = {"config": sweep.config_hash(), "precision": resolved_precision(precision),
           "draws": str(jax.dtypes.canonicalize_dtype(jnp.float64))}
    if key["precision"] == "float32":  # float32 chunks written before 895c6e7 under x64 were float64 rollouts:
        key["float32_program"] = "traced with x64 off"  # refuse to resume them rather than mix the two
    return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]


LOCK_PREFIX = ".lock"


def _read_manifest(path: Path) -> dict:
    try:
        manifest = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise StudyError(f"{path}: not a readable sweep manifest ({type(err).__name__}: {err}); refusing to resume "
                         "into this directory: choose a new --out or repair the file") from None
    if not isinstance(manifest, dict):
        raise StudyError(f"{path}: not a sweep manifest (a JSON object); choose a new --out")
    return manifest


def prepare_out_dir(sweep: SweepSpec, out_dir: Path, precision: str | None = None) -> dict:
    """Create DIR and its manifest, or check that DIR holds a run with the same results hash (resume)."""
    check_out_dir(out_dir)
    manifest_path = out_dir / "manifest.json"
    run_hash = results_hash(sweep, precision)
    if manifest_path.exists():
        manifest = _read_manifest(manifest_path)
        if manifest.get("results_hash") != run_hash:
            raise StudyError(
                f"--out {out_dir} holds a sweep of another configuration or precision (results hash "
                f"{manifest.get('results_hash')}, config {manifest.get('config_hash')}, precision "
                f"{manifest.get('precision')}; this one {run_hash}, config {sweep.config_hash()}, precision "
                f"{resolved_precision(precision)}); refusing to resume into it: choose a new --out or remove the directory"
            )
        return manifest
    if out_dir.exists() and any(not p.name.startswith(LOCK_PREFIX) for p in out_dir.iterdir()):
        raise StudyError(f"--out {out_dir}: not empty and has no manifest.json; refusing to write into it")
    manifest = {
        "sweep": sweep.name,
        "results_hash": run_hash,
        "config_hash": sweep.config_hash(),
        "precision": resolved_precision(precision),
        "config": sweep.model_dump(),
        "versions": package_versions(),
        "git_commit": git_commit(),
        "devices": [str(d) for d in jax.devices()],
        "process_count": jax.process_count(),
        "scenarios": sweep.scenarios,
        "chunk_size": sweep.chunk_size,
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    atomic_write(manifest_path, json.dumps(manifest, indent=2).encode())
    return manifest


# jaxlib 0.10's batched LAPACK kernels on a CPU split a batch into tasks on XLA's intra-op thread pool when the batch
# times a FLOP estimate per matrix reaches LAPACK_TASK_FLOP, and wait for the tasks on a thread of that pool, so two
# such kernels at once can wait for each other for ever (gdb: the pool's workers in ParallelBatchMap; seen at 1024
# instances of the SE(3) devices' 6x6 LU and at 512 and 2048 of the SAM's factorisations on a 2-core machine;
# jaxlib 0.11 runs them inline; bench/RESULTS.md, session 32). A kind whose rollout factorises with LAPACK declares
# the batch below which none fans out (``StudyKind.cpu_lapack_call``), and a sweep runs its chunks on such a CPU in
# calls of that size: the same programs, chunk files and results (each scenario is computed on its own).
LAPACK_TASK_FLOP = 200_000  # jaxlib's kMinWorkPerTask (jaxlib/cpu/lapack_kernels.cc)


def fanning_lapack(devices) -> bool:
    """Whether a batched LAPACK kernel on ``devices`` may fan out and wait (CPU devices, jaxlib < 0.11)."""
    import jaxlib

    version = tuple(int(part) for part in jaxlib.__version__.split(".")[:2])
    return version < (0, 11) and any(d.platform == "cpu" for d in devices)


def lapack_fanout_batch(jaxpr, traced_batch: int = 1) -> int | None:
    """The smallest batch at which one of ``jaxpr``'s LAPACK factorisations (in it or nested, every branch) fans
    out on a CPU with jaxlib 0.10, for a jaxpr traced for ``traced_batch`` scenarios: LAPACK_TASK_FLOP over a
    scenario's share of a kernel's work, jaxlib's FLOP estimate per matrix (LU m n min(m, n), Cholesky n^3 / 3,
    triangular solve m^2 k for a (m, m) matrix and k right-hand sides) times the kernel's batch (its leading
    dimensions: those of the scenarios and any a scenario has itself, e.g. a gradient's tangents) over
    ``traced_batch``; None without one."""
    from jax.extend.core import jaxprs_in_params

    def cost(eqn):
        shapes = [v.aval.shape for v in eqn.invars]
        name = eqn.primitive.name
        if name == "lu":
            m, n = shapes[0][-2:]
            work = m * n * min(m, n)
        elif name == "cholesky":
            work = shapes[0][-1] ** 3 // 3
        elif name == "triangular_solve":
            m, b = shapes[0][-1], shapes[1]
            work = m * m * (b[-1] if eqn.params["left_side"] else b[-2])
        else:
            return None
        batch = max(int(np.prod(shape[:-2])) for shape in shapes)
        return work * batch / traced_batch

    def costs(jaxpr):
        for eqn in jaxpr.eqns:
            yield cost(eqn)
            for inner in jaxprs_in_params(eqn.params):
                yield from costs(inner)

    largest = max((c for c in costs(jaxpr) if c), default=None)
    return None if largest is None else int(np.ceil(LAPACK_TASK_FLOP / largest))


class ChunkRunner:
    """One compiled rollout for fixed-size chunks of scenario ids, sharded over local devices; a chunk runs as
    one call, or as several of ``call_size`` scenarios where a CPU's LAPACK kernels could stall (``fanning_lapack``)."""

    def __init__(self, sweep: SweepSpec, chunk_size: int | None = None, devices=None, precision: str | None = None,
                 call_limit: int | None = None):
        """``call_limit``: the most scenarios a device takes in one call (default: the kind's ``cpu_lapack_call``
        on ``fanning_lapack`` devices, else the whole chunk)."""
        self.sweep = sweep
        self.dtype = np.dtype(precision) if precision else None  # default: jax's default float
        self.study = sweep_study(sweep)  # the base study with the sweep's [sim] and defaults
        with self.rollout_precision():  # the kind's chunks (the MJX kinds put their models on the device here)
            self.program = sweep.study_kind().sweep.program(sweep, self.study)
        self.steps = self.program.steps
        self.devices = list(devices if devices is not None else jax.local_devices())
        size = min(chunk_size or sweep.chunk_size, sweep.scenarios)  # never pad beyond the scenarios there are
        n = len(self.devices)
        if call_limit is None and fanning_lapack(self.devices):
            call_limit = sweep.study_kind().cpu_lapack_call
        call = min(size, call_limit * n) if call_limit else size
        self.call_size = -(-call // n) * n  # scenarios a call: a multiple of the device count
        self.padded = -(-size // self.call_size) * self.call_size  # a chunk: whole calls
        self.program.check_size(self.call_size // n, self.dtype.itemsize if self.dtype is not None else None)
        self.metrics = metric_names(sweep)
        self.verdicts = jax.jit(sweep.study_kind().sweep.verdicts()[0])  # one program: eager, its ~30 ops compiled one by one (0.6 s)
        self.verdicts_compiled = None  # compiled for the chunk's summary on the host while the first chunk runs
        self.mesh = Mesh(np.array(self.devices), ("batch",))
        self.sharding = NamedSharding(self.mesh, PartitionSpec("batch"))
        self.compiled = None
        self.compile_s = 0.0
        self.trace_cache = "off"  # hit / miss once compiled (io.trace_cache)

    def rollout_precision(self):
        """The scope in which the chunk program is built and traced. A float32 sweep under x64 (the CLI
        keeps x64 on for the scenario draws, so that both precisions draw the same scenarios) traces its
        program with x64 off, as ``tdpa-jax run --precision float32`` runs: casting only the parameters
        left float64 constants in the loop (MJX's models and internals), so the rollout ran in float64.
        jax's settings are changed for this scope (and thread) alone."""
        return jax.enable_x64(False) if self.dtype == np.float32 and jax.config.jax_enable_x64 else nullcontext()

    def _device_params(self, host):
        """The chunk's parameters as the program takes them: floats in --precision (default jax's), and in a
        float32 program traced with x64 off (``rollout_precision``) 32-bit integers."""
        narrow = self.dtype == np.float32
        def leaf(x):
            x = np.asarray(x)
            if narrow and x.dtype in (np.int64, np.uint64):
                x = x.astype(np.int32 if x.dtype == np.int64 else np.uint32)
            return scenario._as_jnp(x, self.dtype)
        return jax.tree_util.tree_map(leaf, host)

    def _sharded_rollout(self, axes):
        """Each device runs the vmapped rollout on its own slice of the chunk (shard_map), i.e. the
        same program a single device runs on a chunk of that size. (Letting the SPMD partitioner
        split one global program instead changed fusion decisions, and some metrics, in the last
        bit between device counts.)"""
        spec = PartitionSpec("batch")
        return jax.jit(jax.shard_map(self.program.rollout(axes), mesh=self.mesh, in_specs=(spec,), out_specs=spec,
                                     check_vma=False))

    def _compile(self, params):
        """(The chunk program compiled for ``params``, the trace cache's status): read back from the trace
        cache where a persistent compilation cache is set and the sweep, its models and devices match."""
        rollout = self._sharded_rollout(jax.tree_util.tree_map(lambda _: 0, params))
        identity = trace_cache.program_identity(
            "engines.sweep.ChunkRunner", self.program.loop.config, sweep=self.sweep.model_dump(mode="json"),
            study=self.study.model_dump(mode="json"), closes_over=self.program.identity,
            devices=[d.device_kind for d in self.devices])
        with self.rollout_precision():  # the trace cache keys on x64 as set here
            return trace_cache.compile_program(rollout, params, identity)

    def params(self, ids: np.ndarray, typical: bool = False):
        """(numpy Params of every leaf batched, the sampled values) for scenario ids (``typical``: as ``sample``'s)."""
        values, keys = sample(self.sweep, ids, typical)
        with jax.default_device(host_device()):  # kinds build parameters with jnp too (se3_common): not on the card
            return self.program.params(values, keys), values

    def jaxpr(self, ids: np.ndarray):
        """The chunk program's jaxpr for scenario ids, traced as it compiles (one device's slice, not sharded):
        to audit what it computes, e.g. that a float32 sweep has no float64 value."""
        params = self._device_params(self.params(ids)[0])
        with self.rollout_precision():
            return jax.make_jaxpr(self.program.rollout(jax.tree_util.tree_map(lambda _: 0, params)))(params)

    def submit(self, ids: np.ndarray):
        """Build and dispatch a chunk (len(ids) <= the chunk size); returns a pending result.

        The device works asynchronously, so the caller can prepare the next chunk (or write the
        previous one) before ``collect`` waits for this one."""
        real = len(ids)
        padded_ids = np.concatenate([ids, np.repeat(ids[-1:], self.padded - real)])
        t0 = time.perf_counter()
        if self.compiled is None:  # the first chunk: compile while its scenarios are drawn
            self.compiled, self.trace_cache, params, values = self._compile_while_drawing(padded_ids)
            self.compile_s = time.perf_counter() - t0  # draws and rollout, excluded from throughput
        else:
            params, values = self._placed(padded_ids)
        summaries = [self.compiled(part) for part in self._calls(params)]  # dispatched: the device runs them
        if self.verdicts_compiled is None:  # while the host goes on
            host = jax.sharding.SingleDeviceSharding(host_device())
            self.verdicts_compiled = self.verdicts.lower(jax.tree_util.tree_map(
                lambda x: jax.ShapeDtypeStruct((self.padded,) + x.shape[1:], x.dtype, sharding=host), summaries[0])).compile()
        return ids, values, summaries

    def _calls(self, params) -> list:
        """A chunk's parameters as the parameters of its calls (``call_size`` scenarios each, sharded as the program
        takes them)."""
        if self.call_size == self.padded:
            return [params]
        return [jax.device_put(jax.tree_util.tree_map(lambda x: x[start:start + self.call_size], params), self.sharding)
                for start in range(0, self.padded, self.call_size)]

    def _placed(self, ids, typical: bool = False):
        """(the chunk's parameters on the devices, the sampled values)."""
        host, values = self.params(ids, typical)
        return jax.device_put(self._device_params(host), self.sharding), values

    def _signature(self, ids):
        """The chunk's parameters as shapes, dtypes and shardings (``jax.ShapeDtypeStruct``), from the ``typical``
        parameters of one scenario (every leaf is batched along its first axis): what the program is compiled
        for, without drawing and placing a whole typical chunk (1.3 s at 131072 scenarios in a fresh process on
        an H100 host, mostly the draws' first compile, which the real chunk pays now: no warm gain beyond the
        spread, bench/RESULTS.md session 32)."""
        one = self._device_params(self.params(ids[:1], typical=True)[0])
        return jax.tree_util.tree_map(
            lambda x: jax.ShapeDtypeStruct((len(ids),) + x.shape[1:], x.dtype, sharding=self.sharding), one)

    def _compile_while_drawing(self, ids):
        """(compiled program, trace cache status, parameters on the devices, values) of the first chunk: the
        program is compiled in a thread for the chunk's ``_signature`` while the scenarios are drawn here (the
        draws' own first compile, ~1 s on a CPU, no longer adds to the program's)."""
        typical = self._signature(ids[:self.call_size])
        with ThreadPoolExecutor(1) as pool:
            compiling = pool.submit(self._compile, typical)
            params, values = self._placed(ids)
            compiled, status = compiling.result()
        signature = lambda tree: (jax.tree_util.tree_structure(tree),
                                  [(x.shape, x.dtype) for x in jax.tree_util.tree_leaves(tree)])
        first_call = self._calls(params)[0]
        if signature(first_call) != signature(typical):  # a kind whose shapes follow the values: compile again
            compiled, status = self._compile(first_call)
        return compiled, status, params, values

    def collect(self, pending) -> dict[str, np.ndarray]:
        """Wait for a submitted chunk; its table of ids, sampled parameters and metrics."""
        ids, values, summaries = pending
        real = len(ids)
        summaries = jax.device_get(summaries)
        # the calls' summaries as one, on the host: the verdicts below run there (sampling.host_device)
        summary = on_host(summaries[0] if len(summaries) == 1 else
                          jax.tree_util.tree_map(lambda *parts: np.concatenate(parts), *summaries))
        table = {"scenario": ids.astype(np.int64)}
        for name, vals in values.items():
            table[name] = vals[:real]
        s = {k: np.asarray(v)[:real] for k, v in summary._asdict().items()}
        s.update({k: np.asarray(v)[:real] for k, v in self.verdicts_compiled(summary).items()})  # finite: every value too
        table.update({name: s[name] for name in self.metrics})
        return table

    def run(self, ids: np.ndarray) -> dict[str, np.ndarray]:
        """``collect(submit(ids))``: the table of one chunk."""
        return self.collect(self.submit(ids))


CHUNK_METADATA_KEY = b"tdpa_jax.chunk"


def _to_arrow(table: dict, chunk_metadata: dict | None = None):
    import pyarrow as pa

    arrow = pa.table({k: pa.array(v.tolist() if v.dtype == object else v) for k, v in table.items()})
    if chunk_metadata is not None:
        arrow = arrow.replace_schema_metadata({**(arrow.schema.metadata or {}),
                                               CHUNK_METADATA_KEY: json.dumps(chunk_metadata).encode()})
    return arrow


def _chunk_path(out_dir: Path, c: int) -> Path:
    return out_dir / "chunks" / f"chunk-{c:05d}.parquet"


def _chunk_range(sweep: SweepSpec, c: int) -> tuple[int, int]:
    size = sweep.chunk_size
    return c * size, min((c + 1) * size, sweep.scenarios)


def chunk_status(path: Path, run_hash: str, first: int, stop: int) -> str:
    """"missing", "ok", or why a chunk on disk cannot be used: "unreadable: ..." (a torn or garbage
    file: it is recomputed) or "foreign: ..." (readable, but of another run or range: refused)."""
    import pyarrow.parquet as pq

    if not path.exists():
        return "missing"
    try:
        meta = pq.read_metadata(path)
        info = json.loads((meta.schema.to_arrow_schema().metadata or {})[CHUNK_METADATA_KEY])
    except KeyError:
        return "foreign: it carries no tdpa_jax chunk record"
    except Exception as err:  # pyarrow raises ArrowInvalid / OSError for torn or garbage files
        return f"unreadable: {type(err).__name__}: {err}"
    if info.get("results_hash") != run_hash:
        return f"foreign: written by a run with results hash {info.get('results_hash')}, this run's is {run_hash}"
    if (info.get("first"), info.get("stop")) != (first, stop) or meta.num_rows != stop - first:
        return (f"foreign: holds scenarios [{info.get('first')}, {info.get('stop')}) in {meta.num_rows} rows, "
                f"expected [{first}, {stop})")
    return "ok"


def chunks_to_run(sweep: SweepSpec, out_dir: Path, chunks: list[int], run_hash: str, say=print) -> list[int]:
    """The chunks of ``chunks`` that must be (re)computed; a foreign chunk is a StudyError naming it."""
    todo = []
    for c in chunks:
        path = _chunk_path(out_dir, c)
        status = chunk_status(path, run_hash, *_chunk_range(sweep, c))
        if status.startswith("foreign"):
            raise StudyError(f"{path}: {status}; refusing to merge it: remove it (or the directory) to recompute")
        if status.startswith("unreadable"):
            say(f"{path}: {status}; recomputing it")
        if status != "ok":
            todo.append(c)
    return todo


def run_sweep(sweep: SweepSpec, out_dir: Path, progress: bool = True, devices=None, precision: str | None = None,
              runner: "ChunkRunner | None" = None, figures: bool = True) -> dict:
    """Run (or resume) the sweep into out_dir; returns summary.json's content (process 0).
    ``runner``: a ChunkRunner of this sweep and precision, to reuse its compiled program. ``figures``: False
    writes no maps (``tdpa-jax plot DIR`` draws them later from results.parquet): seconds saved after the last chunk.

    Resume integrity: the directory is locked for the run (a second process on it refuses, naming
    the holder); temp files of a killed run are removed; each chunk records the results hash and its
    scenario range, checked before it is reused: an unreadable chunk is recomputed with a message, a
    foreign one (another run's, or another range) is refused.

    Example::

        >>> import tdpa_jax
        >>> sweep = tdpa_jax.load_sweep("mc-1dof-stability", quick=True,
        ...                             overrides=tdpa_jax.parse_overrides(["scenarios=32", "sim.duration=0.5"]))
        >>> summary = tdpa_jax.run_sweep(sweep, "runs/mc", progress=False)
        >>> summary["scenarios"], summary["fraction_passive"]
        (32, 1.0)
    """
    out_dir = Path(out_dir)
    check_out_dir(out_dir)
    if runner is None:
        runner = ChunkRunner(sweep, devices=devices, precision=precision)  # size checks; compiles nothing yet
    elif runner.sweep.config_hash() != sweep.config_hash() or runner.dtype != (np.dtype(precision) if precision else None):
        raise StudyError("run_sweep: the runner was built for another sweep configuration or precision")
    try:
        with directory_lock(out_dir, f"{LOCK_PREFIX}-process{jax.process_index()}"):
            return _run_locked(sweep, out_dir, runner, progress, precision, figures)
    except DirectoryLocked as err:
        raise StudyError(str(err)) from None


def _prepare_shared_out_dir(sweep: SweepSpec, out_dir: Path, precision: str | None) -> None:
    """``prepare_out_dir`` and the removal of a killed run's temp files, by process 0 alone while the others wait;
    then the others check its manifest. Each process holds only its own lock, so otherwise one process's
    cleanup could delete another's half-written manifest or chunk (found as a flaky two-process test)."""
    def prepare_and_clean():
        prepare_out_dir(sweep, out_dir, precision)
        for directory in (out_dir, out_dir / "chunks"):
            if directory.is_dir():
                remove_stale_temp_files(directory)  # left by a killed run; no process writes before the barrier

    if jax.process_count() == 1:
        prepare_and_clean()
        return
    from jax.experimental import multihost_utils

    if jax.process_index() == 0:
        prepare_and_clean()
    multihost_utils.sync_global_devices("tdpa_jax.engines.sweep: output directory prepared")
    if jax.process_index() != 0:
        prepare_out_dir(sweep, out_dir, precision)  # reads and checks process 0's manifest


def _run_locked(sweep: SweepSpec, out_dir: Path, runner: "ChunkRunner", progress: bool, precision: str | None,
                figures: bool = True) -> dict:
    import pyarrow.parquet as pq
    from tqdm.auto import tqdm  # a widget in a notebook, text elsewhere

    _prepare_shared_out_dir(sweep, out_dir, precision)
    run_hash = results_hash(sweep, precision)
    n, size = sweep.scenarios, sweep.chunk_size
    chunks = [c for c in range(-(-n // size)) if c % jax.process_count() == jax.process_index()]
    todo = chunks_to_run(sweep, out_dir, chunks, run_hash, say=lambda msg: tqdm.write(msg, file=sys.stderr))
    done_scenarios = sum(min(size, n - c * size) for c in chunks if c not in todo)
    bar = tqdm(total=sum(min(size, n - c * size) for c in chunks), initial=done_scenarios, unit="scen",
               desc=sweep.name, disable=not progress, smoothing=0.1)
    t_start, ran = time.perf_counter(), 0
    if todo and runner.compiled is None and progress:
        tqdm.write(compiling_line(sweep.study_kind().mjx, " the chunk program"), file=sys.stderr)

    written = {}  # chunk -> its Arrow table, so that finalize need not read back what this run wrote
    disk = ThreadPoolExecutor(1)  # Arrow writes a chunk's file (without the GIL) while the next chunk is prepared
    writes = []

    def write(c, pending):
        nonlocal ran
        table = runner.collect(pending)
        first, stop = _chunk_range(sweep, c)
        arrow = written[c] = _to_arrow(table, {"results_hash": run_hash, "first": first, "stop": stop})
        writes.append(disk.submit(atomic_write, _chunk_path(out_dir, c), writer=lambda tmp: pq.write_table(arrow, tmp)))
        ran += len(table["scenario"])
        bar.update(len(table["scenario"]))
        rate = ran * runner.steps / max(time.perf_counter() - t_start - runner.compile_s, 1e-9)
        bar.set_postfix(instance_steps_per_s=f"{rate:.3g}")

    # Pipelined: chunk c+1 is built and dispatched before chunk c is collected and written.
    in_flight = None
    with disk:
        for c in todo:
            pending = runner.submit(np.arange(c * size, min((c + 1) * size, n)))
            if in_flight is not None:
                write(*in_flight)
            in_flight = (c, pending)
        if in_flight is not None:
            write(*in_flight)
    for done in writes:
        done.result()  # a failed write raises here, before anything is merged
    bar.close()
    elapsed = time.perf_counter() - t_start - runner.compile_s
    if jax.process_count() > 1:  # every process has written its chunks before process 0 merges them
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices("tdpa_jax.engines.sweep: chunks written")
    if jax.process_index() != 0:
        return {}
    missing = [c for c in range(-(-n // size)) if chunk_status(_chunk_path(out_dir, c), run_hash, *_chunk_range(sweep, c)) != "ok"]
    if missing:  # other hosts are still running
        return {"incomplete_chunks": missing}
    return finalize(sweep, out_dir, {"run_s": elapsed, "compile_s": runner.compile_s, "scenarios_run": ran,
                                     "steps": runner.steps, "trace_cache": runner.trace_cache,
                                     "devices": [str(d) for d in runner.devices]}, tables=written, figures=figures)


def read_results(out_dir: Path, sweep: SweepSpec, tables: dict | None = None):
    """The sweep's chunks (only its own: chunk 0 .. ceil(scenarios / chunk_size) - 1) in id order, as one
    DataFrame (concatenated as Arrow tables and converted once: 2-4x faster than a pandas concat at 10^6 rows).
    ``tables``: {chunk: Arrow table} already in memory (the ones a run just wrote); the rest are read."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    tables = tables or {}
    chunks = range(-(-sweep.scenarios // sweep.chunk_size))
    return pa.concat_tables([tables[c] if c in tables else pq.read_table(_chunk_path(Path(out_dir), c))
                             for c in chunks]).to_pandas()


def aggregate(df, sweep: SweepSpec) -> dict:
    """summary.json: the fraction of every boolean verdict, the kind's fractions, quantiles and worst
    scenarios (``SweepReport``), and the smallest passivity margin with its tolerance where the kind has one."""
    support = sweep.study_kind().sweep
    report = support.report
    qs = [0.0, 0.05, 0.25, 0.5, 0.75, 0.95, 1.0]
    quant = lambda col: {f"q{int(q * 100):02d}": float(v) for q, v in zip(qs, df[col].quantile(qs))}  # one pass a column
    def worst(col, ascending):  # the column sorted alone (as the frame's sort_values orders it, NaN last), not every column
        rows = df[col].sort_values(ascending=ascending).head(5)
        return [{"scenario": int(s), col: float(v)} for s, v in zip(df.loc[rows.index, "scenario"], rows)]

    return {
        "sweep": sweep.name,
        "kind": sweep.kind,
        "scenarios": int(len(df)),
        **{f"fraction_{name}": float(df[name].mean()) for name in support.verdicts()[1] if df[name].dtype == bool},
        **{name: fraction(df) for name, fraction in report.fractions.items()},
        **passivity_margin_summary(df),
        "quantiles": {col: quant(col) for col in report.quantiles},
        "worst": {col: worst(col, ascending) for col, ascending in report.worst},
    }


def passivity_margin_summary(df) -> dict:
    """The smallest passivity margin, and beside it the tolerance the ``passive`` verdict applied to that
    scenario and the largest it applied to any (float32 margins of a few -1e-8 J are rounding, passive by a
    tolerance of 64 ulp of the energies handled: core.verdicts.passivity_tolerance). {} for kinds without."""
    if "min_passivity_margin" not in df:
        return {}
    margins = df["min_passivity_margin"]
    summary = {"min_passivity_margin": float(margins.min())}
    if "passivity_tolerance" in df and margins.notna().any():
        tolerance = df["passivity_tolerance"]
        summary["passivity_tolerance_at_min_margin"] = float(tolerance[margins.idxmin()])
        summary["passivity_tolerance_max"] = float(tolerance.max())
    return summary


def finalize(sweep: SweepSpec, out_dir: Path, timing: dict, tables: dict | None = None, figures: bool = True) -> dict:
    """Merge the chunks into results.parquet, write summary.json and (``figures``) the figures (``tables``: as
    ``read_results``)."""
    from ..io import plots

    df = read_results(out_dir, sweep, tables)

    def encoded_figures():
        if not figures:
            return {}
        drawn = map_figures(df, sweep.kind, sweep.axes, sweep.params, sweep.sim.model_dump())
        return {name: plots.encode(fig) for name, fig in drawn.items()}

    # matplotlib (no pyplot: one Figure per thread) draws while Arrow writes results.parquet without the GIL
    with ThreadPoolExecutor(1) as pool:
        encoding = pool.submit(encoded_figures)
        atomic_write(out_dir / "results.parquet", writer=lambda tmp: df.to_parquet(tmp, index=False))
        summary = aggregate(df, sweep)
        if timing.get("scenarios_run"):
            timing["scenarios_per_s"] = timing["scenarios_run"] / max(timing["run_s"], 1e-12)
            timing["instance_steps_per_s"] = timing["scenarios_per_s"] * timing["steps"]
        summary["timing"] = timing
        atomic_write(out_dir / "summary.json", strict_json(summary))
        for name, data in encoding.result().items():
            atomic_write(out_dir / name, data)
    return summary


def map_figures(df, kind: str, axes: list[str], params: dict, sim: dict) -> dict:
    """A sweep's figures from its results and config (``finalize`` and ``tdpa-jax plot`` alike): the
    kind's maps against ``axes``, log-distributed parameters on log axes, axis labels with units."""
    from ..io import plots
    from ..kinds import get_kind
    from .reference import one_unit, parameter_labels

    rotary = sim.get("dof", 1) == 1  # the Euclidean kind's 1-DoF task is rotary; units "[rad or m]" pick one
    labels = parameter_labels(kind, axes, rotary=rotary)
    maps = {name: tuple((col, one_unit(label, rotary)) for col, label in metrics)
            for name, metrics in get_kind(kind).sweep.report.maps.items()}
    return plots.sweep_figures(df, axes, maps, log_axes=log_axes(axes, params), labels=labels)

"""Hard edges (issue 17): file names that cannot escape --out, outputs that respect the umask and
parse as strict JSON, sweeps that cannot resume into mixed results, tune checkpoints validated, sizes
checked before compiling, and every former traceback an exit 2 naming the file or field."""
import copy
import json
import os
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from conftest import run_cli
from test_teleop import WALL_CASE

from tdpa_jax import cli
from tdpa_jax.io import config, sizes, storage
from tdpa_jax.engines import sampling, tune
from tdpa_jax.kinds.euclidean_study import run_study, write_all
from tdpa_jax.engines.sweep import ChunkRunner, run_sweep

ROOT = Path(__file__).resolve().parents[1]
QUIET = {"progress": lambda _: None}


def _toml(d: dict) -> str:
    """A minimal TOML writer for the flat test studies below."""
    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{json.dumps(k)} = {value(x)}" for k, x in v.items()) + " }"
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return repr(v)

    lines = [f"{k} = {value(v)}" for k, v in d.items() if not isinstance(v, dict)]
    for table, body in d.items():
        if isinstance(body, dict):
            lines.append(f"[{table}]")
            lines += [f"{json.dumps(k)} = {value(v)}" for k, v in body.items()]
    return "\n".join(lines) + "\n"


def _study_raw(**over):
    raw = {"name": "edge", "sim": {"duration": 0.2, "record_every": 0}, "defaults": copy.deepcopy(WALL_CASE)}
    raw.update(over)
    return raw


def _main(capsys, *argv):
    """``tdpa-jax ARGV`` in this process (for errors raised before anything compiles); the CLI's
    environment defaults (JAX_ENABLE_X64, XLA_FLAGS) are undone, so later subprocesses see ours, and its
    persistent compilation cache stays off (it would stay on for every later test of this process, which
    then serialises each compiled program: one such serialisation crashed a full run with a segfault in
    jaxlib's executable.serialize())."""
    saved = dict(os.environ)
    argv = [str(a) for a in argv]
    if argv and not argv[0].startswith("-"):
        argv = [argv[0], "--no-compilation-cache", *argv[1:]]
    try:
        code = cli.main(argv)
    finally:
        os.environ.clear()
        os.environ.update(saved)
    return code, capsys.readouterr().err


# ------------------------------------------------------------------ names and paths
@pytest.mark.parametrize("raw,field", [
    (_study_raw(cases=[{"name": "x/../../elsewhere/NAME"}]), "cases[0].name"),
    (_study_raw(name="../../NAME"), "'name'"),
    (_study_raw(name=".hidden"), "'name'"),
    (_study_raw(cases=[{"name": "a..b"}]), "cases[0].name"),
])
def test_unsafe_names_are_refused_with_the_field(raw, field, tmp_path, capsys):
    path = tmp_path / "deep" / "study.toml"
    path.parent.mkdir()
    path.write_text(_toml(raw))
    code, err = _main(capsys, "run", path, "--out", tmp_path / "deep" / "out")
    assert code == 2 and field in err and "safe file name" in err
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["deep", "study.toml"]  # nothing written anywhere


def test_grid_labels_are_mapped_to_safe_names():
    raw = _study_raw(grid={"x0": [[0.0], [0.1]]})
    names = [c.name for c in config.parse_study(raw).cases]
    assert all(config.SAFE_NAME.fullmatch(n) for n in names) and len(set(names)) == 2


def test_no_file_is_written_outside_the_output_directory(tmp_path):
    with pytest.raises(config.StudyError, match="outside --out"):
        write_all(tmp_path / "out", {"../escaped.png": b"x"})
    assert not (tmp_path / "escaped.png").exists()


@pytest.mark.parametrize("umask,mode", [(0o022, 0o644), (0o002, 0o664)])
def test_outputs_respect_the_umask(tmp_path, umask, mode):
    old = os.umask(umask)
    try:
        run_study(config.parse_study(_study_raw()), tmp_path / "out", figures=False, **QUIET)
    finally:
        os.umask(old)
    files = list((tmp_path / "out").iterdir())
    assert {"summary.json", "metrics.csv"} <= {f.name for f in files}
    assert {oct(f.stat().st_mode & 0o777) for f in files} == {oct(mode)}


def test_strict_json_turns_non_finite_values_into_null_with_a_flag():
    data = json.loads(storage.strict_json({"a": float("nan"), "b": [1.0, float("inf")], "c": {"d": -float("inf")}}),
                      parse_constant=lambda c: pytest.fail(c))
    assert data["a"] is None and data["b"] == [1.0, None] and data["c"]["d"] is None
    assert data["nonfinite_fields"] == ["a", "b[1]", "c.d"]
    assert "nonfinite_fields" not in json.loads(storage.strict_json({"a": 1.0}))


# ------------------------------------------------------------------ former tracebacks: exit 2, the file or field named
def test_binary_file_and_directory_as_study(tmp_path, capsys):
    (tmp_path / "bin.toml").write_bytes(b"\x00\xff\xfe\x01binary")
    code, err = _main(capsys, "run", tmp_path / "bin.toml")
    assert code == 2 and "bin.toml" in err and "not a text file" in err
    (tmp_path / "dir.toml").mkdir()
    code, err = _main(capsys, "run", tmp_path / "dir.toml")
    assert code == 2 and "is a directory" in err


def test_an_out_below_a_file_is_refused_before_computing(tmp_path, capsys):
    (tmp_path / "f").write_text("keep")
    path = tmp_path / "s.toml"
    path.write_text(_toml(_study_raw()))
    code, err = _main(capsys, "run", path, "--out", tmp_path / "f" / "out")
    assert code == 2 and "--out" in err
    assert (tmp_path / "f").read_text() == "keep"


@pytest.mark.parametrize("change,needle", [
    ({"sim": {"duration": True}}, "sim: field 'duration'"),
    ({"cases": [{"channel": {"forward": {"trace_dt": 0.001}}}, {"channel": {"forward": {"trace_dt": 0.002}}}]},
     "channel.forward.trace_dt"),
    ({"sim": {"dt": 10.0, "duration": 1.0}}, "rounds to 0 steps"),
])
def test_bad_studies_exit_2_with_the_field(tmp_path, capsys, change, needle):
    path = tmp_path / "s.toml"
    path.write_text(_toml(_study_raw(**change)))
    code, err = _main(capsys, "run", path, "--out", tmp_path / "out")
    assert code == 2 and needle in err, err
    assert not (tmp_path / "out").exists()


def test_a_delay_longer_than_any_int32_runs_with_a_ring_no_larger_than_the_run():
    study = config.parse_study(_study_raw(defaults=dict(copy.deepcopy(WALL_CASE), rtt_ms=1e12)))
    from tdpa_jax.kinds import scenario

    assert scenario.loop_config(study).max_delay_steps == study.sim.steps
    result = run_study(study, None, **QUIET)
    assert result["cases"][0]["finite"] and result["cases"][0]["peak_slave_force"] == 0.0  # nothing arrives


def test_a_float32_run_beyond_its_stamp_range_is_refused_before_compiling(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(_toml(_study_raw(sim={"duration": 20000.0, "record_every": 0})))
    res = run_cli("run", path, "--precision", "float32", "--out", tmp_path / "out", cwd=tmp_path, timeout=120)
    assert res.returncode == 2 and "sim.duration" in res.stderr and "float32" in res.stderr
    assert not (tmp_path / "out").exists()


def test_a_batch_that_cannot_fit_names_the_field_before_compiling():
    study = config.parse_study(_study_raw(sim={"duration": 5e5, "record_every": 1}))
    with pytest.raises(config.StudyError, match="sim.record_every"):
        run_study(study, None, **QUIET)
    with pytest.raises(config.StudyError, match="reduce sim.max_delay_ms"):
        sizes.check_memory(sizes.rollout_bytes(1000, 10**6, 3, 0, 0, 1, 8), "the number of cases", limit=2**30)


# ------------------------------------------------------------------ sweeps and checks
SWEEP = {"name": "edge-sweep", "base": "ch3-1dof-wall", "scenarios": 8, "seed": 1, "chunk_size": 4,
         "sim": {"duration": 0.2, "max_delay_ms": 100, "record_every": 0},
         "params": {"rtt_ms": {"dist": "uniform", "low": 0.0, "high": 200.0},
                    "channel.forward.loss": {"dist": "uniform", "low": 0.0, "high": 0.3}}}


def _sweep(**over):
    return sampling.parse_sweep({**copy.deepcopy(SWEEP), **over})


@pytest.fixture(scope="module")
def sweep_dirs(tmp_path_factory):
    """A reference run and a run of another seed (its chunks are 'foreign' to the reference)."""
    d = tmp_path_factory.mktemp("edges")
    ref = run_sweep(_sweep(), d / "ref", progress=False)
    run_sweep(_sweep(seed=2), d / "other", progress=False)
    return d, ref, pd.read_parquet(d / "ref" / "results.parquet")


def _copy_run(src: Path, dst: Path):
    import shutil

    shutil.copytree(src, dst)
    (dst / "results.parquet").unlink()


def test_a_precision_change_refuses_to_resume(sweep_dirs):
    d, _, _ = sweep_dirs
    with pytest.raises(config.StudyError, match="another configuration or precision"):
        run_sweep(_sweep(), d / "ref", progress=False, precision="float32")


def test_a_foreign_chunk_is_detected(sweep_dirs):
    d, _, _ = sweep_dirs
    _copy_run(d / "ref", d / "foreign")
    (d / "other" / "chunks" / "chunk-00001.parquet").replace(d / "foreign" / "chunks" / "chunk-00001.parquet")
    with pytest.raises(config.StudyError, match=r"chunk-00001.parquet: foreign: written by a run with results hash"):
        run_sweep(_sweep(), d / "foreign", progress=False)


def test_a_failed_chunk_write_fails_the_sweep_and_a_rerun_completes_it(sweep_dirs, tmp_path, monkeypatch):
    """Chunk files are written in a thread beside the next chunk's work: a write that fails (a full disk)
    must still fail the run before anything is merged, leave no torn file, and a rerun resumes to the
    reference's table."""
    import pyarrow.parquet as pq

    _, _, ref = sweep_dirs
    real = pq.write_table

    def full_disk(table, where, *args, **kwargs):
        if "chunk-00001" in str(where):
            raise OSError(28, "No space left on device")
        return real(table, where, *args, **kwargs)

    monkeypatch.setattr(pq, "write_table", full_disk)
    with pytest.raises(OSError, match="No space left"):
        run_sweep(_sweep(), tmp_path / "full", progress=False)
    assert not (tmp_path / "full" / "results.parquet").exists()
    assert sorted(p.name for p in (tmp_path / "full" / "chunks").iterdir()) == ["chunk-00000.parquet"]
    monkeypatch.setattr(pq, "write_table", real)
    run_sweep(_sweep(), tmp_path / "full", progress=False)
    pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "full" / "results.parquet"), ref)


def test_a_truncated_chunk_is_recomputed_and_temp_files_are_removed(sweep_dirs, capsys):
    d, _, ref = sweep_dirs
    _copy_run(d / "ref", d / "torn")
    chunk = d / "torn" / "chunks" / "chunk-00000.parquet"
    chunk.write_bytes(chunk.read_bytes()[:100])
    stale = [d / "torn" / ".summary.json.abc123.tmp", d / "torn" / "chunks" / ".chunk-00001.parquet.x.tmp"]
    for path in stale:
        path.write_text("left by a kill")
    run_sweep(_sweep(), d / "torn", progress=False)
    assert "chunk-00000.parquet: unreadable" in capsys.readouterr().err
    pd.testing.assert_frame_equal(pd.read_parquet(d / "torn" / "results.parquet"), ref)
    assert not any(p.exists() for p in stale)


def test_a_second_process_on_the_same_out_refuses_naming_the_holder(sweep_dirs):
    d, _, _ = sweep_dirs
    with storage.directory_lock(d / "ref", ".lock-process0"):
        with pytest.raises(config.StudyError, match=rf"in use by pid {os.getpid()} on"):
            run_sweep(_sweep(), d / "ref", progress=False)
    run_sweep(_sweep(), d / "ref", progress=False)  # released: it resumes (nothing left to run)


def test_a_malformed_manifest_exits_2(sweep_dirs, tmp_path, capsys):
    d, _, _ = sweep_dirs
    (tmp_path / "sw.toml").write_text(_toml(SWEEP))
    out = tmp_path / "out"
    out.mkdir()
    (out / "manifest.json").write_text("{not json")
    code, err = _main(capsys, "sweep", tmp_path / "sw.toml", "--out", out, "--no-progress")
    assert code == 2 and "manifest.json" in err and "not a readable sweep manifest" in err


def test_summary_json_of_a_sweep_is_strict(sweep_dirs):
    d, ref, _ = sweep_dirs
    json.loads((d / "ref" / "summary.json").read_text(), parse_constant=lambda c: pytest.fail(c))
    assert ref["fraction_passive"] == 1.0


def test_a_chunk_size_beyond_the_scenarios_is_clipped():
    assert ChunkRunner(_sweep(chunk_size=10**8), devices=None).padded == 8


@pytest.mark.parametrize("over,needle", [
    ({"scenarios": 1e12}, "scenarios"), ({"scenarios": 2**40}, "scenarios"), ({"chunk_size": 2.5}, "chunk_size"),
])
def test_sweep_sizes_are_validated(over, needle):
    with pytest.raises(config.StudyError, match=needle):
        _sweep(**over)


@pytest.mark.parametrize("content,needle", [
    ("[]", "not a baseline"), ('{"metrics": {"drift_rms": ["a"]}}', "drift_rms"), (None, "not a readable baseline"),
])
def test_bad_baselines_exit_2(tmp_path, capsys, content, needle):
    base = tmp_path / "base.json"
    if content is None:
        base.mkdir()
    else:
        base.write_text(content)
    code, err = _main(capsys, "check", ROOT / "studies" / "ci-check.toml", "--baseline", base)
    assert code == 2 and needle in err, err


def test_update_baseline_into_a_directory_exits_2_before_computing(tmp_path, capsys):
    (tmp_path / "b").mkdir()
    code, err = _main(capsys, "check", ROOT / "studies" / "ci-check.toml", "--baseline", tmp_path / "b",
                      "--update-baseline")
    assert code == 2 and "is a directory" in err


# ------------------------------------------------------------------ tuning
TUNE_RAW = tomllib.loads((ROOT / "tdpa_jax" / "studies" / "tune" / "tune-1dof-wall.toml").read_text())


def test_an_optax_function_that_is_no_optimiser_is_refused():
    raw = copy.deepcopy(TUNE_RAW)
    raw["optimizer"]["name"] = "chain"
    with pytest.raises(config.StudyError, match="optimizer.name.*'chain'"):
        tune.parse_tune(raw, ROOT)


@pytest.fixture(scope="module")
def checkpoint_template():
    import jax.numpy as jnp

    spec = tune.parse_tune(copy.deepcopy(TUNE_RAW), ROOT)[0]
    theta = {k: jnp.asarray(v) for k, v in tune.to_unconstrained(spec.tune).items()}
    return spec, theta, tune.optimizer(spec.optimizer).init(theta)


def _bad_checkpoints(spec, theta, opt_state, path: Path):
    good = lambda it, th, hist: tune._save_checkpoint(path, spec.config_hash(), it, th, opt_state, hist)
    row = {"iteration": 0, "loss": 1.0, "grad_norm": 1.0, "K": 0.01}
    yield "truncated", lambda: (good(2, theta, [row, row]), path.write_bytes(path.read_bytes()[:60])), "not a readable"
    yield "garbage", lambda: path.write_bytes(os.urandom(400)), "not a readable"
    yield "negative iteration", lambda: good(-5, theta, []), "outside the allowed range"
    yield "history", lambda: good(3, theta, [row]), "history rows"
    yield "nan theta", lambda: good(1, {k: v * float("nan") for k, v in theta.items()}, [row]), "not finite"

    def incomplete():
        with open(path, "wb") as f:
            np.savez(f, meta=np.array(json.dumps({"config_hash": spec.config_hash()})))
    yield "incomplete", incomplete, "incomplete checkpoint metadata"


def test_bad_tune_checkpoints_are_refused_with_the_file_named(checkpoint_template, tmp_path):
    spec, theta, opt_state = checkpoint_template
    path = tmp_path / "checkpoint.npz"
    for label, make, needle in _bad_checkpoints(spec, theta, opt_state, path):
        make()
        with pytest.raises(config.StudyError, match=needle) as err:
            tune._load_checkpoint(path, spec.config_hash(), theta, opt_state, spec.optimizer.steps)
        assert str(path) in str(err.value), label


def test_two_processes_on_one_out_the_second_refuses(tmp_path):
    """A long CLI sweep holds --out; a second CLI process on it exits 2 naming the holder's pid."""
    import signal
    import time

    (tmp_path / "long.toml").write_text(_toml({**SWEEP, "scenarios": 100000, "chunk_size": 64,
                                               "sim": {**SWEEP["sim"], "duration": 2.0}}))
    first = run_cli("sweep", "long.toml", "--out", "out", "--no-progress", cwd=tmp_path, popen=True)
    try:
        deadline = time.time() + 300
        while time.time() < deadline and not (tmp_path / "out" / "manifest.json").exists() and first.poll() is None:
            time.sleep(0.05)
        assert first.poll() is None, first.communicate()
        second = run_cli("sweep", "long.toml", "--out", "out", "--no-progress", cwd=tmp_path, timeout=120)
        assert first.poll() is None  # still running: the refusal was not a race with its end
        assert second.returncode == 2 and f"in use by pid {first.pid}" in second.stderr, second.stderr
    finally:
        first.send_signal(signal.SIGKILL)
        first.wait()

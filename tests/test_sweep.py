"""The Monte Carlo engine: sampling depends on (seed, i) only; chunk size and device count do not
change results; a SIGKILLed sweep resumes to the identical table; a changed config is refused;
sampled parameters land in the table as used; ``check`` catches a planted regression."""
import json
import signal
import time
from types import SimpleNamespace

import jax
import numpy as np
import pandas as pd
import pytest
from conftest import run_cli

from tdpa_jax.io import config
from tdpa_jax.engines import sampling
from tdpa_jax.engines.sweep import ChunkRunner
from tdpa_jax.kinds import get_kind

SWEEP = """
name = "tiny-sweep"
base = "ch3-1dof-wall"
scenarios = {scenarios}
seed = 3
chunk_size = {chunk}
axes = ["rtt_ms", "compensator"]
[sim]
duration = {duration}
max_delay_ms = 320
record_every = 0
[params]
rtt_ms = {{ dist = "uniform", low = 0.0, high = 600.0 }}
"channel.forward.loss" = {{ dist = "uniform", low = 0.0, high = 0.3 }}
"channel.backward.loss" = {{ same_as = "channel.forward.loss" }}
"channel.forward.jitter_ms" = {{ dist = "uniform", low = 0.0, high = 15.0 }}
K = {{ dist = "log_uniform", low = 1e-4, high = 1.0 }}
"slave.mass" = {{ dist = "normal", mean = 0.02, std = 0.005, low = 0.01, high = 0.03 }}
"wall.stiffness" = {{ grid = [200.0, 500.0] }}
compensator = {{ dist = "choice", values = ["none", "accumulator", "gain"] }}
[check]
rtol = 1e-6
"""


def _sweep_text(scenarios=96, chunk=32, duration=0.5):
    return SWEEP.format(scenarios=scenarios, chunk=chunk, duration=duration)


def _parse(text):
    import tomllib

    return sampling.parse_sweep(tomllib.loads(text))


@pytest.mark.slow
def test_draws_depend_on_seed_and_id_only():
    sweep = _parse(_sweep_text())
    all_values, all_keys = sampling.sample(sweep, np.arange(96))
    part_values, part_keys = sampling.sample(sweep, np.arange(40, 60))
    for name in all_values:
        np.testing.assert_array_equal(all_values[name][40:60], part_values[name])
    np.testing.assert_array_equal(all_keys[0][40:60], part_keys[0])
    v = all_values
    assert np.all((v["rtt_ms"] >= 0) & (v["rtt_ms"] <= 600)) and np.all(v["rtt_ms"] % 2 == 0)  # even steps of 1 ms
    assert np.all((v["slave.mass"] >= 0.01) & (v["slave.mass"] <= 0.03))
    np.testing.assert_array_equal(v["channel.backward.loss"], v["channel.forward.loss"])
    np.testing.assert_array_equal(v["wall.stiffness"], np.where(np.arange(96) % 2 == 0, 200.0, 500.0))
    assert set(v["compensator"]) == {"none", "accumulator", "gain"}
    assert np.all((v["K"] >= 1e-4) & (v["K"] <= 1.0))


def test_draws_without_x64_warn_nothing_and_stay_in_range():
    """Float32 users (JAX_ENABLE_X64=0) get float32 uniforms, not a truncation warning per sweep."""
    import warnings

    import jax

    sweep = _parse(_sweep_text())
    with jax.enable_x64(False), warnings.catch_warnings():
        warnings.simplefilter("error")
        values, _ = sampling.sample(sweep, np.arange(32))
    assert np.all((values["slave.mass"] >= 0.01) & (values["slave.mass"] <= 0.03))
    assert np.all((values["K"] >= 1e-4) & (values["K"] <= 1.0))


def test_category_codes_are_each_values_index_in_its_labels():
    from tdpa_jax.kinds.scenario import category_codes

    labels = ["none", "accumulator", "gain"]  # not sorted: codes follow the labels' order, not np.unique's
    values = np.random.default_rng(0).choice(labels[::-1], size=257)
    np.testing.assert_array_equal(category_codes(values, labels), [labels.index(v) for v in values])
    assert category_codes(np.array([], dtype=str), labels).shape == (0,)
    with pytest.raises(ValueError):
        category_codes(["none", "gains"], labels)


def test_sampled_parameters_are_the_values_the_rollout_used():
    sweep = _parse(_sweep_text())
    runner = ChunkRunner(sweep)
    params, values = runner.params(np.arange(96))
    dt = sweep.sim.dt
    # the table's RTT is exactly an even number of steps, split equally
    steps = values["rtt_ms"] / (2e3 * dt)
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-9)
    np.testing.assert_array_equal(params.forward.delay_steps, np.round(steps))
    np.testing.assert_array_equal(params.backward.delay_steps, np.round(steps))
    np.testing.assert_array_equal(params.forward.loss_good, values["channel.forward.loss"])
    np.testing.assert_array_equal(params.backward.loss_good, values["channel.backward.loss"])
    np.testing.assert_allclose(params.forward.jitter_steps * dt * 1e3, values["channel.forward.jitter_ms"], atol=1e-9)
    np.testing.assert_array_equal(params.slave.mass[:, 0], values["slave.mass"])
    np.testing.assert_array_equal(params.wall.stiffness, values["wall.stiffness"])
    gain = params.comp_gain[:, 0, 0]
    comp = values["compensator"]
    np.testing.assert_array_equal(gain[comp == "gain"], values["K"][comp == "gain"])
    assert np.all(gain[comp == "none"] == 0) and np.all(gain[comp == "accumulator"] == 1)


@pytest.mark.slow
def test_chunk_size_does_not_change_results():
    sweep = _parse(_sweep_text(scenarios=130, chunk=64))
    ids = np.arange(130)
    small = ChunkRunner(sweep, chunk_size=64)
    a = [small.run(ids[s:s + 64]) for s in range(0, 130, 64)]
    a = {k: np.concatenate([t[k] for t in a]) for k in a[0]}
    b = ChunkRunner(sweep, chunk_size=1000).run(ids)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert a["passive"].all()


def _dtypes(jaxpr) -> set[str]:
    """The dtype of every value a jaxpr computes, its nested jaxprs (scan bodies, inner jits) included."""
    from jax.extend import core as jcore

    found = {str(v.aval.dtype) for v in [*jaxpr.invars, *jaxpr.outvars] if hasattr(v.aval, "dtype")}
    for eqn in jaxpr.eqns:
        found |= {str(v.aval.dtype) for v in eqn.outvars if hasattr(v.aval, "dtype")}
        for value in eqn.params.values():
            for sub in value if isinstance(value, (list, tuple)) else [value]:
                if isinstance(sub, (jcore.ClosedJaxpr, jcore.Jaxpr)):
                    found |= _dtypes(getattr(sub, "jaxpr", sub))
    return found


@pytest.mark.parametrize("name", ["mc-1dof-stability", "mc-6dof-hug", "mc-sam-teleop", "mc-sam-wbc"])
def test_a_float32_sweep_program_computes_nothing_in_64_bits(name):
    """``sweep --precision float32`` keeps x64 on for the draws: the chunk program must still be float32
    throughout (it cast only the parameters, so the rollouts ran float64 on float32-rounded values; the MJX
    kinds' models and internals would promote any float32 parameter anyway). Traced, not compiled."""
    sweep = sampling.load_sweep(name, quick=True)
    sweep = sweep.model_copy(update={"scenarios": 2, "chunk_size": 2, "sim": sweep.sim.model_copy(update={"duration": 0.01})})
    found = _dtypes(ChunkRunner(sweep, precision="float32").jaxpr(np.arange(2)).jaxpr)
    assert "float32" in found and not found & {"float64", "int64", "uint64"}, found


@pytest.mark.parametrize("name", ["mc-1dof-stability", "mc-6dof-hug", "mc-sam-teleop", "mc-sam-wbc"])
def test_typical_parameters_have_the_chunks_shapes_and_types(name):
    """The first chunk's program is compiled from ``typical`` parameters while the real scenarios are
    drawn: for every built-in sweep they must have the real ones' tree, shapes and dtypes (else the runner
    compiles twice), and the typical values must lie inside the configured ranges (a valid case to build)."""
    sweep = sampling.load_sweep(name, quick=True)
    runner = ChunkRunner(sweep, chunk_size=4, precision="float32")
    ids = np.arange(4)
    (typical, typical_values), (real, real_values) = runner._placed(ids, typical=True), runner._placed(ids)
    assert jax.tree_util.tree_structure(typical) == jax.tree_util.tree_structure(real)
    assert [(x.shape, x.dtype) for x in jax.tree_util.tree_leaves(typical)] == \
        [(x.shape, x.dtype) for x in jax.tree_util.tree_leaves(real)]
    for key, dist in sweep.distributions().items():
        if isinstance(dist, sampling.Distribution) and dist.dist in ("uniform", "log_uniform", "normal"):
            # the median lies strictly inside (an edge value, as u = 0 gives, is -inf for an unbounded normal)
            assert np.all((typical_values[key] > dist.low) & (typical_values[key] < dist.high)), key
            assert not np.array_equal(typical_values[key], real_values[key]), key


@pytest.mark.slow
def test_a_float32_chunk_is_float32_and_keeps_the_float64_verdicts():
    """A float32 chunk as the runner collects it: float32 metrics (float64 before the fix), the same
    passivity verdicts as float64, and drift near it."""
    sweep = _parse(_sweep_text(scenarios=16, chunk=16, duration=0.5))
    ids = np.arange(16)
    r32 = ChunkRunner(sweep, precision="float32")
    _, _, (summary,) = pending = r32.submit(ids)  # one call
    floats = {str(x.dtype) for x in summary if np.issubdtype(x.dtype, np.floating)}
    assert floats == {"float32"}, floats
    t32, t64 = r32.collect(pending), ChunkRunner(sweep, precision="float64").run(ids)
    for verdict in ("passive", "stable"):
        np.testing.assert_array_equal(t32[verdict], t64[verdict], err_msg=verdict)
    assert t32["passive"].all()
    # the PCs' on/off switching amplifies rounding (up to ~15 % on single scenarios, as in test_studies)
    relative = np.abs(t32["drift_rms"] - t64["drift_rms"]) / t64["drift_rms"]
    assert np.median(relative) < 0.05 and relative.max() < 0.3


def test_a_chunk_run_in_several_calls_gives_the_one_calls_table():
    """A chunk split into calls (as a CPU's LAPACK-bound kinds run, ``CPU_LAPACK_CALL``), a last call padded: the
    table of one call, row for row; and the SAM kinds (LAPACK factorisations in their rollouts) declare a CPU call
    size, the others none (test_kinds holds it below the fan-out of their rollouts)."""
    from tdpa_jax.engines import sweep as sweep_engine
    from tdpa_jax.kinds import registry

    sweep = _parse(_sweep_text(scenarios=10, chunk=10, duration=0.2))
    ids = np.arange(10)
    whole, split = ChunkRunner(sweep), ChunkRunner(sweep, call_limit=4)
    assert (whole.call_size, whole.padded) == (10, 10) and (split.call_size, split.padded) == (4, 12)
    assert len(split.submit(ids)[2]) == 3
    one, three = whole.run(ids), split.run(ids)
    assert one.keys() == three.keys()
    for name in one:
        np.testing.assert_array_equal(three[name], one[name], err_msg=name)
    assert {name for name, kind in registry.KINDS.items() if kind.cpu_lapack_call} == {"sam-teleop", "sam-wbc"}
    assert not sweep_engine.fanning_lapack([SimpleNamespace(platform="gpu")])  # a card's chunk stays one call


def test_lapack_fanout_batch_follows_jaxlibs_flop_estimate():
    """The batch at which jaxlib 0.10 splits a LAPACK kernel over its pool: 200000 FLOP over its estimate a matrix
    (6x6 LU 216: 926, at which the SE(3) devices' two solves stalled from 1024 and not at 512; 13x13 Cholesky 732;
    a 13x13 triangular solve of 7 right-hand sides 1183), the largest kernel deciding; None without LAPACK."""
    import jax.numpy as jnp
    from tdpa_jax.engines.sweep import lapack_fanout_batch

    a6, b6, a13, b13 = jnp.eye(6), jnp.ones(6), jnp.eye(13), jnp.ones((13, 7))
    fanout = lambda f, *args: lapack_fanout_batch(jax.make_jaxpr(f)(*args).jaxpr)  # noqa: E731
    assert fanout(jnp.linalg.solve, a6, b6) == 926
    assert fanout(jax.lax.linalg.cholesky, a13) == 274
    solve13 = lambda a, b: jax.lax.linalg.triangular_solve(a, b, left_side=True, lower=True)  # noqa: E731
    assert fanout(solve13, a13, b13) == 170
    assert fanout(lambda a, b: jax.lax.linalg.triangular_solve(a, b.T, lower=True), a13, b13) == 170  # right side
    assert fanout(lambda a, b, c: (jnp.linalg.solve(a, b), jax.lax.linalg.cholesky(c)), a6, b6, a13) == 274
    assert fanout(lambda a: a @ a, a13) is None
    # a kernel's batch counts: traced for 4 scenarios, the per-scenario share is the unbatched one; 4 matrices a
    # scenario (a gradient's tangents) fan out from a quarter of the scenarios
    chol4 = jax.make_jaxpr(jax.vmap(jax.lax.linalg.cholesky))(jnp.stack([a13] * 4)).jaxpr
    assert (lapack_fanout_batch(chol4, traced_batch=4), lapack_fanout_batch(chol4)) == (274, 69)


def test_the_summary_gives_each_margin_the_tolerance_its_verdict_applied():
    """float32 tolerances differ per scenario (64 ulp of the energies it handled): the one beside the smallest
    margin must be that scenario's, and the largest the largest of all; NaN margins (a non-finite run) are
    skipped, and a kind without margins gets none of the three keys."""
    from tdpa_jax.engines.sweep import passivity_margin_summary

    rng = np.random.default_rng(3)
    margins = rng.normal(0.0, 1e-8, 40)
    margins[[5, 17]] = np.nan
    df = pd.DataFrame({"min_passivity_margin": margins, "passivity_tolerance": rng.uniform(1e-9, 1e-6, 40)})
    summary = passivity_margin_summary(df)
    worst = int(np.nanargmin(margins))
    assert summary == {"min_passivity_margin": margins[worst],
                       "passivity_tolerance_at_min_margin": df["passivity_tolerance"][worst],
                       "passivity_tolerance_max": float(np.max(df["passivity_tolerance"]))}
    assert passivity_margin_summary(pd.DataFrame({"drift_rms": [1.0]})) == {}


@pytest.fixture(scope="module")
def reference_run(tmp_path_factory):
    """An uninterrupted single-device CLI run of the sweep (the reference for identity tests)."""
    d = tmp_path_factory.mktemp("sweep")
    (d / "sweep.toml").write_text(_sweep_text(scenarios=192, chunk=32, duration=2.0))
    res = run_cli("sweep", "sweep.toml", "--out", "ref", "--no-progress", cwd=d)
    assert res.returncode == 0, res.stderr
    return d, pd.read_parquet(d / "ref" / "results.parquet")


@pytest.mark.slow
def test_reference_outputs(reference_run):
    d, df = reference_run
    assert len(df) == 192 and list(df["scenario"]) == list(range(192))
    summary = json.loads((d / "ref" / "summary.json").read_text())
    assert summary["fraction_passive"] == 1.0 and len(summary["worst"]["drift_rms"]) == 5
    by_id = df.set_index("scenario")
    for col, ascending in get_kind("teleop").sweep.report.worst:  # the 5 extreme values, each its scenario's
        rows = summary["worst"][col]
        assert [r[col] for r in rows] == sorted(df[col].dropna(), reverse=not ascending)[:5]
        assert [by_id[col][r["scenario"]] for r in rows] == [r[col] for r in rows]
    worst_margin = df["min_passivity_margin"].idxmin()  # the tolerance beside the margin is that scenario's
    assert summary["min_passivity_margin"] == df["min_passivity_margin"][worst_margin]
    assert summary["passivity_tolerance_at_min_margin"] == df["passivity_tolerance"][worst_margin]
    assert summary["passivity_tolerance_max"] == df["passivity_tolerance"].max() >= summary["passivity_tolerance_at_min_margin"]
    manifest = json.loads((d / "ref" / "manifest.json").read_text())
    assert {"config_hash", "versions", "git_commit", "devices"} <= set(manifest)
    for png in ("drift_force_map.png", "passivity_margin_hist.png"):
        assert (d / "ref" / png).stat().st_size > 5000
    from tdpa_jax.engines.replot import replot

    redrawn = replot(d / "ref", "png", d / "redrawn")  # from results.parquet and the manifest alone
    assert {p.name: p.read_bytes() for p in redrawn} == {p.name: (d / "ref" / p.name).read_bytes() for p in redrawn}
    assert {p.name for p in redrawn} == {"drift_force_map.png", "passivity_margin_hist.png"}


@pytest.mark.slow
def test_four_devices_give_identical_results_and_no_figures_when_asked(reference_run):
    d, ref = reference_run
    res = run_cli("sweep", "sweep.toml", "--out", "dev4", "--no-progress", "--no-figures", cwd=d,
               env_extra={"XLA_FLAGS": "--xla_force_host_platform_device_count=4"})
    assert res.returncode == 0, res.stderr
    manifest = json.loads((d / "dev4" / "manifest.json").read_text())
    assert len(manifest["devices"]) == 4
    pd.testing.assert_frame_equal(pd.read_parquet(d / "dev4" / "results.parquet"), ref)
    # --no-figures: the tables and summary as with figures, no map; plot draws the reference's maps from them
    assert not list((d / "dev4").glob("*.png")) and (d / "dev4" / "summary.json").exists()
    from tdpa_jax.engines.replot import replot

    assert {p.name: p.read_bytes() for p in replot(d / "dev4", "png", d / "dev4_maps")} == {
        p.name: p.read_bytes() for p in (d / "ref").glob("*.png")}


@pytest.mark.slow
def test_sigkill_mid_chunk_then_resume_is_identical(reference_run):
    d, ref = reference_run
    proc = run_cli("sweep", "sweep.toml", "--out", "killed", "--no-progress", cwd=d, popen=True)
    chunks = d / "killed" / "chunks"
    deadline = time.time() + 600
    while time.time() < deadline and len(list(chunks.glob("chunk-*.parquet"))) < 2 and proc.poll() is None:
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done = len(list(chunks.glob("chunk-*.parquet")))
    assert 1 <= done < 6, f"kill landed outside the run ({done} chunks)"
    assert not (d / "killed" / "results.parquet").exists()
    res = run_cli("sweep", "sweep.toml", "--out", "killed", "--no-progress", cwd=d)
    assert res.returncode == 0, res.stderr
    pd.testing.assert_frame_equal(pd.read_parquet(d / "killed" / "results.parquet"), ref)
    # the resumed run read its program back from the trace cache (io.trace_cache), the same numbers
    assert json.loads((d / "killed" / "summary.json").read_text())["timing"]["trace_cache"] == "hit"
    # a changed config refuses to resume into the same directory, before compiling
    (d / "changed.toml").write_text(_sweep_text(scenarios=192, chunk=32, duration=2.0).replace("seed = 3", "seed = 4"))
    res = run_cli("sweep", "changed.toml", "--out", "killed", "--no-progress", cwd=d)
    assert res.returncode == 2 and "another configuration" in res.stderr


@pytest.mark.slow
def test_check_passes_on_baseline_and_fails_on_planted_regression(tmp_path):
    (tmp_path / "c.toml").write_text(_sweep_text(scenarios=12, chunk=12, duration=0.5))
    res = run_cli("check", "c.toml", "--baseline", "base.json", "--update-baseline", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    res = run_cli("check", "c.toml", "--baseline", "base.json", cwd=tmp_path)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "drift_rms" in res.stdout and "REGRESSION" not in res.stdout
    base = json.loads((tmp_path / "base.json").read_text())
    base["metrics"]["peak_slave_force"][5] *= 0.9  # the code "now" has 11 % higher peak force
    (tmp_path / "planted.json").write_text(json.dumps(base))
    res = run_cli("check", "c.toml", "--baseline", "planted.json", cwd=tmp_path)
    assert res.returncode == 1
    line = [l for l in res.stdout.splitlines() if l.startswith("peak_slave_force")][0]
    assert "REGRESSION" in line and " 5 " in line
    del base["metrics"]["drift_rms"]
    (tmp_path / "missing.json").write_text(json.dumps(base))
    res = run_cli("check", "c.toml", "--baseline", "missing.json", cwd=tmp_path)
    assert res.returncode == 2 and "missing metric 'drift_rms'" in res.stderr


@pytest.mark.parametrize(
    "edit,needle",
    [
        (("seed = 3", "seed = 3\ncolour = 1"), "colour"),
        (('rtt_ms = { dist = "uniform", low = 0.0, high = 600.0 }', 'rtt_ms = { dist = "uniform", low = 600.0, high = 0.0 }'), "must not exceed high"),
        (("std = 0.005", "std = -0.005"), "std"),
        (("high = 0.3 }", "high = nan }"), "NaN"),
        (("high = 0.3 }", "high = inf }"), "NaN and infinite"),
        (("grid = [200.0, 500.0]", "grid = []"), "at least one point"),
        (("chunk_size = 32", "chunk_size = 0"), "chunk_size"),
        (("high = 0.3 }", "high = 1.5 }"), "channel.forward.loss"),
        (('rtt_ms = { dist = "uniform", low = 0.0, high = 600.0 }', 'rtt_ms = { dist = "uniform", low = 0.0, high = 900.0 }'), "max_delay_ms"),
        (("high = 1.0 }", "high = 2.0 }"), "(0, 2)"),
        (('"slave.mass"', '"slave.weight"'), "unknown parameter 'slave.weight'"),
        (('axes = ["rtt_ms", "compensator"]', 'axes = ["rtt_ms", "x0"]'), "axes"),
    ],
)
def test_bad_sweep_configs_name_the_key(edit, needle):
    text = _sweep_text().replace(*edit)
    assert text != _sweep_text()
    with pytest.raises(config.StudyError) as err:
        _parse(text)
    assert needle in str(err.value)


def test_out_dir_that_is_a_file_is_rejected(tmp_path):
    (tmp_path / "s.toml").write_text(_sweep_text())
    (tmp_path / "afile").write_text("keep me")
    res = run_cli("sweep", "s.toml", "--out", "afile", cwd=tmp_path)
    assert res.returncode == 2 and "not a directory" in res.stderr
    assert (tmp_path / "afile").read_text() == "keep me"


def test_sweeping_k_with_a_fixed_non_gain_compensator_is_rejected():
    text = (_sweep_text().replace('compensator = { dist = "choice", values = ["none", "accumulator", "gain"] }', "")
            .replace('axes = ["rtt_ms", "compensator"]', 'axes = ["rtt_ms", "K"]'))
    with pytest.raises(config.StudyError, match="ignores K"):
        _parse(text)
    assert _parse(text.replace('[params]', '[defaults]\ncompensator = "gain"\n[params]')).scenarios == 96


@pytest.mark.parametrize("process_index", [0, 1])
def test_only_process_0_prepares_a_shared_output_directory(tmp_path, monkeypatch, process_index):
    """In a two-process sweep each process holds only its own lock, so a temp file in the directory may be the
    other process's write in flight: process 0 alone removes stale temp files, before a barrier that every
    process passes before writing (the race was seen as a flaky two-process test: a deleted manifest temp)."""
    import jax
    from jax.experimental import multihost_utils

    from tdpa_jax.engines import sweep as sweep_engine

    spec = _parse(_sweep_text())
    out = tmp_path / "out"
    sweep_engine.prepare_out_dir(spec, out)  # the manifest, as process 0 wrote it
    in_flight = out / ".results.parquet.x1y2.tmp"
    in_flight.write_bytes(b"")
    barriers = []
    monkeypatch.setattr(jax, "process_count", lambda: 2)
    monkeypatch.setattr(jax, "process_index", lambda: process_index)
    monkeypatch.setattr(multihost_utils, "sync_global_devices", barriers.append)
    sweep_engine._prepare_shared_out_dir(spec, out, None)
    assert len(barriers) == 1
    assert in_flight.exists() == (process_index == 1)

"""The on-disk cache of lowered programs (``io.trace_cache``, issue 22 item 4): a hit gives the program a
fresh trace would, and anything the program is a function of changes the key."""
from __future__ import annotations

import json
import shutil
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tdpa_jax.io import trace_cache


class Out(NamedTuple):
    total: jax.Array
    parts: dict


def make_fn(scale: float):
    @jax.jit
    def fn(p):
        return Out(jnp.sum(p["x"]) * p["k"] * scale, {"y": jnp.sin(p["x"]) * p["k"], "n": None})

    return fn


ARGS = {"x": np.linspace(0.0, 1.0, 5), "k": np.float64(3.0)}


def entries(folder):
    return sorted(p.name for p in folder.glob("*.jaxexport"))


def test_a_hit_returns_what_a_fresh_trace_computes(tmp_path):
    fn = make_fn(2.0)
    first, status1 = trace_cache.compiled(fn, ARGS, {"scale": 2.0}, tmp_path)
    # the second call must not trace: a function that fails when traced proves it
    def untraceable(p):
        raise AssertionError("traced although the entry was cached")

    second, status2 = trace_cache.compiled(jax.jit(untraceable), ARGS, {"scale": 2.0}, tmp_path)
    assert (status1, status2) == ("miss", "hit")
    expected = fn(ARGS)
    for got in (first(ARGS), second(ARGS)):
        assert isinstance(got, Out) and got.parts["n"] is None
        np.testing.assert_array_equal(got.total, expected.total)
        np.testing.assert_array_equal(got.parts["y"], expected.parts["y"])
    other = {"x": ARGS["x"] + 1.0, "k": np.float64(-1.0)}  # new values, same program
    np.testing.assert_array_equal(second(other).parts["y"], fn(other).parts["y"])


@pytest.mark.parametrize("change", ["identity", "shape", "dtype", "tree"])
def test_what_the_program_depends_on_changes_the_key(tmp_path, change):
    trace_cache.compiled(make_fn(2.0), ARGS, {"scale": 2.0}, tmp_path)
    identity, args, fn = {"scale": 2.0}, dict(ARGS), make_fn(2.0)
    if change == "identity":
        identity, fn = {"scale": 5.0}, make_fn(5.0)
    elif change == "shape":
        args["x"] = np.linspace(0.0, 1.0, 6)
    elif change == "dtype":
        args["x"] = args["x"].astype(np.float32)
    else:  # the same leaves in another structure (None is an empty subtree)
        args["unused"] = None
    call, status = trace_cache.compiled(fn, args, identity, tmp_path)
    assert status == "miss" and len(entries(tmp_path)) == 2
    np.testing.assert_array_equal(call(args).total, fn(args).total)


def test_a_damaged_or_foreign_entry_is_a_miss_and_is_rewritten(tmp_path):
    fn2, fn5 = make_fn(2.0), make_fn(5.0)
    trace_cache.compiled(fn2, ARGS, {"scale": 2.0}, tmp_path)
    (name2,) = entries(tmp_path)
    trace_cache.compiled(fn5, ARGS, {"scale": 5.0}, tmp_path)
    (name5,) = set(entries(tmp_path)) - {name2}
    for damage in ("truncate", "foreign"):
        if damage == "truncate":
            path = tmp_path / name2
            path.write_bytes(path.read_bytes()[:100])
        else:  # another key's program under this key's name (a copied file, a digest collision)
            shutil.copy(tmp_path / name5, tmp_path / name2)
        call, status = trace_cache.compiled(fn2, ARGS, {"scale": 2.0}, tmp_path)
        assert status == "miss"
        np.testing.assert_array_equal(call(ARGS).total, fn2(ARGS).total)
        assert trace_cache.compiled(fn2, ARGS, {"scale": 2.0}, tmp_path)[1] == "hit"


def test_the_key_sees_this_packages_code_and_jaxs_trace_settings(monkeypatch):
    key = trace_cache.key_text({"scale": 2.0}, ARGS)
    with jax.default_matmul_precision("highest"):  # a trace-time setting: the same arrays, another program
        assert trace_cache.key_text({"scale": 2.0}, ARGS) != key
    monkeypatch.setattr(trace_cache, "package_digest", lambda: "an edited package")
    assert trace_cache.key_text({"scale": 2.0}, ARGS) != key


def test_the_package_digest_sees_any_file_and_the_model_digest_any_parameter(tmp_path, monkeypatch):
    package = tmp_path / "pkg"
    (package / "sub").mkdir(parents=True)
    (package / "sub" / "a.py").write_text("x = 1\n")
    (package / "m.xml").write_text("<mujoco/>\n")
    monkeypatch.setattr(trace_cache, "PACKAGE", package)
    before = trace_cache.package_digest()
    (package / "m.xml").write_text("<mujoco model='b'/>\n")
    assert trace_cache.package_digest() != before
    (package / "m.xml").write_text("<mujoco/>\n")
    assert trace_cache.package_digest() == before
    (package / "__pycache__").mkdir()
    (package / "__pycache__" / "a.pyc").write_bytes(b"compiled")  # bytecode is not the program's source
    assert trace_cache.package_digest() == before

    import mujoco

    xml = "<mujoco><worldbody><body><joint type='hinge'/><geom size='0.1' mass='{m}'/></body></worldbody></mujoco>"
    one, again, heavier = (trace_cache.model_digest(mujoco.MjModel.from_xml_string(xml.format(m=m))) for m in (1, 1, 1.5))
    assert one == again != heavier


@pytest.mark.slow
def test_a_study_rerun_reads_its_program_back_and_cache_clear_empties_it(tmp_path):
    """End to end through the CLI (in subprocesses: a persistent cache switched on stays on for the rest of
    a process): the second run is a hit with the first run's numbers; ``cache --clear`` deletes only what
    the cache wrote."""
    from conftest import run_cli

    cache = tmp_path / "cache"
    runs = []
    for out in ("first", "second"):
        proc = run_cli("run", "ch3-1dof-wall", "--duration", "0.5", "--no-figures", "--out", tmp_path / out,
                       "--compilation-cache", cache, cwd=tmp_path)
        assert proc.returncode == 0, proc.stderr
        runs.append(json.loads((tmp_path / out / "summary.json").read_text()))
    assert [r["timing"]["trace_cache"] for r in runs] == ["miss", "hit"]
    assert runs[0]["cases"] == runs[1]["cases"]
    # a static setting of the loop (its config, not its arguments) is another program
    other = run_cli("run", "ch3-1dof-wall", "--duration", "0.5", "--no-figures", "--out", tmp_path / "other",
                    "--set", "sim.record_every=20", "--compilation-cache", cache, cwd=tmp_path)
    assert other.returncode == 0, other.stderr
    assert json.loads((tmp_path / "other" / "summary.json").read_text())["timing"]["trace_cache"] == "miss"
    listing = run_cli("cache", "--compilation-cache", cache, cwd=tmp_path)
    assert listing.returncode == 0 and "traced programs: 2 " in listing.stdout + listing.stderr
    (cache / "notes.txt").write_text("mine")
    assert run_cli("cache", "--clear", "--compilation-cache", cache, cwd=tmp_path).returncode == 0
    assert sorted(p.name for p in cache.rglob("*") if p.is_file()) == ["notes.txt"]


def test_a_sam_studys_program_key_names_its_models(tmp_path):
    """The SAM slave closes over its MuJoCo models: an edited MJCF must give another key (no compilation)."""
    from tdpa_jax import kinds
    from tdpa_jax.kinds import sam_teleop_study
    from tdpa_jax.slaves.sam import plant

    heavier = tmp_path / "sam-heavier.xml"
    heavier.write_text(plant.DEFAULT_MODEL.read_text().replace('mass="40"', 'mass="41"', 1))
    study = kinds.resolve_study("ch5-sam-teleop")
    study = study.model_copy(update={"cases": study.cases[:1]})
    edited = study.model_copy(update={"sim": study.sim.model_copy(update={"model": str(heavier)})})
    nominal, other = (sam_teleop_study.build_with_slave(s).slave_identity for s in (study, edited))
    assert nominal["controller"] != other["controller"] and nominal == sam_teleop_study.build_with_slave(study).slave_identity


def test_a_program_that_cannot_be_exported_is_compiled_as_usual(tmp_path):
    """A host callback has no serialized form: the program still runs, the status says why; a trace
    error is raised as without the cache."""
    @jax.jit
    def with_callback(p):
        return jax.pure_callback(lambda x: np.asarray(x) * 2.0, jax.ShapeDtypeStruct(p["x"].shape, p["x"].dtype), p["x"])

    call, status = trace_cache.compiled(with_callback, ARGS, {}, tmp_path)
    assert status.startswith("off (") and entries(tmp_path) == []
    np.testing.assert_array_equal(call(ARGS), 2.0 * ARGS["x"])

    @jax.jit
    def broken(p):
        return p["x"] @ np.ones(3)  # (5,) @ (3,): a shape error while tracing

    with pytest.raises(TypeError, match="dot_general"):
        trace_cache.compiled(broken, ARGS, {}, tmp_path)

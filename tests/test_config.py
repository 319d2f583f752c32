"""Bad input is rejected before compilation with a message naming the field and the allowed range;
a failed run leaves the output directory untouched. The CLI runs a study end to end."""
import json
from pathlib import Path

import numpy as np
import pytest
from conftest import run_cli

from tdpa_jax.io import config
from tdpa_jax import kinds

BASE = """
name = "tiny"
[sim]
dt = 0.001
duration = 0.2
record_every = 10
max_delay_ms = 100
[defaults]
rtt_ms = 40
compensator = "gain"
K = 0.0025
wall = { position = 0.1, stiffness = 100.0 }
operator = { amplitude = 0.3, frequency = 1.0 }
"""


def _parse(text):
    import tomllib

    return config.parse_study(tomllib.loads(text))


@pytest.mark.parametrize(
    "extra,needle",
    [
        ('[[cases]]\nname = "x"\nwall.bogus = 1\n', "wall.bogus"),
        ('[[cases]]\nname = "x"\nrtt_ms = -5\n', "rtt_ms"),
        ('[[cases]]\nname = "x"\nrtt_ms = nan\n', "rtt_ms"),
        ('[[cases]]\nname = "x"\nchannel.forward.delay_ms = 500\n', "max_delay_ms"),
        ('[[cases]]\nname = "x"\nchannel.forward.loss = 1.5\n', "channel.forward.loss"),
        ('[[cases]]\nname = "x"\nchannel.backward.jitter_ms = inf\n', "jitter_ms"),
        ('[[cases]]\nname = "x"\nK = 2.0\n', "(0, 2)"),
        ('[[cases]]\nname = "x"\nK = 0.0\n', "(0, 2)"),
        ('[[cases]]\nname = "x"\nwall.stiffness = -1.0\n', "wall.stiffness"),
        ('[[cases]]\nname = "x"\nchannel.forward.loss_model = "perfect"\n', "loss_model"),
    ],
)
def test_bad_case_fields_are_named(extra, needle):
    with pytest.raises(config.StudyError) as err:
        _parse(BASE + extra)
    assert needle in str(err.value)


def test_bad_sim_and_top_level():
    with pytest.raises(config.StudyError, match="dt"):
        _parse(BASE.replace("dt = 0.001", "dt = 0.0"))
    with pytest.raises(config.StudyError, match="greater than 0"):
        _parse(BASE.replace("dt = 0.001", "dt = -1.0"))
    with pytest.raises(config.StudyError, match="name"):
        _parse(BASE.replace('name = "tiny"', ""))
    with pytest.raises(config.StudyError, match="unknown top-level"):
        _parse("colour = 1\n" + BASE)
    with pytest.raises(config.StudyError, match="grid.rtt_ms"):
        _parse(BASE + "[grid]\nrtt_ms = []\n")
    with pytest.raises(config.StudyError, match="eigenvalues"):
        _parse(BASE.replace("duration = 0.2", "duration = 0.2\ndof = 3").replace("K = 0.0025", "K = [0.5, 2.5, 0.5]")
               .replace("wall = { position = 0.1, stiffness = 100.0 }", "").replace("operator = { amplitude = 0.3, frequency = 1.0 }", ""))
    with pytest.raises(config.StudyError, match="k_R"):
        config.rotational_gain(2.5)
    with pytest.raises(config.StudyError, match="unknown study"):
        kinds.resolve_study("no-such-study")


def test_valid_grid_expands():
    study = _parse(BASE + '[grid]\nrtt_ms = [0, 100]\ncompensator = ["none", "gain"]\n')
    assert [c.name for c in study.cases] == ["rtt0-none", "rtt0-gain", "rtt100-none", "rtt100-gain"]


@pytest.mark.slow
def test_cli_runs_and_failed_run_keeps_outputs(tmp_path: Path):
    study = tmp_path / "tiny.toml"
    study.write_text(BASE + '[grid]\ncompensator = ["none", "gain"]\n')
    out = tmp_path / "out"
    res = run_cli("run", str(study), "--out", str(out), cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert [c["name"] for c in summary["cases"]] == ["none", "gain"]
    assert all(c["passive"] for c in summary["cases"])
    assert (out / "metrics.csv").exists() and (out / "case-gain.png").stat().st_size > 1000
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    bad = tmp_path / "bad.toml"
    bad.write_text(BASE.replace("K = 0.0025", "K = 3.0"))
    res = run_cli("run", str(bad), "--out", str(out), cwd=tmp_path)
    assert res.returncode == 2 and "(0, 2)" in res.stderr and "Traceback" not in res.stderr
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    res = run_cli("studies", cwd=tmp_path)
    assert "ch3-1dof-wall" in res.stdout and "ch3-3dof" in res.stdout


def test_set_overrides_are_toml_keys_and_values_validated_like_the_file(tmp_path: Path):
    from tdpa_jax.engines import sampling, tune

    over = config.parse_overrides(['sim.duration=0.5', 'defaults.slave_pd.damping=0.1', 'defaults.operator.phase=0.25',
                                   'params."channel.forward.loss"={dist="uniform", low=0.0, high=0.1}'])
    assert over["params"]["channel.forward.loss"] == {"dist": "uniform", "low": 0.0, "high": 0.1}
    study = kinds.resolve_study("ch3-1dof-wall", {k: v for k, v in over.items() if k != "params"})
    assert study.sim.duration == 0.5 and all(c.slave_pd.damping == 0.1 for c in study.cases)  # beside the file's keys
    assert all(c.operator.phase == 0.25 for c in study.cases)
    base = sampling.load_sweep("mc-1dof-stability")
    swept = sampling.load_sweep("mc-1dof-stability", overrides=config.parse_overrides(["scenarios=8", "sim.duration=1"]))
    assert (swept.scenarios, swept.sim.duration) == (8, 1.0) and swept.config_hash() != base.config_hash()
    quick = sampling.load_sweep("mc-1dof-stability", quick=True)  # the file's [quick] table: 128 x 2 s
    assert (quick.scenarios, quick.sim.duration) == (128, 2.0)
    small = sampling.load_sweep("mc-1dof-stability", quick=True, overrides=config.parse_overrides(["scenarios=8"]))
    assert (small.scenarios, small.sim.duration) == (8, 2.0)  # an explicit --set wins over [quick]
    assert tune.load_tune("tune-1dof-wall", overrides=config.parse_overrides(["optimizer.steps=3"]))[0].optimizer.steps == 3
    for bad, needle in (("sim.duration", "needs KEY=VALUE"), ("a b=1", "not a TOML key")):
        with pytest.raises(config.StudyError, match=needle):
            config.parse_overrides([bad])
    res = run_cli("run", "ch3-1dof-wall", "--set", "sim.duration=-1", "--out", "o", cwd=tmp_path)
    assert res.returncode == 2 and "field 'duration'" in res.stderr and not (tmp_path / "o").exists()
    res = run_cli("sweep", "mc-1dof-stability", "--set", "defaults.rtt_ms=5000", "--out", "o", cwd=tmp_path)
    assert res.returncode == 2 and "max_delay_ms" in res.stderr and not (tmp_path / "o").exists()


@pytest.mark.slow
def test_a_run_records_its_provenance_and_never_mixes_with_another_runs_files(tmp_path: Path):
    import tdpa_jax

    quiet = lambda _: None  # noqa: E731
    study = tdpa_jax.resolve_study("ch3-1dof-wall", config.parse_overrides(["sim.duration=0.1"]))
    out = tmp_path / "out"
    tdpa_jax.run_study(study, out, figures=True, progress=quiet)
    record = json.loads((out / "run.json").read_text())
    assert record["config"] == study.model_dump(mode="json") and record["precision"] in ("float64", "float32")
    assert set(record["files"]) == {p.name for p in out.iterdir()} and "overview.png" in record["files"]
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    res = run_cli("run", "ch3-3dof", "--out", out, cwd=tmp_path)  # another study: refused, nothing touched
    assert res.returncode == 2 and "holds the results of study 'ch3-1dof-wall'" in res.stderr
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    tdpa_jax.run_study(study, out, figures=False, progress=quiet)  # the same study again: its old figures go
    assert {p.name for p in out.iterdir()} == {"summary.json", "metrics.csv", "run.json", "trajectories.npz"}


def _readme_study(tmp_path: Path) -> Path:
    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    block = text.split("## A study file", 1)[1].split("```toml\n", 1)[1].split("```", 1)[0]
    (tmp_path / "my-study.toml").write_text(block)
    return tmp_path / "my-study.toml"


def test_the_readme_study_runs_with_nonzero_metrics_and_an_idle_operator_is_warned_about(tmp_path: Path):
    import tdpa_jax

    study = tdpa_jax.resolve_study(str(_readme_study(tmp_path)), config.parse_overrides(["sim.duration=2"]))
    assert len(study.cases) == 9 and all(c.name.startswith("soft-wall") for c in study.cases)
    said = []
    result = tdpa_jax.run_study(study, None, progress=said.append)
    assert not any("warning" in line for line in said), said
    for row in result["cases"]:
        assert row["peak_slave_force"] > 0 and row["tracking_rms"] > 0 and row["passive"], row["name"]
    idle = tdpa_jax.resolve_study(str(_readme_study(tmp_path)), config.parse_overrides(
        ["defaults.operator.amplitude=0", "defaults.operator.offset=0", "sim.duration=0.1"]))
    said = []
    tdpa_jax.run_study(idle, None, progress=said.append)
    assert any(line.startswith("warning: the operator does not move in 9 case(s)") for line in said), said


def test_a_study_inherits_from_its_base(tmp_path: Path):
    (tmp_path / "a.toml").write_text('name = "a"\nbase = "ch3-1dof-wall"\n[sim]\nduration = 0.3\n'
                                     '[defaults.slave_pd]\ndamping = 0.1\n')
    (tmp_path / "b.toml").write_text('name = "b"\nbase = "a.toml"\n[grid]\nrtt_ms = [100]\n')
    wall = kinds.resolve_study("ch3-1dof-wall")
    b = kinds.resolve_study(str(tmp_path / "b.toml"))
    assert b.name == "b" and b.sim.duration == 0.3 and len(b.cases) == 3  # the base's compensator grid stays
    assert all(c.slave_pd.damping == 0.1 and c.slave_pd.stiffness == wall.cases[0].slave_pd.stiffness for c in b.cases)
    (tmp_path / "loop.toml").write_text('name = "loop"\nbase = "loop.toml"\n')
    (tmp_path / "missing.toml").write_text('name = "m"\nbase = "ch3-1dof-wal"\n')
    for name, needle in (("loop", "inherits from itself"), ("missing", "neither a built-in study nor a file")):
        with pytest.raises(config.StudyError, match=needle):
            kinds.resolve_study(str(tmp_path / f"{name}.toml"))


@pytest.mark.slow  # over 10 s on the 2-core CPU: the full tier
def test_the_config_reference_in_docs_is_current():
    """docs/config/*.md are generated from the validation models (python3 -m tdpa_jax.engines.reference docs/config)."""
    from tdpa_jax.engines import reference

    folder = Path(__file__).resolve().parents[1] / "docs" / "config"
    pages = reference.pages()
    assert {p.name for p in folder.glob("*.md")} == set(pages)
    for name, text in pages.items():
        assert (folder / name).read_text() == text, f"docs/config/{name} is stale: rerun the generator"
    rows = "\n".join(pages.values())
    for key in ("`rtt_ms`", "`channel.forward.loss`", "`slave.mass_scale`", "`K_Pb`", "`scenarios`", "`optimizer.steps`"):
        assert key in rows, key


@pytest.mark.slow  # over 10 s on the 2-core CPU: the full tier
def test_quiet_keeps_only_warnings_and_verbose_adds_detail(tmp_path: Path):
    (tmp_path / "idle.toml").write_text('name = "idle"\n[sim]\nduration = 0.05\n[[cases]]\nname = "a"\n')
    quiet = run_cli("run", "idle.toml", "--out", "q", "--no-figures", "-q", cwd=tmp_path)
    assert quiet.returncode == 0 and quiet.stdout.splitlines() == [
        line for line in quiet.stdout.splitlines() if line.startswith("warning: the operator does not move")] != []
    normal = run_cli("run", "idle.toml", "--out", "n", "--no-figures", cwd=tmp_path)
    assert "study idle: 1 cases" in normal.stdout and "compiling" in normal.stdout
    verbose = run_cli("run", "idle.toml", "--out", "v", "--no-figures", "-v", cwd=tmp_path)
    assert "Compiling" in verbose.stdout + verbose.stderr and len(verbose.stdout + verbose.stderr) > len(normal.stdout)


def test_plot_redraws_a_runs_figures_from_its_files_alone(tmp_path: Path):
    import tdpa_jax
    from tdpa_jax.engines.replot import replot

    study = tdpa_jax.resolve_study("ch3-3dof", config.parse_overrides(["sim.duration=0.3"]))
    result = tdpa_jax.run_study(study, tmp_path / "run", progress=lambda _: None)
    pngs = {p.name: p.read_bytes() for p in (tmp_path / "run").glob("*.png")}
    with np.load(tmp_path / "run" / "trajectories.npz") as traj:  # the figures' traces keep the metrics' peaks
        peaks = np.maximum(np.abs(traj["force_slave_min"]), np.abs(traj["force_slave_max"])).max(axis=(1, 2))
    np.testing.assert_array_equal(peaks, [case["peak_slave_force"] for case in result["cases"]])
    redrawn = replot(tmp_path / "run", "png", tmp_path / "redrawn")
    assert {p.name: p.read_bytes() for p in redrawn} == pngs and pngs
    assert {p.stem for p in replot(tmp_path / "run", "pdf", tmp_path / "pdf")} == {n[:-4] for n in pngs}
    for folder, fmt, needle in (("run", "jpg", "allowed png, pdf, svg"), ("nowhere", "png", "not a directory"),
                                (".", "png", "neither a study run")):
        with pytest.raises(config.StudyError, match=needle):
            replot(tmp_path / folder, fmt)
    res = run_cli("plot", "run", "--format", "svg", "--out", "svg", cwd=tmp_path)  # the command itself
    assert res.returncode == 0 and {p.stem for p in (tmp_path / "svg").glob("*.svg")} == {n[:-4] for n in pngs}
    assert run_cli("plot", "nowhere", cwd=tmp_path).returncode == 2

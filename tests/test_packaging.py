"""The package as a user installs it: a built wheel carries its models, built-in configs, licence and
type marker, and runs from its own files (not from this source tree)."""
import shutil
import subprocess
import sys
import zipfile
from importlib.metadata import version
from pathlib import Path

import pytest
from conftest import run_cli

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """A wheel built from a copy of the sources (a build/ folder of an earlier build cannot leak into it)."""
    src, out = tmp_path_factory.mktemp("src"), tmp_path_factory.mktemp("wheel")
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy(ROOT / name, src / name)
    shutil.copytree(ROOT / "tdpa_jax", src / "tdpa_jax", ignore=shutil.ignore_patterns("__pycache__"))
    res = subprocess.run([sys.executable, "-m", "pip", "wheel", str(src), "--no-deps", "-q", "-w", str(out)],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    (path,) = out.glob("tdpa_jax-*.whl")
    return path


def test_the_wheel_holds_the_model_the_configs_the_licence_and_the_type_marker(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    assert "tdpa_jax/slaves/sam/models/sam.xml" in names and "tdpa_jax/py.typed" in names
    builtin = sorted(p.relative_to(ROOT).as_posix() for p in (ROOT / "tdpa_jax" / "studies").rglob("*.toml"))
    assert builtin and set(builtin) <= names
    meta = next(n for n in names if n.endswith(".dist-info/METADATA"))
    metadata = zipfile.ZipFile(wheel).read(meta).decode()
    assert "License-Expression: Apache-2.0" in metadata and f"Version: {version('tdpa_jax')}" in metadata
    assert any(n.endswith(".dist-info/licenses/LICENSE") for n in names)


def test_an_installed_wheel_loads_the_sam_model_and_every_builtin_from_its_own_files(wheel, tmp_path):
    site = tmp_path / "site"
    res = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(site), str(wheel)],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    script = """
import tdpa_jax, sys
from pathlib import Path
from tdpa_jax import kinds
from tdpa_jax.engines import sampling, tune
from tdpa_jax.slaves.sam import plant
site = Path(sys.argv[1]).resolve()
assert Path(tdpa_jax.__file__).resolve().is_relative_to(site), tdpa_jax.__file__
assert plant.DEFAULT_MODEL.resolve().is_relative_to(site) and plant.load_model().nv == 13
for name in kinds.builtin_studies():
    kinds.resolve_study(name)
for name in sampling.builtin_sweeps():
    sampling.load_sweep(name)
for name in tune.builtin_tunes():
    tune.load_tune(name)
print(tdpa_jax.__version__)
"""
    # PYTHONPATH precedes the editable install of this checkout, so the wheel's files are the ones imported
    res = subprocess.run([sys.executable, "-c", script, str(site)], capture_output=True, text=True, timeout=600,
                         cwd=tmp_path, env={"PYTHONPATH": str(site), "PATH": "/usr/bin:/bin", "JAX_PLATFORMS": "cpu"})
    assert res.returncode == 0, res.stderr
    assert res.stdout.split()[-1] == version("tdpa_jax")


def test_version_option_prints_the_installed_version(tmp_path):
    res = run_cli("--version", cwd=tmp_path)
    assert res.returncode == 0 and res.stdout.strip() == f"tdpa-jax {version('tdpa_jax')}"


def test_figures_leave_the_users_matplotlib_backend_and_pyplot_alone(tmp_path):
    """A notebook's inline backend keeps working after the library draws (it never calls matplotlib.use)."""
    script = """
import sys, matplotlib
matplotlib.use("svg")  # the user's choice
from tdpa_jax.io import plots
rows = [{"iteration": 0, "loss": 1.0, "K": 0.1}, {"iteration": 1, "loss": 0.5, "K": 0.2}]
assert plots.encode(plots.tuning_figure(rows, ["K"]))[:8] == b"\\x89PNG\\r\\n\\x1a\\n"
assert matplotlib.get_backend() == "svg" and "matplotlib.pyplot" not in sys.modules
"""
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert res.returncode == 0, res.stderr


def test_show_prints_every_builtin_as_a_toml_that_loads_to_the_same_config(tmp_path, capsys):
    from tdpa_jax import cli, kinds
    from tdpa_jax.engines import sampling, sensitivity, tune

    loaders = [(kinds.builtin_studies(), kinds.resolve_study), (sampling.builtin_sweeps(), sampling.load_sweep),
               (tune.builtin_tunes(), lambda name: tune.load_tune(name)[0]),
               (sensitivity.builtin_configs(), sensitivity.load)]
    assert len(cli.builtin_configs()) == sum(len(names) for names, _ in loaders)  # no name twice
    for names, load in loaders:
        for name in names:
            capsys.readouterr()  # drop what loading the previous one printed (MJX's import notes)
            assert cli._show(name) == 0
            copy = tmp_path / f"{name}.toml"
            copy.write_text(capsys.readouterr().out)
            assert load(str(copy)).model_dump() == load(name).model_dump(), name
    assert cli._show("ch3-1dof-wal") == 2 and "closest: ch3-1dof-wall" in capsys.readouterr().err


@pytest.mark.slow
def test_the_top_level_api_resolves_lazily_and_runs_a_study(tmp_path):
    res = subprocess.run([sys.executable, "-c", "import sys, tdpa_jax; assert 'jax' not in sys.modules; "
                          "[getattr(tdpa_jax, n) for n in tdpa_jax.__all__]; assert 'jax' in sys.modules"],
                         capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    import tdpa_jax

    study = tdpa_jax.resolve_study("ch3-1dof-wall", tdpa_jax.parse_overrides(["sim.duration=0.2"]))
    result = tdpa_jax.run_study(study, tmp_path / "wall", figures=False, progress=lambda _: None)
    assert result["study"] == "ch3-1dof-wall" and len(result["cases"]) == len(study.cases)
    assert (tmp_path / "wall" / "summary.json").exists()
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        tdpa_jax.nothing

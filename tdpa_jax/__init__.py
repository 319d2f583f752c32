"""tdpa_jax: a differentiable, batched simulator of time-delayed bilateral teleoperation with the
Time Domain Passivity Approach (TDPA), in JAX.

Layers, bottom up; each imports only from those below it (``tests/test_kinds.py`` holds the rule):

- ``core``: numerics, lie, channel, passivity, drift, geometric_pd, trajectory, scanning, verdicts;
- ``io``: config (the spec models and their loading), storage, plots, sizes;
- ``devices``: the loops' device, operator and wall models (euclidean, cartesian);
- ``loops``: the P-F steps and rollouts (teleop, se3_teleop), generic over the slave;
- ``slaves``: sam (the SAM behind the SE(3) loop's slave interface, and its tracking loop);
- ``kinds``: one module per study kind and its spec/runner modules, the registry (``kinds.base``);
- ``engines``: sampling, sweep, check, tune, tune_se3: every kind through ``kinds.base`` only;
- ``cli``: the ``tdpa-jax`` command.

The functions a script or notebook needs are here, imported on first use (``import tdpa_jax`` imports
no jax, so an application can still set JAX's flags first)::

    import tdpa_jax
    study = tdpa_jax.resolve_study("ch3-1dof-wall", tdpa_jax.parse_overrides(["sim.duration=2"]))
    result = tdpa_jax.run_study(study, "runs/wall")            # summary.json, metrics.csv, figures
    sweep = tdpa_jax.load_sweep("mc-1dof-stability", quick=True)
    summary = tdpa_jax.run_sweep(sweep, "runs/mc")             # results.parquet, summary.json, maps
    spec, train, holdout = tdpa_jax.load_tune("tune-1dof-wall", quick=True)
    tuned = tdpa_jax.run_tune(spec, train, holdout, "runs/tune")
"""
from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("tdpa_jax")  # one source: pyproject.toml's version, as installed
except PackageNotFoundError:  # the source tree on sys.path, not installed
    __version__ = "0+unknown"

_API = {  # public name -> its module
    "resolve_study": "tdpa_jax.kinds", "run_study": "tdpa_jax.kinds", "get_kind": "tdpa_jax.kinds",
    "parse_overrides": "tdpa_jax.io.config", "StudyError": "tdpa_jax.io.config",
    "load_sweep": "tdpa_jax.engines.sampling", "run_sweep": "tdpa_jax.engines.sweep",
    "run_check": "tdpa_jax.engines.check", "load_tune": "tdpa_jax.engines.tune", "run_tune": "tdpa_jax.engines.tune",
}

__all__ = ["__version__", *_API]


def __getattr__(name: str):
    if name in _API:
        import importlib

        return getattr(importlib.import_module(_API[name]), name)
    raise AttributeError(f"module 'tdpa_jax' has no attribute {name!r}")

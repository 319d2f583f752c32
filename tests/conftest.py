import os
import subprocess
import sys

# The in-process tests compile MJX programs on the CPU with the CLI's flags for them (fusion off: they
# compile in the same time and run about 4x faster; LLVM's expensive passes off: shorter compiles, the
# same numbers; tdpa_jax.cli.CPU_MJX_XLA_FLAGS). Set before jax is imported (tdpa_jax.cli imports no jax);
# the CLI subprocesses get the user's flags back (run_cli), so the committed 1-DoF baselines are
# checked under the default flags, as a user's CI would.
from tdpa_jax.cli import cpu_mjx_xla_flags  # noqa: E402

USER_XLA_FLAGS = os.environ.get("XLA_FLAGS")
os.environ["XLA_FLAGS"] = cpu_mjx_xla_flags(USER_XLA_FLAGS or "")

# The CLI subprocesses share one fresh persistent compilation cache for the session (tdpa_jax.cli):
# a second compilation of the same program is skipped, and nothing is written to the user's cache.
import tempfile  # noqa: E402

os.environ.setdefault("TDPA_JAX_COMPILATION_CACHE", tempfile.mkdtemp(prefix="tdpa-jax-test-xla-"))

import jax  # noqa: E402

# Tests run in float64 (DESIGN section 4); the library itself never touches jax.config.
jax.config.update("jax_enable_x64", True)

if os.environ.get("TDPA_JAX_TEST_COMPILE_LOG"):  # where the suite's compile time goes: dev/compile_log.py
    import logging  # noqa: E402

    _compile_log = logging.FileHandler(os.environ["TDPA_JAX_TEST_COMPILE_LOG"])
    _compile_log.setFormatter(logging.Formatter("%(created).2f %(process)d %(name)s %(message)s"))
    for _logger in ("jax._src.compiler", "jax._src.interpreters.pxla", "jax._src.dispatch"):
        logging.getLogger(_logger).setLevel(logging.DEBUG)
        logging.getLogger(_logger).addHandler(_compile_log)

import pytest  # noqa: E402

# The quick tier (`pytest -m "not slow"`, README) leaves out every test that takes more than ~5 s on the
# 2-core CI machine: those marked @pytest.mark.slow, and every test that uses one of these module
# fixtures, which compile MJX programs, whole studies or tunings (the first user pays for them).
SLOW_FIXTURES = {"runs", "every_step", "problem", "uninterrupted", "audited", "sweep_dirs", "reference_run",
                 "sam_runner", "wbc_runner", "drift_jvp", "rollout_jvp", "sam", "mjx_dynamics", "wheel", "wbc_runs"}


def pytest_collection_modifyitems(items):
    for item in items:
        if SLOW_FIXTURES & set(item.fixturenames):
            item.add_marker(pytest.mark.slow)


def run_cli(*args, cwd, env_extra=None, popen=False, timeout=900):
    """Run ``python -m tdpa_jax ARGS`` in a subprocess on the CPU (as a user's shell would)."""
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    env.pop("XLA_FLAGS")
    if USER_XLA_FLAGS is not None:
        env["XLA_FLAGS"] = USER_XLA_FLAGS
    env.update(env_extra or {})
    cmd = [sys.executable, "-m", "tdpa_jax", *map(str, args)]
    if popen:
        return subprocess.Popen(cmd, cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)


def as_float32(tree):
    """A parameter tree with its float64 leaves cast to float32 (what a float32 rollout gets under x64)."""
    import jax.numpy as jnp

    return jax.tree_util.tree_map(lambda x: x.astype(jnp.float32) if x.dtype == jnp.float64 else x, tree)


def scans(jaxpr):
    """Every scan equation in a jaxpr, nested ones included."""
    from jax.extend.core import jaxprs_in_params

    for eqn in jaxpr.eqns:
        if eqn.primitive.name == "scan":
            yield eqn
        for sub in jaxprs_in_params(eqn.params):
            yield from scans(sub)


def scan_unrolls(jaxpr):
    """The ``unroll`` of every scan in a jaxpr, nested ones included."""
    return (eqn.params["unroll"] for eqn in scans(jaxpr))


def scan_unrolls_by_platform(jaxpr):
    """{platforms of a ``lax.platform_dependent`` branch (("cpu",), or None for its default): the unrolls of
    the scans in that branch}, for every such branch in ``jaxpr`` and the jaxprs nested in it."""
    from jax.extend.core import jaxprs_in_params

    found = {}
    for eqn in jaxpr.eqns:
        if eqn.primitive.name == "cond" and eqn.params.get("branches_platforms"):
            for platforms, branch in zip(eqn.params["branches_platforms"], eqn.params["branches"]):
                found.setdefault(platforms, []).extend(scan_unrolls(branch.jaxpr))
        else:
            for sub in jaxprs_in_params(eqn.params):
                for platforms, unrolls in scan_unrolls_by_platform(sub).items():
                    found.setdefault(platforms, []).extend(unrolls)
    return found


def primitive_count(jaxpr, name: str) -> int:
    """How often primitive ``name`` is bound in ``jaxpr`` and in every jaxpr nested in it (jit calls, solves,
    custom rules, both branches of a cond such as ``lax.platform_dependent``'s)."""
    from jax.extend.core import jaxprs_in_params

    return sum((e.primitive.name == name) + sum(primitive_count(j, name) for j in jaxprs_in_params(e.params))
               for e in jaxpr.eqns)

import jax

# Tests run in float64 (DESIGN section 4); the library itself never touches jax.config.
jax.config.update("jax_enable_x64", True)


import os  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402


def run_cli(*args, cwd, env_extra=None, popen=False, timeout=900):
    """Run ``python -m tdpa_jax ARGS`` in a subprocess on the CPU (as a user's shell would)."""
    env = dict(os.environ, JAX_PLATFORMS="cpu", **(env_extra or {}))
    cmd = [sys.executable, "-m", "tdpa_jax", *map(str, args)]
    if popen:
        return subprocess.Popen(cmd, cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)

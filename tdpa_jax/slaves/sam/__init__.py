"""The Suspended Aerial Manipulator (thesis chapter 4) in MJX: the plant (``plant``), the whole-body
controller (``wbc``), the octarotor allocation (``thrust``), the SAM as the SE(3) loop's slave
(``teleop``) and its closed-loop tool-pose tracking (``simulate``, section 4.5)."""

import contextlib as _contextlib
import io as _io


def _import_mjx_quietly():
    """Import MJX once, here, before any module of this package does, without its two notes about its
    optional Warp backend ("Failed to import warp / mujoco_warp": expected, tdpa_jax runs MJX's JAX
    backend); anything else it prints is passed on. Importing computes nothing in jax, so XLA flags an
    application sets afterwards (the CLI's unfused CPU compilation) still apply."""
    captured = _io.StringIO()
    with _contextlib.redirect_stdout(captured):
        import mujoco.mjx  # noqa: F401
    for line in captured.getvalue().splitlines():
        if not line.startswith(("Failed to import warp", "Failed to import mujoco_warp")):
            print(line)


_import_mjx_quietly()

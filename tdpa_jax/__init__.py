"""tdpa_jax: a differentiable, batched simulator of time-delayed bilateral teleoperation with the
Time Domain Passivity Approach (TDPA), in JAX.

Modules (layers, bottom up): numerics; lie, channel, passivity; drift, devices; teleop;
config, scenario; plots, study; cli.
"""
__version__ = "0.1.0"

__all__ = ["__version__"]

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
"""
__version__ = "0.1.0"

__all__ = ["__version__"]

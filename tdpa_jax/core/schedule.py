"""A state-dependent drift-compensator gain: K(k) = g_theta(features(k)), inside (3.49) by construction.

The gain-K compensator (3.32) scales the accumulated drift, V_ad = K x_err / dT. The contraction
x_err(k) = (1 - K) x_err(k-1) where the compensator acts unhindered holds for each step's K with
0 < K < 2 ((3.48)-(3.49)), so a gain that changes from step to step keeps the drift converging as
long as every value stays inside that range, and the PCs keep every run passive whatever it is.

``gain`` is a small MLP (one hidden tanh layer; plain JAX, its parameters one flat array so a batch
of scenarios shares one compilation and the tuner sees one leaf) over measured signals of the
previous step, each mapped to O(1):

- log1p(|x_err|_max / DRIFT_SCALE): the drift the compensator would remove;
- tanh(W / ENERGY_SCALE): the slave PO's residual W + dissipated, the energy the network holds for
  the compensator (0 while the PC is active: nothing to spend);
- log1p(|F_m|_max / FORCE_SCALE): the force the operator feels (spikes are what a smooth gain avoids);
- log1p(delay / DELAY_SCALE): the age in steps of the sample the slave received, an estimate of the
  current delay from the packets' own stamps.

The output is K_MAX (eps + (1 - 2 eps) sigmoid(z)) with eps = MARGIN: strictly inside (0, 2) for any
input and any parameters, also after rounding (a bare sigmoid rounds to exactly 0 or 1 for |z| > 37 in
float64). Why an MLP and not a monotone spline: the gain should be free to fall with the force and rise
with the drift at once, an interaction a one-input spline cannot express; 4 -> 8 -> 1 is 49 numbers,
small enough for forward-mode gradients and to read back by plotting it (``gain`` is pure).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

K_MAX = 2.0  # (3.49): 0 < K < 2
MARGIN = 1e-6  # K stays in [2e-6, 2 - 2e-6]
FEATURES = ("drift", "energy", "force", "delay")
HIDDEN = 8
DRIFT_SCALE = 0.01  # rad or m
ENERGY_SCALE = 1e-3  # J
FORCE_SCALE = 1.0  # N m or N
DELAY_SCALE = 100.0  # steps


def size(hidden: int = HIDDEN) -> int:
    """Parameters of the 4 -> hidden -> 1 network."""
    n = len(FEATURES)
    return n * hidden + hidden + hidden + 1


# each input's physical quantity and a range to plot it over where its typical value is 0 (``io.plots.schedule_figure``)
FEATURE_AXES = {"drift": ("|x_err|_max [rad or m]", 0.0, 0.3),
                "energy": ("slave PO residual W + dissipated [J]", 0.0, 5e-3),
                "force": ("|F_m|_max [N m or N]", 0.0, 5.0),
                "delay": ("received sample age [steps]", 0.0, 600.0)}


def feature_values(drift, energy, force, delay):
    """The inputs from the signals' sizes (broadcastable): |x_err|_max, W + dissipated, |F_m|_max, the
    sample age in steps; a tuple in FEATURES order."""
    return (jnp.log1p(drift / DRIFT_SCALE), jnp.tanh(energy / ENERGY_SCALE), jnp.log1p(force / FORCE_SCALE),
            jnp.log1p(jnp.maximum(delay, 0.0) / DELAY_SCALE))


def nominal_age(channel_params) -> float:
    """The received sample's age in steps without loss: the base delay plus half the jitter (a typical
    value of the delay input, for ``io.plots.schedule_figure``)."""
    return float(np.asarray(channel_params.delay_steps) + 0.5 * np.asarray(channel_params.jitter_steps))


def features(drift, residual, force, delay_steps):
    """The network's inputs (len(FEATURES),) from the previous step's signals (see the module)."""
    # sizes as max-abs (no square to overflow float32 at 1e20), log1p-compressed: any finite signal maps
    # to a finite input, so the gain is finite and inside (3.49) whatever the state
    return jnp.stack(feature_values(jnp.max(jnp.abs(drift)), jnp.sum(residual), jnp.max(jnp.abs(force)), delay_steps))


def gain(theta, inputs, hidden: int = HIDDEN):
    """K in (0, 2) for the inputs ``features(...)`` and the flat parameters ``theta`` (size(hidden),)."""
    n = inputs.shape[-1]
    w1 = theta[:n * hidden].reshape(n, hidden)
    b1 = theta[n * hidden:n * hidden + hidden]
    w2 = theta[n * hidden + hidden:n * hidden + 2 * hidden]
    b2 = theta[-1]
    z = jnp.tanh(inputs @ w1 + b1) @ w2 + b2
    return K_MAX * (MARGIN + (1.0 - 2.0 * MARGIN) * jax.nn.sigmoid(z))


SPREAD = 0.1  # the start's random hidden weights (constant)


def constant(K: float, hidden: int = HIDDEN, seed: int = 0, spread: float = SPREAD) -> np.ndarray:
    """Parameters whose gain is K everywhere to first order: small random hidden weights (so gradients
    reach every parameter) and the output bias at the logit of K; the start of a training. With
    spread = 0 the gain is K exactly, for any input (the output weights are 0)."""
    if not 0.0 < K < K_MAX:
        raise ValueError(f"K = {K}: a schedule starts inside (0, {K_MAX}) (3.49)")
    rng = np.random.default_rng(seed)
    theta = spread * rng.standard_normal(size(hidden))
    theta[-1 - hidden:-1] *= 0.1  # output weights near 0: the start is (almost) the constant gain
    p = (K / K_MAX - MARGIN) / (1.0 - 2.0 * MARGIN)
    theta[-1] = np.log(p / (1.0 - p))
    return theta

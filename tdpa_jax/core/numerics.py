"""Numerical guards shared by every module: safe division and norms (double-where), and
Taylor-branch helpers, so that values AND gradients stay finite at 0/0 points.

The double-where pattern: ``where(ok, f(where(ok, x, safe)), fallback)``. The inner ``where``
keeps the untaken branch's input finite, so its (discarded) derivative is finite too and does
not poison the gradient with ``0 * inf = nan``.
"""
from __future__ import annotations

import jax.numpy as jnp


def tiny(dtype) -> float:
    """A dtype-aware threshold below which a squared norm is treated as zero."""
    return float(jnp.finfo(dtype).tiny) ** 0.5


def safe_div(num, den, fallback=0.0, threshold=None):
    """num / den where |den| > threshold, else ``fallback``; gradients finite everywhere."""
    den = jnp.asarray(den)
    if threshold is None:
        threshold = tiny(den.dtype)
    ok = jnp.abs(den) > threshold
    safe_den = jnp.where(ok, den, jnp.ones_like(den))
    return jnp.where(ok, num / safe_den, fallback)


def safe_sqrt(x):
    """sqrt(x) for x >= 0 with a zero (not infinite, and so not NaN after a zero cotangent) derivative at 0."""
    ok = x > tiny(jnp.result_type(x)) ** 2
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, x, 1.0)), 0.0)


def safe_norm(x, axis=-1, keepdims=False):
    """Euclidean norm with a zero (not NaN) gradient at x = 0: the metrics' norms start at 0 (no drift, no
    force at rest), where jnp.linalg.norm's derivative is 0/0."""
    return safe_sqrt(jnp.sum(x * x, axis=axis, keepdims=keepdims))


def step_fraction(count, steps: float, like):
    """``count / steps`` (a step counter's share of the run) in the float type of ``like``: an int32
    counter over a Python float gives jax's default float, float64 in a float32 rollout under x64."""
    return count.astype(jnp.result_type(like)) / steps


def taylor_switch(theta_sq, exact_fn, series_fn, threshold):
    """``exact_fn(theta_sq)`` away from 0 and ``series_fn(theta_sq)`` below ``threshold``.

    Both branches receive finite inputs (double-where), so the gradient is finite at 0.
    """
    small = theta_sq < threshold
    safe = jnp.where(small, jnp.ones_like(theta_sq), theta_sq)
    return jnp.where(small, series_fn(theta_sq), exact_fn(safe))


def series_threshold(dtype) -> float:
    """theta^2 below which a 4-term Taylor series is exact to machine precision."""
    # 4-term series: truncation ~theta^8/1e6; exact branch loses ~eps/theta^2 to cancellation.
    return 1e-3 if jnp.finfo(dtype).bits >= 64 else 1e-1


# Small products for the scan body as elementwise multiplies and explicit reductions rather than
# dot_general: under vmap these stay elementwise over the batch, so nothing in the lowering depends
# on the batch size (a precaution for results that must not depend on chunk size or device count;
# the one such dependence found so far was a division by a traced step count, see summarize).
def vdot(a, b):
    """sum(a * b) over the last axis."""
    return jnp.sum(a * b, axis=-1)


def matvec(A, x):
    """A x for small A (..., m, n) and x (..., n)."""
    return jnp.sum(A * x[..., None, :], axis=-1)


def smooth_peak(acc, n: float, p: float, eps: float = 1e-30):
    """P_p = (acc / n + eps)^(1/p) of an accumulated sum of |x_k|^p over n steps: a smooth peak measure
    for tuning objectives (eps > 0 keeps its gradient finite where acc = 0)."""
    return (acc / n + eps) ** (1.0 / p)


def root(x):
    """sqrt(x + 1e-24): a norm from its square, with a finite gradient at 0 (unlike sqrt(.)^2 chains)."""
    return jnp.sqrt(x + 1e-24)

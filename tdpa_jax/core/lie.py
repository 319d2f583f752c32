"""SO(3) and SE(3): hat/vee, exp/log, A(phi) and its inverses, Ad, compose, integration, distance.

Thesis chapter 2, eqs. (2.2)-(2.23) and (2.33). Conventions:

- A twist is ``V = [omega; v]`` (angular first), as in the thesis (2.6).
- A pose is the pytree ``SE3(R, p)`` with ``R`` (..., 3, 3) and ``p`` (..., 3); every function works
  on any leading batch shape.
- ``Ad(g)`` is the 6x6 matrix of (2.19), mapping body to spatial twists, ^S V = Ad_g ^B V (2.21).

Symbols: phi -> ``phi`` (rotation vector), A(phi) -> ``left_jacobian``, A^-1 -> ``left_jacobian_inv``,
A^-T -> ``left_jacobian_inv_T``. Every 0/0 (phi = 0) has a Taylor branch and ``so3_log`` has a
separate branch near |phi| = pi, so values and gradients are finite everywhere.
"""
from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from .numerics import safe_norm, series_threshold, taylor_switch


class SE3(NamedTuple):
    """A rigid-body pose g = (R, p) (2.4)."""

    R: jnp.ndarray  # (..., 3, 3)
    p: jnp.ndarray  # (..., 3)


# ----------------------------------------------------------------------------- hat / vee
def hat(phi):
    """so(3) hat (2.2): (..., 3) -> (..., 3, 3) with hat(phi) x = phi x x (2.3)."""
    x, y, z = phi[..., 0], phi[..., 1], phi[..., 2]
    zero = jnp.zeros_like(x)
    return jnp.stack(
        [jnp.stack([zero, -z, y], -1), jnp.stack([z, zero, -x], -1), jnp.stack([-y, x, zero], -1)],
        axis=-2,
    )


def vee(Phi):
    """so(3) vee, the inverse of ``hat``: (..., 3, 3) -> (..., 3)."""
    return jnp.stack([Phi[..., 2, 1], Phi[..., 0, 2], Phi[..., 1, 0]], axis=-1)


def se3_hat(V):
    """se(3) hat (2.6): twist [omega; v] (..., 6) -> (..., 4, 4)."""
    top = jnp.concatenate([hat(V[..., :3]), V[..., 3:, None]], axis=-1)
    bottom = jnp.zeros(V.shape[:-1] + (1, 4), V.dtype)
    return jnp.concatenate([top, bottom], axis=-2)


def se3_vee(X):
    """se(3) vee: (..., 4, 4) -> [omega; v] (..., 6)."""
    return jnp.concatenate([vee(X[..., :3, :3]), X[..., :3, 3]], axis=-1)


# ----------------------------------------------------------------------------- series
def _sin_x_over_x(t2):
    return taylor_switch(
        t2,
        lambda s: jnp.sin(jnp.sqrt(s)) / jnp.sqrt(s),
        lambda s: 1.0 - s / 6.0 + s**2 / 120.0 - s**3 / 5040.0,
        series_threshold(t2.dtype),
    )


def _one_minus_cos_over_x2(t2):
    return taylor_switch(
        t2,
        lambda s: (1.0 - jnp.cos(jnp.sqrt(s))) / s,
        lambda s: 0.5 - s / 24.0 + s**2 / 720.0 - s**3 / 40320.0,
        series_threshold(t2.dtype),
    )


def _x_minus_sin_over_x3(t2):
    return taylor_switch(
        t2,
        lambda s: (jnp.sqrt(s) - jnp.sin(jnp.sqrt(s))) / (s * jnp.sqrt(s)),
        lambda s: 1.0 / 6.0 - s / 120.0 + s**2 / 5040.0 - s**3 / 362880.0,
        series_threshold(t2.dtype),
    )


def _one_minus_alpha_over_x2(t2):
    """(1 - alpha(|phi|)) / |phi|^2 with alpha = |phi|/2 cot(|phi|/2) (2.12)."""

    def exact(s):
        half = 0.5 * jnp.sqrt(s)
        return (1.0 - half * jnp.cos(half) / jnp.sin(half)) / s

    return taylor_switch(
        t2,
        exact,
        lambda s: 1.0 / 12.0 + s / 720.0 + s**2 / 30240.0 + s**3 / 1209600.0,
        series_threshold(t2.dtype),
    )


def _sq(phi):
    return jnp.sum(phi * phi, axis=-1)[..., None, None]


# ----------------------------------------------------------------------------- SO(3)
def so3_exp(phi):
    """exp_SO(3) (2.7): rotation vector (..., 3) -> R (..., 3, 3); exp(0) = I."""
    t2 = _sq(phi)
    Phi = hat(phi)
    return jnp.eye(3, dtype=phi.dtype) + _sin_x_over_x(t2) * Phi + _one_minus_cos_over_x2(t2) * (Phi @ Phi)


def left_jacobian(phi):
    """A(phi) (2.9)-(2.10): the matrix with p = A(phi) q in exp_SE(3) (2.8)."""
    t2 = _sq(phi)
    Phi = hat(phi)
    return jnp.eye(3, dtype=phi.dtype) + _one_minus_cos_over_x2(t2) * Phi + _x_minus_sin_over_x3(t2) * (Phi @ Phi)


def left_jacobian_inv(phi):
    """A(phi)^-1 (2.11)-(2.12). Singular only at |phi| = 2 pi, outside log's range."""
    Phi = hat(phi)
    return jnp.eye(3, dtype=phi.dtype) - 0.5 * Phi + _one_minus_alpha_over_x2(_sq(phi)) * (Phi @ Phi)


def left_jacobian_inv_T(phi):
    """A(phi)^-T (2.14); equals A(phi)^-1 exp_SO(3)(phi) (2.13)."""
    Phi = hat(phi)
    return jnp.eye(3, dtype=phi.dtype) + 0.5 * Phi + _one_minus_alpha_over_x2(_sq(phi)) * (Phi @ Phi)


def so3_log(R):
    """[log_SO(3)(R)]^vee (2.15): R (..., 3, 3) -> phi (..., 3) with |phi| <= pi.

    The angle is atan2(|s|, c) with s = vee(R - R^T)/2 = sin(g) a and c = (tr R - 1)/2, which is
    well conditioned everywhere. Away from pi, phi = g/sin(g) s (Taylor near 0). Near pi, where
    s -> 0, the axis comes from the symmetric part (R + R^T)/2 = c I + (1 - c) a a^T instead.
    """
    s = 0.5 * vee(R - jnp.swapaxes(R, -1, -2))
    c = 0.5 * (jnp.trace(R, axis1=-2, axis2=-1) - 1.0)
    sin_g = safe_norm(s)
    angle = jnp.arctan2(sin_g, c)
    # Branch 1 (c > -0.5, angle < 2pi/3): phi = angle / sin(angle) * s.
    far = c > -0.5
    a2 = jnp.where(far, angle, 1.0) ** 2
    g_over_sin = taylor_switch(
        a2,
        lambda t: jnp.sqrt(t) / jnp.sin(jnp.sqrt(t)),
        lambda t: 1.0 + t / 6.0 + 7.0 * t**2 / 360.0 + 31.0 * t**3 / 15120.0,
        series_threshold(R.dtype),
    )
    phi_far = jnp.where(far, g_over_sin, 0.0)[..., None] * s
    # Branch 2 (near pi): a a^T = (sym - c I) / (1 - c); take the column of largest diagonal.
    c_near = jnp.where(far, -1.0, c)
    sym = 0.5 * (R + jnp.swapaxes(R, -1, -2))
    aaT = (sym - c_near[..., None, None] * jnp.eye(3, dtype=R.dtype)) / (1.0 - c_near)[..., None, None]
    diag = jnp.diagonal(aaT, axis1=-2, axis2=-1)
    i = jnp.argmax(diag, axis=-1)
    col = jnp.take_along_axis(aaT, i[..., None, None], axis=-1)[..., 0]
    d = jnp.take_along_axis(diag, i[..., None], axis=-1)
    axis = col / jnp.sqrt(jnp.where(far[..., None], 1.0, jnp.maximum(d, 1e-30)))
    signed_angle = jnp.where(jnp.sum(axis * s, axis=-1) < 0, -angle, angle)  # (a where of -1.0, 1.0 is float64 under x64)
    phi_near = signed_angle[..., None] * axis
    return jnp.where(far[..., None], phi_far, phi_near)


def so3_distance(R):
    """||R||_SO(3) (2.33): the rotation angle of R, in [0, pi]."""
    return safe_norm(so3_log(R))


# ----------------------------------------------------------------------------- SE(3)
def identity(batch_shape=(), dtype=jnp.float32) -> SE3:
    """The identity pose with the given leading batch shape."""
    return SE3(jnp.broadcast_to(jnp.eye(3, dtype=dtype), batch_shape + (3, 3)), jnp.zeros(batch_shape + (3,), dtype))


def se3_exp(V) -> SE3:
    """exp_SE(3) (2.8) of the twist [phi; q] (..., 6): (exp(phi), A(phi) q)."""
    phi, q = V[..., :3], V[..., 3:]
    return SE3(so3_exp(phi), (left_jacobian(phi) @ q[..., None])[..., 0])


def se3_log(g: SE3):
    """[log_SE(3)(g)]^vee (2.16): pose -> [phi; A(phi)^-1 p] (..., 6)."""
    phi = so3_log(g.R)
    return jnp.concatenate([phi, (left_jacobian_inv(phi) @ g.p[..., None])[..., 0]], axis=-1)


def compose(a: SE3, b: SE3) -> SE3:
    """a b: (R_a R_b, R_a p_b + p_a)."""
    return SE3(a.R @ b.R, (a.R @ b.p[..., None])[..., 0] + a.p)


def inverse(g: SE3) -> SE3:
    """g^-1 = (R^T, -R^T p)."""
    Rt = jnp.swapaxes(g.R, -1, -2)
    return SE3(Rt, -(Rt @ g.p[..., None])[..., 0])


def act(g: SE3, x):
    """g(x) = R x + p (2.5)."""
    return (g.R @ x[..., None])[..., 0] + g.p


def adjoint(g: SE3):
    """Ad_g (2.19): 6x6 [[R, 0], [hat(p) R, R]] acting on [omega; v]."""
    R = g.R
    top = jnp.concatenate([R, jnp.zeros_like(R)], axis=-1)
    bottom = jnp.concatenate([hat(g.p) @ R, R], axis=-1)
    return jnp.concatenate([top, bottom], axis=-2)


def to_matrix(g: SE3):
    """The 4x4 homogeneous matrix (2.4)."""
    top = jnp.concatenate([g.R, g.p[..., None]], axis=-1)
    bottom = jnp.broadcast_to(jnp.array([0.0, 0.0, 0.0, 1.0], g.p.dtype), g.p.shape[:-1] + (1, 4))
    return jnp.concatenate([top, bottom], axis=-2)


def integrate_body(g: SE3, V_body, dt) -> SE3:
    """g(k) = g(k-1) exp([^B V] dt) (2.23)."""
    return compose(g, se3_exp(V_body * dt))


def integrate_spatial(g: SE3, V_spatial, dt) -> SE3:
    """g(k) = exp([^S V] dt) g(k-1) (2.22)."""
    return compose(se3_exp(V_spatial * dt), g)


def rpy(R):
    """Roll-pitch-yaw (x-y-z fixed axes, R = Rz(yaw) Ry(pitch) Rx(roll)) for plots, (..., 3)."""
    roll = jnp.arctan2(R[..., 2, 1], R[..., 2, 2])
    pitch = jnp.arcsin(jnp.clip(-R[..., 2, 0], -1.0, 1.0))
    yaw = jnp.arctan2(R[..., 1, 0], R[..., 0, 0])
    return jnp.stack([roll, pitch, yaw], axis=-1)

"""Position-drift compensators: the velocity source V_ad added before the admittance PC (Fig. 3.5).

Symbols -> code names: x_err (3.30) -> ``drift`` (delayed master position minus slave reference,
x~_sd - x_sd); V_ad -> ``v_drift_comp``; g_E (3.36) -> ``g_drift``; k_R, K_T (3.39) -> ``k_rot``,
``K_trans``.

Euclidean devices (1-DoF, 3-DoF translational): V_ad(k) = K x_err(k-1) / dT, K an (n, n) gain.
- none: K = 0;
- accumulator (Artigas/Chawda): K = I, the whole accumulated drift offered at once (3.30)-(3.31);
- gain-K (Coelho, 3.32): K = k I with 0 < k < 2; the thesis's K = 0.0025.
Written this way (3.32) is the Euclidean case of (3.39)-(3.40): where the PC lets V_ad through,
x_err(k) = (I - K) x_err(k-1), the 1-DoF analogue of (3.46)/(3.48), so one law and one compiled
rollout serve all three types (the type is an array, not a branch). (3.32) as printed sums
V~_sd - V_s (the measured slave velocity); that variant measures drift against the slave itself,
which includes the controller's tracking error and the wall's penetration; it is available
through ``drift_from_slave_velocity``, the default follows (3.30).
The translational part of (3.40) alone (3-DoF devices) is ``euclidean_velocity`` with K = K_T,
since p_E = -x_err there.
"""
from __future__ import annotations

import jax.numpy as jnp

from . import lie
from .numerics import matvec


def euclidean_velocity(drift, gain, dt):
    """V_ad(k) = K x_err(k-1) / dT (3.32), for drift (n,) and gain (n, n)."""
    return matvec(gain, drift) / dt


def update_drift(drift, v_delayed, v_used, dt):
    """x_err(k) = x_err(k-1) + dT (V~_sd(k) - V_used(k)) (3.30)."""
    return drift + dt * (v_delayed - v_used)


def se3_drift(g_delayed_master: lie.SE3, g_slave_ref: lie.SE3) -> lie.SE3:
    """g_E = g_D~^-1 g_D (3.36): the slave reference seen from the delayed master pose.

    Computed from the poses' difference, R_E = I + R_D~^T (R_D - R_D~) and p_E = R_D~^T (p_D - p_D~), which is
    g_D~^-1 g_D wherever R_D~ is a rotation, and exactly the identity where the two poses are equal. As the
    product R_D~^T R_D it was I only to the rounding of R^T R, so a transparent zero-delay run (the two
    references integrating the same twists) drifted by its rounding: in float32 2.5e-6 m in 6 s, which the
    compensator then corrected as a real drift (an energy source the PCs removed on 9-12 % of the steps)."""
    R_d, p_d = g_delayed_master.R, g_delayed_master.p
    R_d_T = jnp.swapaxes(R_d, -1, -2)
    eye = jnp.eye(3, dtype=R_d.dtype)
    return lie.SE3(eye + R_d_T @ (g_slave_ref.R - R_d), matvec(R_d_T, g_slave_ref.p - p_d))


def se3_velocity(g_drift_prev: lie.SE3, k_rot, K_trans, dt):
    """The SE(3) compensator twist ^D~ V_ad (3.39)-(3.40), [omega_ad; v_ad] (6,).

    omega_ad = -k_R phi_E / dT and v_ad = -A(omega_ad dT)^-T K_T p_E / dT, which gives, where the
    PC lets it act, phi_E(k) = (1 - k_R) phi_E(k-1) (3.46) and
    p_E(k) = exp(omega_ad dT)(I - K_T) p_E(k-1) (3.48).
    """
    phi = lie.so3_log(g_drift_prev.R)
    omega = -k_rot * phi / dt
    v = -matvec(lie.left_jacobian_inv_T(omega * dt), matvec(K_trans, g_drift_prev.p)) / dt
    return jnp.concatenate([omega, v])


"""Thrust allocation of the SAM's octarotor (thesis (4.11)): F_b = B u, eight unidirectional thrusts.

No public geometry of the SAM's propellers exists (it was optimised after Tognon and Franchi, [39]);
``OctarotorGeometry`` is a documented NOMINAL design of that family: eight rotors on a circle of
radius ``radius`` in the platform plane, at azimuths 22.5 deg + k 45 deg, each thrust axis tilted by
``tilt`` about its radial arm, the tilt sign and the spin alternating, so that lateral forces and
yaw torques come from the tilted thrust rather than from rotor drag alone. B (6, 8) maps thrusts
to the platform-frame wrench [torque; force] and has rank 6 for any tilt in (0, pi/2).

The free-flying model of section 4.4.1 carries its weight on the propellers, so the thrusts include
gravity compensation (on the real SAM the cables carry most of it).
"""
from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from ...core import products


class AllocationError(ValueError):
    """The octarotor geometry does not give a rank-6 allocation matrix (or is out of range)."""


class OctarotorGeometry(NamedTuple):
    radius: float = 0.55  # [m] rotor centres from the platform origin (nominal: inside the 1 m platform)
    tilt: float = 0.5236  # [rad] thrust-axis tilt about the radial arm (nominal 30 deg)
    drag_ratio: float = 0.02  # [m] rotor drag torque / thrust (nominal, typical of large propellers)
    u_max: float = 150.0  # [N] maximum thrust per rotor (nominal; hover needs about 77 N each)


def rotor_frames(geometry: OctarotorGeometry):
    """(positions (8, 3), thrust axes (8, 3), spin signs (8,)) in the platform frame."""
    positions, axes, signs = [], [], []
    for k in range(8):
        psi = np.pi / 8 + k * np.pi / 4
        sign = 1.0 if k % 2 == 0 else -1.0
        tangential = np.array([-np.sin(psi), np.cos(psi), 0.0])
        positions.append(geometry.radius * np.array([np.cos(psi), np.sin(psi), 0.0]))
        axes.append(np.cos(geometry.tilt) * np.array([0.0, 0.0, 1.0]) + sign * np.sin(geometry.tilt) * tangential)
        signs.append(sign)
    return np.array(positions), np.array(axes), np.array(signs)


def allocation_matrix(geometry: OctarotorGeometry = OctarotorGeometry()) -> np.ndarray:
    """B (6, 8) of (4.11); columns [p_i x n_i + s_i c n_i; n_i]. Raises AllocationError unless rank 6."""
    g = geometry
    for field, value, ok in (("radius", g.radius, g.radius > 0), ("tilt", g.tilt, 0 <= g.tilt < np.pi / 2),
                             ("drag_ratio", g.drag_ratio, g.drag_ratio >= 0), ("u_max", g.u_max, g.u_max > 0)):
        if not ok:
            raise AllocationError(f"octarotor.{field} = {value}: out of range (radius > 0, 0 <= tilt < pi/2, drag_ratio >= 0, u_max > 0)")
    positions, axes, signs = rotor_frames(g)
    B = np.concatenate([np.cross(positions, axes) + (signs * g.drag_ratio)[:, None] * axes, axes], axis=1).T
    s = np.linalg.svd(B, compute_uv=False)
    if s[-1] < 1e-6 * s[0]:
        raise AllocationError(f"octarotor geometry {tuple(g)}: allocation matrix B has rank < 6 (singular values {s.round(6)})")
    return B


def base_wrench(J_platform, tau):
    """The platform-frame wrench F_b with J_platform^T F_b = tau on the six base coordinates (off the CPU an
    elementwise LU, ``products.solve_off_cpu``)."""
    return products.solve_off_cpu(J_platform[:, :6].T, tau[:6])


def thrusts(B_pinv, F_b):
    """Minimum-norm thrusts u = B^+ F_b (8,)."""
    return B_pinv @ F_b


def feasible(u, u_max):
    """Unidirectional propellers: 0 <= u_i <= u_max for all eight."""
    return jnp.all((u >= 0.0) & (u <= u_max), axis=-1)

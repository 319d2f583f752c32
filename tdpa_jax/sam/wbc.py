"""Whole-body control of the SAM (thesis section 4.2.2, 4.4.2): null-space basis, extended Jacobian,
dynamically consistent projection and the block-diagonal task-space inertia.

Started here (issue 3): the null-space construction and its linear algebra. The control law
(4.6)-(4.9), the SE(3) PD (4.12)-(4.16) and the secondary task (4.17)-(4.19) are still to come.

Symbols -> names: J -> ``J_tool`` (6, n); J_2 (4.18) -> ``secondary_selection()``; Z (n-6, n) ->
``Z``; N (4.2) -> ``N``; Jbar (4.1) -> ``J_ext``; Lambda (4.3) -> ``Lambda``.
"""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np

N_BASE = 6


def secondary_selection(n: int = 13, arm_joint: int = 9) -> np.ndarray:
    """J_2 of (4.18): the base joints q_1..q_6 and one arm joint (index 9 = q_10, LWR joint 4)."""
    rows = list(range(N_BASE)) + [arm_joint]
    return np.eye(n)[rows]


def basis_selection(n: int = 13, arm_joint: int = 8) -> np.ndarray:
    """The coordinates S whose projection spans the null space: the base joints and q_9 (LWR joint 3).

    Not J_2 of (4.18): with q_10 (the elbow) among them the projection has rank 6 only, because the
    LWR with its elbow locked (spherical shoulder, fixed upper/lower arm, spherical wrist) keeps a
    self-motion (the rotation of the arm about the shoulder-wrist line) that J_2 does not see. With
    joint 3 instead, no such motion exists and S (I - J^+ J) has rank 7 away from singularities.
    """
    return secondary_selection(n, arm_joint)


def nullspace_basis(J_tool, selection):
    """A null-space basis Z (n-6, n) with J Z^T = 0 that is smooth in q.

    Z = S (I - J^+ J), J^+ = J^T (J J^T)^-1: fixed coordinate directions S projected onto the null
    space of J. Unlike an SVD basis (arbitrary up to a rotation inside the 7-dimensional null space,
    and jumping between steps), this is a rational function of J, so it is smooth and differentiable
    wherever J has full row rank and S restricted to null(J) keeps rank n-6 (``basis_selection``).
    """
    n = J_tool.shape[-1]
    JJt = J_tool @ J_tool.T
    projector = jnp.eye(n, dtype=J_tool.dtype) - J_tool.T @ jnp.linalg.solve(JJt, J_tool)
    return selection @ projector


def dynamic_nullspace_map(Z, M):
    """N = (Z M Z^T)^-1 Z M (4.2): null-space velocities V_n = N qd."""
    ZM = Z @ M
    return jnp.linalg.solve(ZM @ Z.T, ZM)


def extended_jacobian(J_tool, N):
    """Jbar = [J; N] (4.1): (n, n), invertible where J has full rank."""
    return jnp.concatenate([J_tool, N], axis=0)


def task_inertia(J_ext, M):
    """Lambda = (Jbar M^-1 Jbar^T)^-1 (4.3): block-diagonal diag(Lambda_x, Lambda_n) (4.5) with N of (4.2)."""
    return jnp.linalg.inv(J_ext @ jnp.linalg.solve(M, J_ext.T))

"""Dynamically decoupled whole-body control of the SAM (thesis sections 4.2.2 and 4.4.2).

One position pass per control step (kinematics, the bodies' Jacobians: M, J) and one velocity pass
linearised in qd (``jax.linearize``), both from ``rigid_tree`` (the hinge/slide tree of the MJCF computed
directly, MuJoCo's C functions matched to 1e-12; ~5x faster than MJX's general passes and a fifth of
their compile time, bench/RESULTS.md), give everything of (4.1)-(4.9) and (4.17); no derivative is taken
through the position pass or the null-space algebra:

- J-dot and dJ/dq_10 (LWR joint 4, for the manipulability gradient of (4.19)) from the velocity
  kinematics (joint axes' rates omega x a), as MuJoCo's ``mj_jacDot`` computes them;
- the Christoffel-consistent C(q, qd) only as products: C w = 1/2 d c(q, qd)/d qd . w (c, the bias minus
  gravity, is quadratic in qd with symmetric Christoffel symbols, so this is exact) and C^T w its
  transpose; N-dot is eliminated from mu (4.4) by M-dot = C + C^T (see ``whole_body``).

Symbols -> names: J -> ``J_tool`` (6, n); J_2 (4.18) -> ``secondary_selection()``; Z (n-6, n) ->
``Z``; N (4.2) -> ``N``; Jbar (4.1) = [J; N] (never formed: its inverse is [M^-1 J^T Lambda_x, Z^T]);
Lambda (4.3) -> diag(``Lambda_x``, ``Lambda_n``) (4.5); mu (4.4) appears only in the products
``mu_xn_Vn`` and ``mu_nx_V`` of (4.9).

Used standalone (``sam.simulate``: regulation/tracking of a desired tool pose and twist) and as the
slave controller of the teleoperation loop: ``torques(wb, F_x, F_n, gains)`` takes any tool-frame
wrench F_x.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np

from ...core import products
from . import plant, rigid_tree

N_BASE = 6
MANIPULABILITY_JOINT = 9  # q_10 of (4.19), LWR joint 4 (0-based index 9)


def secondary_selection(n: int = 13, arm_joint: int = MANIPULABILITY_JOINT) -> np.ndarray:
    """J_2 of (4.18): the base joints q_1..q_6 and one arm joint (index 9 = q_10, LWR joint 4)."""
    rows = list(range(N_BASE)) + [arm_joint]
    return np.eye(n)[rows]


def basis_selection(n: int = 13) -> np.ndarray:
    """The coordinates S whose projection spans the null space: the seven arm joints q_7..q_13.

    Z = S (I - J^+ J) has full rank iff no nonzero wrench f has J_c^T f = 0, where J_c holds the
    columns of the coordinates NOT selected. Selecting the arm leaves J_c = the base block of J,
    invertible wherever the platform's x-y-z hinges are (all but q_ry = +-90 deg), so Z never loses
    rank in the workspace. Other choices fail inside it: J_2 of (4.18) leaves the elbow-locked LWR,
    always singular (its self-motion about the shoulder-wrist line), so the projection has rank 6;
    the base plus q_9 leaves a 6-joint arm that is singular at the wrist singularity q_12 = 0
    (found in closed loop: N grew to 1e6 and tau_mu spiked to 1200 N m for one step). The torques
    do not depend on this choice (N^T Z and tau_mu are invariant under Z -> A Z), only their
    conditioning does.
    """
    return np.eye(n)[N_BASE:]


def gram(J_tool):
    """(the Cholesky factor of A = J J^T (``jsl.cho_factor``), A^-1 J): A is symmetric positive definite
    wherever J has full row rank; the one factorisation behind Z, Z-dot and the manipulability w = sqrt(det A)."""
    A_factor = jsl.cho_factor(J_tool @ J_tool.T)
    return A_factor, jsl.cho_solve(A_factor, J_tool)


def nullspace_basis(J_tool, selection, gram_inv_J=None):
    """A null-space basis Z (n-6, n) with J Z^T = 0 that is smooth in q.

    Z = S (I - J^+ J), J^+ = J^T (J J^T)^-1: fixed coordinate directions S projected onto the null
    space of J. Unlike an SVD basis (arbitrary up to a rotation inside the 7-dimensional null space,
    and jumping between steps), this is a rational function of J, so it is smooth and differentiable
    wherever J has full row rank and S restricted to null(J) keeps rank n-6 (see ``basis_selection``).
    ``gram_inv_J``: (J J^T)^-1 J, where the caller has it (``whole_body`` shares it with Z-dot).
    """
    n = J_tool.shape[-1]
    if gram_inv_J is None:
        gram_inv_J = gram(J_tool)[1]
    projector = jnp.eye(n, dtype=J_tool.dtype) - J_tool.T @ gram_inv_J
    return selection @ projector


def dynamic_nullspace_map(Z, M):
    """N = (Z M Z^T)^-1 Z M (4.2), null-space velocities V_n = N qd, and Lambda_n = Z M Z^T (4.5), whose
    Cholesky factor gives N (Lambda_n is symmetric positive definite: M is, and Z has full row rank)."""
    ZM = Z @ M
    Lambda_n = ZM @ Z.T
    return jsl.cho_solve(jsl.cho_factor(Lambda_n), ZM), Lambda_n


class WholeBody(NamedTuple):
    """The controller's quantities at (q, qd), from one position pass and one linearised velocity pass."""

    M: jnp.ndarray  # (n, n)
    bias: jnp.ndarray  # (n,) c(q, qd) + G(q)
    gravity: jnp.ndarray  # (n,) G(q)
    R_world_tool: jnp.ndarray  # (3, 3)
    p_world_tool: jnp.ndarray  # (3,)
    J_tool: jnp.ndarray  # (6, n) tool-frame body Jacobian
    J_tool_dot: jnp.ndarray  # (6, n) d/dt J along qd
    J_platform: jnp.ndarray  # (6, n) platform-frame body Jacobian (thrust allocation)
    Z: jnp.ndarray  # (n-6, n)
    N: jnp.ndarray  # (n-6, n) (4.2)
    Lambda_x: jnp.ndarray  # (6, 6) (4.5)
    Lambda_x_inv: jnp.ndarray  # (6, 6) J M^-1 J^T, the metric of the admittance PC (3.21)
    Lambda_n: jnp.ndarray  # (n-6, n-6) (4.5), = Z M Z^T
    V: jnp.ndarray  # (6,) tool body twist J qd
    V_n: jnp.ndarray  # (n-6,) null-space velocity N qd
    mu_xn_Vn: jnp.ndarray  # (6,) the upper off-diagonal product of (4.5)/(4.9)
    mu_nx_V: jnp.ndarray  # (n-6,) the lower one
    manipulability: jnp.ndarray  # () w(q) (4.17)
    manipulability_gradient: jnp.ndarray  # () dw/dq_10 (4.19), by forward-mode autodiff
    damping_force: jnp.ndarray  # (n,) D qd, the nominal model's joint damping, which ``torques`` compensates


def nullspace_basis_dot(J, J_dot, selection, u, gram_parts=None):
    """Z-dot u for Z = S (I - J^T A^-1 J), A = J J^T: the derivative of ``nullspace_basis`` along the
    motion that changes J at the rate J-dot, applied to a vector u (the product rule, no matrix inverse formed).
    ``gram_parts``: ``gram(J)``, where the caller has it."""
    A_factor, gram_inv_J = gram(J) if gram_parts is None else gram_parts
    a = gram_inv_J @ u  # A^-1 J u
    A_dot_a = J_dot @ (J.T @ a) + J @ (J_dot.T @ a)
    projector_dot_u = -(J_dot.T @ a + J.T @ jsl.cho_solve(A_factor, J_dot @ u - A_dot_a))
    return selection @ projector_dot_u


def whole_body(mx, sites: plant.Sites, q, qd, selection=None, manipulability_joint: int = MANIPULABILITY_JOINT,
               unrolled_factorisations: bool = False) -> WholeBody:
    """Every quantity of (4.1)-(4.9) and (4.17) at (q, qd) from one position pass and one linearised
    velocity pass (``rigid_tree``); no derivative is taken through the position pass.

    - J-dot and dJ/dq_10 from the velocity kinematics (``rigid_tree.site_jacobian_dot`` along qd and e_10).
    - The velocity pass c(q, v) + G(q), linearised in v at qd once: its tangent along v is 2 C(q, qd) v (c is
      quadratic in qd with symmetric Christoffel symbols, so C = 1/2 dc/dqd exactly), its transpose 2 C^T.
      So c = C qd and G = bias - c come without a second pass at qd = 0.
    - mu (4.4) only through products: with Jbar^-1 = [M^-1 J^T Lambda_x, Z^T] (from J Z^T = 0, N Z^T = I),
      w_1 = Jbar^-1 [0; V_n] = Z^T V_n and w_2 = Jbar^-1 [V; 0] = qd - w_1 give
      mu_xn V_n = Lambda_x (J M^-1 C w_1 - J-dot w_1) and mu_nx V = Lambda_n (N M^-1 C w_2 - N-dot w_2). In the
      second, N w_2 = 0, Lambda_n N M^-1 = Z and Lambda_n N-dot w_2 = Z-dot M w_2 + Z M-dot w_2 (differentiating
      Lambda_n N = Z M), and M-dot = C + C^T (M-dot - 2C skew-symmetric), so mu_nx V = -Z-dot M w_2 - Z C^T w_2:
      the C w_2 terms cancel.
    - N-dot is never formed; N (4.2) itself only for the torques' projection N^T (4.8).
    - Four Cholesky factorisations, each shared by every solve with its matrix: M (Lambda_x^-1 and mu_xn),
      A = J J^T (Z, Z-dot, and w = sqrt(det A) = prod diag(chol A), dw/dq_10 = w tr(A^-1 J dJ^T) =
      w sum((A^-1 J) * dJ) without another solve), Lambda_n (N) and Lambda_x^-1 (Lambda_x): 4 factorisations
      and 10 triangular solves, no LU (the same speed as 1 + 3 LU and 16 solves on an H100, bench/RESULTS.md).

    Lowered for a GPU, its small matrix products are multiply + sum (``core.products``: 1.1x on an H100, and
    float32 instead of cuBLAS's TF32); for a CPU the program is unchanged. ``unrolled_factorisations`` (the
    SAM kinds' ``sim.factorisations = "unrolled"``): off the CPU the Cholesky factorisations and triangular
    solves too are elementwise recurrences instead of cuSOLVER/cuBLAS calls (``products.with_elementwise_linalg``):
    the controller-model teleop step 1.24x faster on an H100 at 65536, its compile 10x longer (bench/RESULTS.md,
    session 29).
    """
    terms = lambda q, qd: _whole_body(mx, sites, q, qd, selection, manipulability_joint)
    return products.dots_as_products_off_cpu(terms, linalg=unrolled_factorisations)(q, qd)


def _whole_body(mx, sites: plant.Sites, q, qd, selection, manipulability_joint: int) -> WholeBody:
    """``whole_body`` as written, with jnp's matrix products."""
    n = q.shape[-1]
    S = jnp.asarray(basis_selection(n) if selection is None else selection, q.dtype)
    kin = rigid_tree.kinematics(mx, q)
    terms = rigid_tree.body_terms(mx, kin)
    M = rigid_tree.mass_matrix(mx, terms)
    J = rigid_tree.site_jacobian(mx, kin, sites.tool)
    A_factor, gram_inv_J = gram(J)  # A = J J^T
    Z = nullspace_basis(J, S, gram_inv_J)
    N, Lambda_n = dynamic_nullspace_map(Z, M)

    bias, twice_C = jax.linearize(lambda v: rigid_tree.bias(mx, kin, terms, v), qd)  # twice_C(w) = 2 C(q, qd) w
    J_dot = rigid_tree.site_jacobian_dot(mx, kin, sites.tool, qd, J)
    e_joint = jnp.zeros_like(q).at[manipulability_joint].set(1.0)
    dJ_dq10 = rigid_tree.site_jacobian_dot(mx, kin, sites.tool, e_joint, J)

    V, V_n = J @ qd, N @ qd
    w1 = Z.T @ V_n
    w2 = qd - w1
    C_qd, C_w1 = 0.5 * jax.vmap(twice_C)(jnp.stack([qd, w1]))  # C qd = c: the bias without gravity
    (twice_Ct_w2,) = jax.linear_transpose(twice_C, qd)(w2)
    gravity = bias - C_qd

    Minv_Jt_C_w1 = jsl.cho_solve(jsl.cho_factor(M), jnp.concatenate([J.T, C_w1[:, None]], axis=1))  # one solve
    Lambda_x_inv = J @ Minv_Jt_C_w1[:, :-1]
    Lambda_x = jsl.cho_solve(jsl.cho_factor(Lambda_x_inv), jnp.eye(6, dtype=q.dtype))
    mu_xn_Vn = Lambda_x @ (J @ Minv_Jt_C_w1[:, -1] - J_dot @ w1)
    mu_nx_V = -nullspace_basis_dot(J, J_dot, S, M @ w2, (A_factor, gram_inv_J)) - Z @ (0.5 * twice_Ct_w2)

    w = jnp.prod(jnp.diagonal(A_factor[0]))  # sqrt(det A), A = L L^T
    dw = w * jnp.sum(gram_inv_J * dJ_dq10)  # d sqrt(det A) = w/2 tr(A^-1 dA) = w tr(A^-1 J dJ^T), A symmetric
    return WholeBody(
        M=M, bias=bias, gravity=gravity, R_world_tool=kin.site_rot[sites.tool], p_world_tool=kin.site_pos[sites.tool],
        J_tool=J, J_tool_dot=J_dot, J_platform=rigid_tree.site_jacobian(mx, kin, sites.platform), Z=Z, N=N,
        Lambda_x=Lambda_x, Lambda_x_inv=Lambda_x_inv, Lambda_n=Lambda_n, V=V, V_n=V_n, mu_xn_Vn=mu_xn_Vn, mu_nx_V=mu_nx_V,
        manipulability=w, manipulability_gradient=dw, damping_force=mx.dof_damping * qd,
    )


class WbcGains(NamedTuple):
    """Gains of (4.16) and (4.19), and the controller structure as numbers (so that the three
    controllers of Table 4.2 share one compilation): ``null_space_projection`` 1 projects tau_n by
    N^T Z (4.8), 0 applies J_2^T F_n directly (controller no. 1, "projector I_13");
    ``coriolis_decoupling`` 1 adds tau_mu (4.9), 0 leaves it out."""

    k_v: jnp.ndarray  # () position stiffness [N/m]
    k_w: jnp.ndarray  # () orientation stiffness [N m/rad]
    K_D: jnp.ndarray  # (6, 6) Cartesian damping on [omega; v]
    K_Pb: jnp.ndarray  # (6, 6) base-joint stiffness
    K_Db: jnp.ndarray  # (6, 6) base-joint damping
    K_m: jnp.ndarray  # () manipulability gain
    K_d10: jnp.ndarray  # () damping of q_10
    null_space_projection: jnp.ndarray  # () 1 or 0
    coriolis_decoupling: jnp.ndarray  # () 1 or 0


def secondary_force(q, qd, manipulability_gradient, gains: WbcGains, arm_joint: int = MANIPULABILITY_JOINT):
    """F_n (4.19): base regulation to q_1-6 = 0 and manipulability ascent on q_10, (7,)."""
    base = -gains.K_Pb @ q[:N_BASE] - gains.K_Db @ qd[:N_BASE]
    arm = gains.K_m * manipulability_gradient - gains.K_d10 * qd[arm_joint]
    return jnp.concatenate([base, arm[None]])


class Torques(NamedTuple):
    tau: jnp.ndarray  # (n,) (4.6), gravity and the nominal joint damping D qd included
    tau_x: jnp.ndarray  # (n,) (4.7)
    tau_n: jnp.ndarray  # (n,) (4.8)
    tau_mu: jnp.ndarray  # (n,) (4.9)


def torques(wb: WholeBody, F_x, F_n, gains: WbcGains, arm_joint: int = MANIPULABILITY_JOINT) -> Torques:
    """tau = tau_x + tau_n + tau_mu + G + D qd (4.6)-(4.9) for a tool-frame wrench F_x and a secondary force F_n.

    D qd compensates the joint damping of the controller's model (0.2 N m s/rad nominal on the arm): the
    rigid-body dynamics (2.27) behind (4.10) have none, and left uncompensated it disturbed the decoupling
    (residuals of 3e-3..2e-2 in the task accelerations). With it the closed loop on the controller's own
    model is decoupled exactly in continuous time (the plant's implicit damping leaves O(dT D) per step);
    a plant whose damping differs (``physics``: ``joint_damping``) sees the difference as a disturbance."""
    n = wb.M.shape[-1]
    J2 = jnp.asarray(secondary_selection(n, arm_joint), wb.M.dtype)
    joint_force = J2.T @ F_n
    projected = wb.N.T @ (wb.Z @ joint_force)  # N^T Z J_2^T F_n (4.8)
    p = gains.null_space_projection
    tau_x = wb.J_tool.T @ F_x
    tau_n = p * projected + (1.0 - p) * joint_force
    tau_mu = gains.coriolis_decoupling * (wb.J_tool.T @ wb.mu_xn_Vn + wb.N.T @ wb.mu_nx_V)
    return Torques(tau=tau_x + tau_n + tau_mu + wb.gravity + wb.damping_force, tau_x=tau_x, tau_n=tau_n, tau_mu=tau_mu)


def tool_acceleration(wb: WholeBody, qd, qdd):
    """The tool-frame twist derivative V-dot = J qdd + J-dot qd."""
    return wb.J_tool @ qdd + wb.J_tool_dot @ qd

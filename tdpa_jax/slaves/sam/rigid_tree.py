"""Rigid-body quantities of a tree of hinge and slide joints, computed directly from an ``mjx.Model``.

The whole-body controller needs, per control step, the tool pose, the site Jacobians, M(q), the bias
c(q, qd) + G(q) (2.27), J-dot and dJ/dq_10. MJX computes them with its general passes (every joint type,
quaternion bookkeeping, the composite-rigid-body and Newton-Euler recursions over tree levels, scatter
and segment sums), a large program for a 13-joint chain. Specialised to hinges and slides, each quantity
is a few small dense products over the bodies, which XLA fuses into one kernel (issue 22 item 2):

- kinematics as MuJoCo's ``mj_kinematics`` (body frame from the parent's, then each joint of the body in
  order: a slide translates along its axis, a hinge rotates about its anchor, both by q - qpos0), with
  rotation matrices instead of quaternions;
- the world Jacobian of a point x on body b (``point_jacobians``): column k is a_k x (x - p_k) for a hinge
  and a_k for a slide (a_k the joint axis, p_k its anchor, both in world), zero unless dof k moves b;
- M = sum_b m_b Jp_b^T Jp_b + Jr_b^T I_b Jr_b + diag(armature) at the centres of mass (2.27);
- the bias as Newton-Euler written with the same Jacobians: c + G = sum_b Jp_b^T m_b (Jp-dot_b qd - g)
  + Jr_b^T (I_b Jr-dot_b qd + omega_b x I_b omega_b), the accelerations at qdd = 0;
- J-dot from the axes' rates a_k-dot = omega x a_k (omega of the frame the axis is fixed in: the joints
  before k) and the points' velocities, as MuJoCo's ``mj_jacDot``; no derivative is taken.

MuJoCo's C functions are the reference (``tests/test_sam_tree.py``: M, the bias, Jacobians, J-dot and poses
to 1e-12 in float64, on the SAM and on a branched model with several joints per body, anchors, ref
positions and rotated inertia frames); MJX stays the plant of ``physics`` and the tests' second oracle.
Model fields the program may batch over (masses, inertias, armature: ``plant.apply_params``) are read
from ``mx`` as arrays; the tree's structure (parents, joint types, addresses) is static.
"""
from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import mujoco
import numpy as np


class Kinematics(NamedTuple):
    """World-frame poses at q (MuJoCo's names in comments)."""

    body_pos: jnp.ndarray  # (nbody, 3) xpos
    body_rot: jnp.ndarray  # (nbody, 3, 3) xmat
    com: jnp.ndarray  # (nbody, 3) xipos
    inertia: jnp.ndarray  # (nbody, 3, 3) the body's rotational inertia about its com, world axes
    axis: jnp.ndarray  # (nv, 3) xaxis per dof
    anchor: jnp.ndarray  # (nv, 3) xanchor per dof
    site_pos: jnp.ndarray  # (nsite, 3) site_xpos
    site_rot: jnp.ndarray  # (nsite, 3, 3) site_xmat


def _structure(mx):
    """Static masks: which dofs move which body (``moves[b, k]``: dof k's body is b or above it), which dofs
    precede dof j on its chain (``precedes[j, k]``: k moves j's body and k < j, as MuJoCo numbers dofs from the
    root), and which dofs are hinges (``hinge[k]``, the rest slides)."""
    parent = np.asarray(mx.body_parentid)
    dof_body = np.asarray(mx.dof_bodyid)
    nbody, nv = parent.shape[0], dof_body.shape[0]
    ancestors = np.zeros((nbody, nbody), bool)  # ancestors[b, a]: a is b or above it
    for b in range(nbody):
        a = b
        ancestors[b, a] = True
        while a > 0:
            a = int(parent[a])
            ancestors[b, a] = True
    moves = ancestors[:, dof_body]
    precedes = moves[dof_body] & (np.arange(nv)[None, :] < np.arange(nv)[:, None])
    hinge = np.asarray(mx.jnt_type)[np.asarray(mx.dof_jntid)] == int(mujoco.mjtJoint.mjJNT_HINGE)
    return moves, precedes, hinge


def quat_to_mat(quat):
    """(3, 3) rotation of a unit quaternion [w, x, y, z] (MuJoCo's convention)."""
    w, x, y, z = quat[0], quat[1], quat[2], quat[3]
    return jnp.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def _axis_angle(axis, angle):
    """Rodrigues: the rotation by ``angle`` about the unit vector ``axis``."""
    K = jnp.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]], dtype=angle.dtype)
    return jnp.eye(3, dtype=angle.dtype) + jnp.sin(angle) * K + (1.0 - jnp.cos(angle)) * (K @ K)


def kinematics(mx, q) -> Kinematics:
    """Poses at q, in MuJoCo's order of operations (``mj_kinematics``; see the module docstring)."""
    dtype = q.dtype
    cast = lambda name: jnp.asarray(getattr(mx, name), dtype)  # noqa: E731
    body_pos, body_quat, jnt_pos, jnt_axis, qpos0 = (cast(n) for n in ("body_pos", "body_quat", "jnt_pos", "jnt_axis", "qpos0"))
    parent, jnt_adr, jnt_num = (np.asarray(getattr(mx, n)) for n in ("body_parentid", "body_jntadr", "body_jntnum"))
    jnt_type, jnt_qposadr, jnt_dofadr = (np.asarray(getattr(mx, n)) for n in ("jnt_type", "jnt_qposadr", "jnt_dofadr"))
    nbody = parent.shape[0]
    positions, rotations = [jnp.zeros(3, dtype)], [jnp.eye(3, dtype=dtype)]
    axes, anchors = {}, {}
    for b in range(1, nbody):
        R = rotations[parent[b]] @ quat_to_mat(body_quat[b])
        p = positions[parent[b]] + rotations[parent[b]] @ body_pos[b]
        for j in range(jnt_adr[b], jnt_adr[b] + jnt_num[b]):
            axis, anchor = R @ jnt_axis[j], p + R @ jnt_pos[j]
            axes[jnt_dofadr[j]], anchors[jnt_dofadr[j]] = axis, anchor
            angle = q[jnt_qposadr[j]] - qpos0[jnt_qposadr[j]]
            if jnt_type[j] == mujoco.mjtJoint.mjJNT_SLIDE:
                p = p + axis * angle
            else:
                R = R @ _axis_angle(jnt_axis[j], angle)
                p = anchor - R @ jnt_pos[j]
        positions.append(p)
        rotations.append(R)
    xpos, xmat = jnp.stack(positions), jnp.stack(rotations)
    inertia_rot = xmat @ jnp.stack([quat_to_mat(quat) for quat in cast("body_iquat")])
    principal = jnp.asarray(mx.body_inertia, dtype)
    site_body = np.asarray(mx.site_bodyid)
    site_quat = cast("site_quat")
    nv = len(axes)
    return Kinematics(
        body_pos=xpos, body_rot=xmat, com=xpos + jnp.einsum("bij,bj->bi", xmat, cast("body_ipos")),
        inertia=jnp.einsum("bij,bj,bkj->bik", inertia_rot, principal, inertia_rot),
        axis=jnp.stack([axes[k] for k in range(nv)]), anchor=jnp.stack([anchors[k] for k in range(nv)]),
        site_pos=xpos[site_body] + jnp.einsum("sij,sj->si", xmat[site_body], cast("site_pos")),
        site_rot=xmat[site_body] @ jnp.stack([quat_to_mat(quat) for quat in site_quat]) if site_quat.shape[0] else xmat[:0],
    )


def _linear_columns(kin: Kinematics, hinge, points):
    """Every dof's linear Jacobian column at each point, unmasked, (npoint, nv, 3): a_k x (x - p_k) for a
    hinge, a_k for a slide."""
    hinge_f = jnp.asarray(hinge, points.dtype)[:, None]
    lever = points[:, None, :] - kin.anchor[None]
    return hinge_f * jnp.cross(kin.axis[None], lever) + (1.0 - hinge_f) * kin.axis[None]


def point_jacobians(mx, kin: Kinematics, points, bodies):
    """World Jacobians of points fixed to bodies: (jacp, jacr), each (npoint, 3, nv) (``mj_jac``)."""
    moves, _, hinge = _structure(mx)
    mask = jnp.asarray(moves[np.asarray(bodies)], points.dtype)[:, None, :]
    hinge_f = jnp.asarray(hinge, points.dtype)[:, None]
    linear = _linear_columns(kin, hinge, points)
    angular = jnp.broadcast_to(hinge_f * kin.axis, linear.shape)
    return mask * jnp.swapaxes(linear, 1, 2), mask * jnp.swapaxes(angular, 1, 2)


def _axis_rates(mx, kin: Kinematics, qd):
    """Per dof, a_k-dot = omega x a_k and the anchor's velocity, both of the frame the joint is fixed in (the
    joints before k on its chain), (nv, 3) each."""
    _, precedes, hinge = _structure(mx)
    precedes = jnp.asarray(precedes, qd.dtype)
    hinge_f = jnp.asarray(hinge, qd.dtype)[:, None]
    frame_omega = precedes @ (hinge_f * kin.axis * qd[:, None])
    anchor_velocity = jnp.einsum("jk,jkc,k->jc", precedes, _linear_columns(kin, hinge, kin.anchor), qd)
    return jnp.cross(frame_omega, kin.axis), anchor_velocity


def point_jacobian_dots(mx, kin: Kinematics, points, bodies, qd, jacp):
    """d/dt of ``point_jacobians`` along qd: (jacp-dot, jacr-dot), each (npoint, 3, nv) (``mj_jacDot``).

    Column k on a hinge: a_k-dot x (x - p_k) + a_k x (x-dot - p_k-dot), angular a_k-dot; on a slide a_k-dot.
    Linear in qd: with qd = e_k it is dJ/dq_k."""
    moves, _, hinge = _structure(mx)
    mask = jnp.asarray(moves[np.asarray(bodies)], qd.dtype)[:, None, :]
    axis_dot, anchor_velocity = _axis_rates(mx, kin, qd)
    point_velocity = jacp @ qd  # (npoint, 3)
    hinge_f = jnp.asarray(hinge, qd.dtype)[:, None]
    lever = points[:, None, :] - kin.anchor[None]
    lever_rate = point_velocity[:, None, :] - anchor_velocity[None]
    linear = hinge_f * (jnp.cross(axis_dot[None], lever) + jnp.cross(kin.axis[None], lever_rate)) + (1.0 - hinge_f) * axis_dot[None]
    angular = jnp.broadcast_to(hinge_f * axis_dot, linear.shape)
    return mask * jnp.swapaxes(linear, 1, 2), mask * jnp.swapaxes(angular, 1, 2)


class BodyTerms(NamedTuple):
    """What M and the bias need of every body, at q."""

    jacp: jnp.ndarray  # (nbody, 3, nv) at the centre of mass
    jacr: jnp.ndarray  # (nbody, 3, nv)
    mass: jnp.ndarray  # (nbody,)
    inertia: jnp.ndarray  # (nbody, 3, 3) world axes


def body_terms(mx, kin: Kinematics) -> BodyTerms:
    jacp, jacr = point_jacobians(mx, kin, kin.com, np.arange(kin.com.shape[0]))
    return BodyTerms(jacp, jacr, jnp.asarray(mx.body_mass, kin.com.dtype), kin.inertia)


def mass_matrix(mx, terms: BodyTerms):
    """M(q) (nv, nv) with the armature on the diagonal (``mj_fullM`` after ``mj_crb``)."""
    translational = jnp.einsum("b,bik,bil->kl", terms.mass, terms.jacp, terms.jacp)
    rotational = jnp.einsum("bik,bij,bjl->kl", terms.jacr, terms.inertia, terms.jacr)
    return translational + rotational + jnp.diag(jnp.asarray(mx.dof_armature, terms.mass.dtype))


def bias(mx, kin: Kinematics, terms: BodyTerms, qd):
    """c(q, qd) + G(q) (nv,), MuJoCo's ``qfrc_bias`` (Newton-Euler at qdd = 0; see the module docstring)."""
    bodies = np.arange(kin.com.shape[0])
    jacp_dot, jacr_dot = point_jacobian_dots(mx, kin, kin.com, bodies, qd, terms.jacp)
    gravity = jnp.asarray(mx.opt.gravity, qd.dtype)
    omega = terms.jacr @ qd  # (nbody, 3)
    spin = jnp.einsum("bij,bj->bi", terms.inertia, omega)
    force = terms.mass[:, None] * (jacp_dot @ qd - gravity)
    torque = jnp.einsum("bij,bj->bi", terms.inertia, jacr_dot @ qd) + jnp.cross(omega, spin)
    return jnp.einsum("bik,bi->k", terms.jacp, force) + jnp.einsum("bik,bi->k", terms.jacr, torque)


def site_jacobian(mx, kin: Kinematics, site: int):
    """The body Jacobian (6, nv) of a site: [R^T jacr; R^T jacp], twists [omega; v] in the site frame (2.25)."""
    R = kin.site_rot[site]
    jacp, jacr = point_jacobians(mx, kin, kin.site_pos[site][None], [int(np.asarray(mx.site_bodyid)[site])])
    return jnp.concatenate([R.T @ jacr[0], R.T @ jacp[0]], axis=0)


def site_jacobian_dot(mx, kin: Kinematics, site: int, qd, J_site):
    """d/dt ``site_jacobian`` along qd (6, nv); with qd = e_k, dJ/dq_k. The site frame adds R-dot^T = -[omega]x R^T
    (omega the site's angular velocity in its own frame)."""
    R = kin.site_rot[site]
    point, body = kin.site_pos[site][None], [int(np.asarray(mx.site_bodyid)[site])]
    jacp = (R @ J_site[3:])[None]  # the world Jacobian back from the site frame
    jacp_dot, jacr_dot = point_jacobian_dots(mx, kin, point, body, qd, jacp)
    world_dot = jnp.concatenate([R.T @ jacr_dot[0], R.T @ jacp_dot[0]], axis=0)
    omega = J_site[:3] @ qd
    return world_dot - jnp.concatenate([jnp.cross(omega, J_site[:3].T).T, jnp.cross(omega, J_site[3:].T).T], axis=0)

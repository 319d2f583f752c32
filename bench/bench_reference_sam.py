"""tdpa_jax against a straightforward reference of the SAM teleoperation loop on this CPU (issue 9 (e)).

The reference is written from the thesis's equations, not from tdpa_jax's code: the ch5-sam-teleop cases
(coupled TDPA, constant delays, no loss) tiled over a batch, the TDPA and SE(3) parts in NumPy vectorised
over the batch, the SAM in MuJoCo's C API (the `mujoco` package), one `MjData` per scenario:

- the plant is MuJoCo itself: `mj_step` (Euler, implicit joint damping) with the controller's torques in
  `qfrc_applied` (tdpa_jax integrates its own semi-implicit Euler from MJX's M and bias). The arm's joint
  limits stay on, and the script counts the steps where MuJoCo had a constraint row (tdpa_jax has none);
- M from `mj_fullM`, the bias and G from `mj_rne`, J from `mj_jacSite`, J-dot and dJ/dq_10 from
  `mj_jacDot`, the whole Coriolis matrix C(q, qd) column by column from `mj_rne` (c is quadratic in qd, so
  C e_j = (c(qd + e_j) - c(qd - e_j)) / 4 exactly), and M-dot = C + C^T;
- the whole-body controller by its definitions: Jbar = [J; N] (4.1), N (4.2) with Z = S (I - J^+ J)
  (Z is not unique, (4.2) leaves it open; the torques do not depend on it) and Z-dot, N-dot in closed
  form, Lambda = (Jbar M^-1 Jbar^T)^-1 (4.3), mu = Lambda (Jbar M^-1 C - Jbar-dot) Jbar^-1 (4.4) as full
  13 x 13 matrices, tau (4.6)-(4.9), F_n (4.19), the thrusts (4.11);
- the loop of chapter 5: master device, operator impedance, the channel as per-step histories, the
  coupled PO-PC (3.17)-(3.24) with the master inertia and Lambda_x^-1 (3.21), the SE(3) compensator
  (3.36)-(3.40), the slave PD (4.16), the references (3.34)-(3.35).

It cross-checks every recorded quantity step by step against tdpa_jax (float64 both), then times both on
the same batch and horizon (both record every step).

    python bench/bench_reference_sam.py [--batch 64] [--seconds 3] [--json OUT.json]
    python bench/bench_reference_sam.py --components    # the controller's quantities alone, one random state
"""
from __future__ import annotations

import argparse
import json
import os
import time

parser = argparse.ArgumentParser()
parser.add_argument("--batch", type=int, default=64)
parser.add_argument("--seconds", type=float, default=3.0)
parser.add_argument("--q0-noise", type=float, default=0.02, help="std of a per-scenario offset of q0 [rad, m]")
parser.add_argument("--components", action="store_true",
                    help="only compare the reference's controller quantities with wbc.whole_body at a random (q, qd)")
parser.add_argument("--json", default=None)
args = parser.parse_args()
os.environ.setdefault("JAX_ENABLE_X64", "1")
from tdpa_jax.cli import cpu_mjx_xla_flags  # noqa: E402  (imports no jax)

os.environ["XLA_FLAGS"] = cpu_mjx_xla_flags(os.environ.get("XLA_FLAGS", ""))  # MJX on XLA:CPU, as the CLI does

import jax  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from tdpa_jax import kinds
from tdpa_jax.loops import se3_teleop  # noqa: E402
from tdpa_jax.slaves.sam import physics, plant, teleop
from tdpa_jax.kinds import sam_teleop_study  # noqa: E402

study = kinds.resolve_study("ch5-sam-teleop")
# the reference integrates the controller's model with mj_step: the controller-model plant
study = study.model_copy(update={"sim": study.sim.model_copy(update={"duration": args.seconds, "plant": "controller-model"})})
batches, models = sam_teleop_study.build(study)
model = models.controller
assert len(batches) == 1, "all ch5-sam-teleop cases are one coupled group"
_, base, base_axes, cfg = next(iter(batches.values()))
cfg = cfg._replace(record_every=1)
steps, n_cases = cfg.steps, len(study.cases)
idx = np.arange(args.batch) % n_cases
host = jax.tree.map(lambda x, a: np.asarray(x)[idx] if a == 0 else np.broadcast_to(np.asarray(x), (args.batch,) + np.shape(x)).copy(),
                    base, base_axes)
rng = np.random.default_rng(0)
host = host._replace(slave=host.slave._replace(q0=host.slave.q0 + args.q0_noise * rng.normal(size=host.slave.q0.shape)))
p = host
for ch in (p.forward, p.backward):
    assert np.all(ch.jitter_steps == 0) and np.all(ch.delay_trace == 0), "the reference has constant delays"
    assert np.all(ch.loss_good == 0) and np.all(ch.loss_bad == 0), "the reference has no loss"
assert np.all(p.wall.stiffness == 0), "no wall, as ch5"
assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER and np.isclose(model.opt.timestep, cfg.dt)

# ----------------------------------------------------------------------------- SO(3) / SE(3), batched NumPy


def hat(w):
    z = np.zeros(w.shape[:-1])
    return np.stack([np.stack([z, -w[..., 2], w[..., 1]], -1), np.stack([w[..., 2], z, -w[..., 0]], -1),
                     np.stack([-w[..., 1], w[..., 0], z], -1)], -2)


def vee(W):
    return np.stack([W[..., 2, 1], W[..., 0, 2], W[..., 1, 0]], -1)


def _coefficients(phi):
    """sin t / t, (1 - cos t) / t^2, (t - sin t) / t^3 (2.7)-(2.10), Taylor below t = 1e-4."""
    t2 = np.sum(phi * phi, -1)
    t = np.sqrt(t2)
    small = t < 1e-4
    ts = np.where(small, 1.0, t)
    a = np.where(small, 1 - t2 / 6 + t2 ** 2 / 120, np.sin(ts) / ts)
    b = np.where(small, 0.5 - t2 / 24 + t2 ** 2 / 720, (1 - np.cos(ts)) / ts ** 2)
    c = np.where(small, 1 / 6 - t2 / 120 + t2 ** 2 / 5040, (ts - np.sin(ts)) / ts ** 3)
    return a[..., None, None], b[..., None, None], c[..., None, None]


def so3_exp(phi):
    a, b, _ = _coefficients(phi)
    P = hat(phi)
    return np.eye(3) + a * P + b * P @ P


def left_jacobian(phi):
    _, b, c = _coefficients(phi)
    P = hat(phi)
    return np.eye(3) + b * P + c * P @ P


def so3_log(R):
    """phi with exp(phi) = R; angles below 3 rad only (the reference's runs stay far from pi)."""
    s = 0.5 * vee(R - np.swapaxes(R, -1, -2))
    angle = np.arctan2(np.linalg.norm(s, axis=-1), 0.5 * (np.trace(R, axis1=-2, axis2=-1) - 1))
    assert np.all(angle < 3.0)
    ratio = np.where(angle < 1e-4, 1 + angle ** 2 / 6 + 7 * angle ** 4 / 360, angle / np.sin(np.maximum(angle, 1e-300)))
    return ratio[..., None] * s


def mv(A, x):
    return np.einsum("...ij,...j->...i", A, x)


def T(A):
    return np.swapaxes(A, -1, -2)


def exp_body(R, p, V, dt):
    """g exp(V dt) (2.8), (2.23)."""
    phi, q = V[..., :3] * dt, V[..., 3:] * dt
    return R @ so3_exp(phi), p + mv(R, mv(left_jacobian(phi), q))


def adjoint(R, p):
    """Ad_g (2.19) on [omega; v]."""
    top = np.concatenate([R, np.zeros_like(R)], -1)
    return np.concatenate([top, np.concatenate([hat(p) @ R, R], -1)], -2)


def relative(Ra, pa, Rb, pb):
    """a^-1 b."""
    return T(Ra) @ Rb, mv(T(Ra), pb - pa)


def pd_wrench(Rd, pd, Vd, Rt, pt, Vt, k_v, k_w, K_D):
    """(4.14)-(4.16) in the tool frame."""
    R_dt, p_dt = relative(Rd, pd, Rt, pt)
    R_td, p_td = relative(R_dt, p_dt, np.eye(3), np.zeros(3))
    V_err = Vt - mv(adjoint(R_td, p_td), Vd)
    stiff = np.concatenate([k_w[:, None] * so3_log(R_dt), k_v[:, None] * mv(T(R_dt), p_dt)], -1)
    return -stiff - mv(K_D, V_err)


def min_jerk(times, values, t):
    """Value and time derivative of the quintic blends through waypoints (each scenario its own)."""
    B = times.shape[0]
    seg = np.clip(np.array([np.searchsorted(times[i], t, side="right") - 1 for i in range(B)]), 0, times.shape[1] - 2)
    rows = np.arange(B)
    t0, t1 = times[rows, seg], times[rows, seg + 1]
    s = np.clip((t - t0) / (t1 - t0), 0.0, 1.0)
    inside = (t > t0) & (t < t1)
    blend = s ** 3 * (10 - 15 * s + 6 * s ** 2)
    rate = np.where(inside, 30 * s ** 2 * (1 - s) ** 2 / (t1 - t0), 0.0)
    dv = values[rows, seg + 1] - values[rows, seg]
    return values[rows, seg] + dv * blend[:, None], dv * rate[:, None]


def operator_wrench(t, R0, p0, Rm, pm, Vm, op):
    dp, dp_dot = min_jerk(op.reference.times, op.reference.translations, t)
    dr, dr_dot = min_jerk(op.reference.times, op.reference.rotations, t)
    R_ref = so3_exp(dr) @ R0
    omega_world = mv(left_jacobian(dr), dr_dot)  # d/dt exp(dr) = hat(A(dr) dr') exp(dr)
    V_ref = np.concatenate([mv(T(R_ref), omega_world), mv(T(R_ref), dp_dot)], -1)
    return pd_wrench(R_ref, p0 + dp, V_ref, Rm, pm, Vm, op.k_v, op.k_w, op.K_D)


# ----------------------------------------------------------------------------- the SAM through MuJoCo's C API

TOOL = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "tool")
PLATFORM = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "platform")
NV, Q10 = model.nv, 9
S = np.eye(NV)[6:]  # the coordinates whose projection spans the null space (the arm)
J2 = np.eye(NV)[[0, 1, 2, 3, 4, 5, Q10]]  # (4.18)


def body_jacobian(d, site, jacp, jacr):
    mujoco.mj_jacSite(model, d, jacp, jacr, site)
    R = d.site_xmat[site].reshape(3, 3)
    return np.vstack([R.T @ jacr, R.T @ jacp]), R


def body_jacobian_rate(d, site, J_body, R, direction):
    """d/dt of [R^T jacr; R^T jacp] along qvel = direction (MjData's cvel must be at that qvel)."""
    jdp, jdr = np.zeros((3, NV)), np.zeros((3, NV))
    mujoco.mj_jacDot(model, d, jdp, jdr, d.site_xpos[site], model.site_bodyid[site])
    w = hat((J_body[:3] @ direction)[None])[0]  # body angular velocity: d/dt R^T = -hat(w) R^T
    return np.vstack([R.T @ jdr - w @ J_body[:3], R.T @ jdp - w @ J_body[3:]])


def bias_at(d, v, out):
    d.qvel[:] = v
    mujoco.mj_comVel(model, d)
    mujoco.mj_rne(model, d, 0, out)


def sense(d):
    """Everything the controller needs at the MjData's (qpos, qvel), per scenario; leaves qpos and qvel as found."""
    q, qd = d.qpos.copy(), d.qvel.copy()
    mujoco.mj_fwdPosition(model, d)
    M = np.zeros((NV, NV))
    mujoco.mj_fullM(model, d, M)
    jacp, jacr = np.zeros((3, NV)), np.zeros((3, NV))
    J, R = body_jacobian(d, TOOL, jacp, jacr)
    J_platform, _ = body_jacobian(d, PLATFORM, np.zeros((3, NV)), np.zeros((3, NV)))
    p_tool = d.site_xpos[TOOL].copy()
    bias, G, plus, minus = (np.zeros(NV) for _ in range(4))
    C = np.zeros((NV, NV))
    for j in range(NV):
        e = np.zeros(NV)
        e[j] = 1.0
        bias_at(d, qd + e, plus)
        bias_at(d, qd - e, minus)
        C[:, j] = 0.25 * (plus - minus)
    bias_at(d, np.zeros(NV), G)
    e10 = np.zeros(NV)
    e10[Q10] = 1.0
    d.qvel[:] = e10
    mujoco.mj_comVel(model, d)
    dJ_dq10 = body_jacobian_rate(d, TOOL, J, R, e10)
    bias_at(d, qd, bias)  # leaves qvel = qd and cvel at qd
    J_dot = body_jacobian_rate(d, TOOL, J, R, qd)
    return dict(M=M, bias=bias, G=G, C=C, J=J, J_dot=J_dot, dJ_dq10=dJ_dq10, J_platform=J_platform, R=R.copy(),
                p=p_tool, q=q, qd=qd)


def whole_body_torques(s, F_x, gains):
    """tau (4.6)-(4.9) with F_n (4.19), batched over scenarios; s holds stacked ``sense`` dicts."""
    M, C, J, Jd, q, qd = s["M"], s["C"], s["J"], s["J_dot"], s["q"], s["qd"]
    JJt = J @ T(J)
    A = np.linalg.inv(JJt)
    A_dot = -A @ (Jd @ T(J) + J @ T(Jd)) @ A
    P = np.eye(NV) - T(J) @ A @ J
    P_dot = -(T(Jd) @ A @ J + T(J) @ A_dot @ J + T(J) @ A @ Jd)
    Z, Z_dot = S @ P, S @ P_dot
    M_dot = C + T(C)
    Bn = Z @ M @ T(Z)
    N = np.linalg.solve(Bn, Z @ M)  # (4.2)
    Bn_dot = Z_dot @ M @ T(Z) + Z @ M_dot @ T(Z) + Z @ M @ T(Z_dot)
    N_dot = np.linalg.solve(Bn, Z_dot @ M + Z @ M_dot - Bn_dot @ N)
    Jbar, Jbar_dot = np.concatenate([J, N], -2), np.concatenate([Jd, N_dot], -2)  # (4.1)
    M_inv = np.linalg.inv(M)
    Lam = np.linalg.inv(Jbar @ M_inv @ T(Jbar))  # (4.3)
    mu = Lam @ (Jbar @ M_inv @ C - Jbar_dot) @ np.linalg.inv(Jbar)  # (4.4)
    V, V_n = mv(J, qd), mv(N, qd)
    off_diagonal = np.concatenate([mv(mu[:, :6, 6:], V_n), mv(mu[:, 6:, :6], V)], -1)
    tau_mu = mv(T(Jbar), off_diagonal)  # (4.9)
    w = np.sqrt(np.linalg.det(JJt))  # (4.17)
    dA = s["dJ_dq10"] @ T(J) + J @ T(s["dJ_dq10"])
    dw = 0.5 * w * np.trace(A @ dA, axis1=-2, axis2=-1)  # d sqrt(det A) = w/2 tr(A^-1 dA)
    F_n = np.concatenate([-mv(gains.K_Pb, q[:, :6]) - mv(gains.K_Db, qd[:, :6]),
                          (gains.K_m * dw - gains.K_d10 * qd[:, Q10])[:, None]], -1)  # (4.19)
    tau_n_projected = mv(T(N) @ Z @ T(J2), F_n)  # (4.8)
    tau_n_direct = mv(np.broadcast_to(T(J2), (len(q), NV, 7)), F_n)
    proj = gains.null_space_projection[:, None]
    tau = (mv(T(J), F_x) + proj * tau_n_projected + (1 - proj) * tau_n_direct
           + gains.coriolis_decoupling[:, None] * tau_mu + s["G"]  # (4.6), (4.7)
           + model.dof_damping * s["qd"])  # the model's joint damping, compensated (not in (2.27))
    return tau, J @ M_inv @ T(J), np.max(np.abs(Lam[:, :6, 6:]))


def reference(p, steps, datas):
    """The loop of se3_teleop / chapter 5 over the batch; returns per-step records and the final q."""
    B, dt = len(datas), cfg.dt
    df, db = p.forward.delay_steps, p.backward.delay_steps
    rows = np.arange(B)

    def delayed(hist, k, d):
        i = k - d
        return np.where((i >= 0).reshape((B,) + (1,) * (hist.ndim - 2)), hist[np.maximum(i, 0), rows], 0.0)

    first = [sense(d) for d in datas]
    R0, p0 = np.stack([s["R"] for s in first]), np.stack([s["p"] for s in first])
    Rm, pm, Vm = R0.copy(), p0.copy(), np.zeros((B, 6))
    R_ref, p_ref, V_ref = R0.copy(), p0.copy(), np.zeros((B, 6))
    R_del, p_del = R0.copy(), p0.copy()
    e_m = {k: np.zeros(B) for k in ("in", "out", "pc")}
    e_s = {k: np.zeros(B) for k in ("in", "out", "pc")}
    v_hist, f_hist = np.zeros((steps, B, 6)), np.zeros((steps, B, 6))
    em_hist, es_hist = np.zeros((steps, B)), np.zeros((steps, B))
    tiny, eps = np.sqrt(np.finfo(float).tiny), np.finfo(float).eps
    pd, gains = p.slave_pd, p.slave.wbc
    B_pinv, u_max = p.slave.thrust_pinv, p.slave.u_max
    rec = {k: [] for k in ("p_slave", "p_master", "p_ref", "wrench_master", "wrench_slave", "energy_in_master",
                           "energy_out_master", "energy_pc_master", "energy_in_slave", "energy_out_slave",
                           "energy_pc_slave", "pos_drift", "rot_drift")}
    feasible, constrained, block_coupling = np.zeros(B), np.zeros(B), 0.0
    for k in range(steps):
        s = first if k == 0 else [sense(d) for d in datas]
        s = {key: np.stack([si[key] for si in s]) for key in s[0]}
        Rt, pt = s["R"], s["p"]
        Vt = mv(s["J"], s["qd"])
        # 1. samples: F_s toward the reference (4.16); the master twist
        F_s = pd_wrench(R_ref, p_ref, pd.twist_feedforward[:, None] * V_ref, Rt, pt, Vt, pd.k_v, pd.k_w, pd.K_D)
        # the slave port in D: F_s as the wrench on D (power-preserving: F_D . V_D = F_s . V_T), returned to
        # D~ by the transpose of the twist map D~ -> D (3.37)
        R_dt, p_dt = relative(R_ref, p_ref, Rt, pt)
        Ad_dt = adjoint(R_dt, p_dt)
        F_D = mv(T(np.linalg.inv(Ad_dt)), F_s)
        R_E, p_E = relative(R_del, p_del, R_ref, p_ref)
        Ad_e_inv = np.linalg.inv(adjoint(R_E, p_E))
        v_hist[k], f_hist[k] = Vm, mv(T(Ad_e_inv), F_D)
        v_del, f_hat = delayed(v_hist, k, df), delayed(f_hist, k, db)
        # 2. ports, the compensator (3.36)-(3.40) in D~, mapped into D (3.37)
        power_m = np.sum(f_hat * Vm, -1)
        e_m["in"] += dt * np.maximum(power_m, 0)
        e_m["out"] += dt * np.maximum(-power_m, 0)
        omega_ad = -p.k_rot[:, None] * so3_log(R_E) / dt
        A_inv_T = T(np.linalg.inv(left_jacobian(omega_ad * dt)))
        v_ad = -mv(A_inv_T, mv(p.K_trans, p_E)) / dt
        v_in = mv(Ad_e_inv, v_del + np.concatenate([omega_ad, v_ad], -1))
        power_s = -np.sum(F_D * v_in, -1)
        e_s["in"] += dt * np.maximum(power_s, 0)
        e_s["out"] += dt * np.maximum(-power_s, 0)
        # 3. energies through the channel
        em_hist[k], es_hist[k] = e_m["in"], e_s["in"]
        em_rx, es_rx = delayed(em_hist, k, df), delayed(es_hist, k, db)
        # 4. coupled PCs (3.17)-(3.24); deficits below the library's rounding tolerance pass
        tol = 0.25 * np.maximum(1e-9, 64 * eps * (em_rx + es_rx))
        tau, Lam_x_inv, coupling = whole_body_torques(s, F_s, gains)
        block_coupling = max(block_coupling, coupling)

        def pc(W, x, metric):
            mx = mv(metric, x)
            n = np.sum(x * mx, -1)
            on = (W < -tol) & (n > tiny)
            d = np.where(on, -W / (dt * np.where(on, n, 1.0)), 0.0)
            return d[:, None] * mx, dt * d * n

        corr_m, diss_m = pc(es_rx - e_m["out"] + e_m["pc"], Vm, p.master.inertia)
        corr_s, diss_s = pc(em_rx - e_s["out"] + e_s["pc"], F_D, Ad_dt @ Lam_x_inv @ T(Ad_dt))
        e_m["pc"] += diss_m
        e_s["pc"] += diss_s
        wrench_master = -f_hat - corr_m
        V_ref = v_in - corr_s
        # 5. references (3.34)-(3.35), drift (3.36)
        R_ref, p_ref = exp_body(R_ref, p_ref, V_ref, dt)
        R_del, p_del = exp_body(R_del, p_del, v_del, dt)
        R_E, p_E = relative(R_del, p_del, R_ref, p_ref)
        # 6. physics: master (implicit damping, then SE(3)); the SAM by mj_step with tau in qfrc_applied
        F_op = operator_wrench(k * dt, R0, p0, Rm, pm, Vm, p.operator)
        lhs = p.master.inertia + dt * p.master.damping
        Vm = np.linalg.solve(lhs, (mv(p.master.inertia, Vm) + dt * (F_op + wrench_master))[..., None])[..., 0]
        Rm, pm = exp_body(Rm, pm, Vm, dt)
        u = mv(B_pinv, np.linalg.solve(T(s["J_platform"][:, :, :6]), tau[:, :6][..., None])[..., 0])  # (4.11)
        feasible += np.all((u >= 0) & (u <= u_max[:, None]), -1)
        for i, d in enumerate(datas):
            d.qfrc_applied[:] = tau[i]  # qpos, qvel are as ``sense`` found them
            mujoco.mj_step(model, d)
            constrained[i] += d.nefc > 0
        for key, value in (("p_slave", pt), ("p_master", pm), ("p_ref", p_ref), ("wrench_master", wrench_master),
                           ("wrench_slave", F_s), ("energy_in_master", e_m["in"]), ("energy_out_master", e_m["out"]),
                           ("energy_pc_master", e_m["pc"]), ("energy_in_slave", e_s["in"]),
                           ("energy_out_slave", e_s["out"]), ("energy_pc_slave", e_s["pc"]),
                           ("pos_drift", np.linalg.norm(p_E, axis=-1)), ("rot_drift", np.linalg.norm(so3_log(R_E), axis=-1))):
            rec[key].append(np.array(value))
    out = {k: np.stack(v, 1) for k, v in rec.items()}
    out["q_final"] = np.stack([d.qpos.copy() for d in datas])
    return out, feasible / steps, constrained, block_coupling


def fresh_datas(q0):
    datas = []
    for q in q0:
        d = mujoco.MjData(model)
        d.qpos[:] = q
        datas.append(d)
    return datas


def component_check(seed=1):
    """Max |reference - tdpa_jax| of M, bias, G, J, J-dot, J_platform, the tool pose, Lambda_x^-1 and tau at a
    random (q, qd) and tool wrench (tau with the full-matrix mu of (4.4) against wbc's product form)."""
    from tdpa_jax.slaves.sam import wbc

    gains = jax.tree.map(lambda x: np.asarray(x)[0], p.slave.wbc)
    rng = np.random.default_rng(seed)
    q, qd, F_x = np.asarray(model.key_qpos[0]) + 0.2 * rng.normal(size=NV), 0.5 * rng.normal(size=NV), 10 * rng.normal(size=6)
    d = mujoco.MjData(model)
    d.qpos[:], d.qvel[:] = q, qd
    s = sense(d)
    mx, sites = plant.put(model)
    wb = jax.jit(lambda q, qd: wbc.whole_body(mx, sites, q, qd))(q, qd)
    tau_jax = wbc.torques(wb, F_x, wbc.secondary_force(q, qd, wb.manipulability_gradient, gains), gains).tau
    tau, Lam_x_inv, _ = whole_body_torques({k: v[None] for k, v in s.items()}, F_x[None],
                                           jax.tree.map(lambda x: np.asarray(x)[None], gains))
    pairs = {"M": (s["M"], wb.M), "bias": (s["bias"], wb.bias), "G": (s["G"], wb.gravity), "J": (s["J"], wb.J_tool),
             "J_dot": (s["J_dot"], wb.J_tool_dot), "J_platform": (s["J_platform"], wb.J_platform),
             "R_tool": (s["R"], wb.R_world_tool), "p_tool": (s["p"], wb.p_world_tool),
             "Lambda_x_inv": (Lam_x_inv[0], wb.Lambda_x_inv), "tau": (tau[0], tau_jax)}
    return {k: {"max_abs_difference": float(np.max(np.abs(np.asarray(a) - np.asarray(b)))),
                "max_abs_value": float(np.max(np.abs(np.asarray(b))))} for k, (a, b) in pairs.items()}


if args.components:
    check = component_check()
    for name, row in check.items():
        print(f"{name:13s} max |reference - tdpa_jax| {row['max_abs_difference']:.2g} (values up to {row['max_abs_value']:.3g})")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"jax": jax.__version__, "mujoco": mujoco.__version__, "components": check}, f, indent=2)
    raise SystemExit(0)


def tdpa(params):
    state, summary, records = se3_teleop.rollout(teleop.make_slave(physics.put(models))(params), cfg, params)
    return state.slave.q, summary.slave_feasible_fraction, records


jparams = jax.tree.map(lambda x: jax.numpy.asarray(x, jax.numpy.float64) if np.issubdtype(np.asarray(x).dtype, np.floating)
                       else jax.numpy.asarray(x), host)
fn = jax.jit(jax.vmap(tdpa))
t0 = time.perf_counter()
compiled = fn.lower(jparams).compile()
t_compile = time.perf_counter() - t0
jax.block_until_ready(compiled(jparams))
times = []
for _ in range(2):
    t0 = time.perf_counter()
    q_jax, feasible_jax, records = jax.block_until_ready(compiled(jparams))
    times.append(time.perf_counter() - t0)
t_jax = float(np.median(times))

t0 = time.perf_counter()
ref, feasible_ref, constrained, block_coupling = reference(p, steps, fresh_datas(p.slave.q0))
t_ref = time.perf_counter() - t0

jax_rec = {k: np.asarray(getattr(records, k)) for k in ref if k != "q_final"}
jax_rec["q_final"] = np.asarray(q_jax)


def max_difference(upto):
    return {k: float(np.max(np.abs(jax_rec[k][:, :upto] - ref[k][:, :upto]))) if k != "q_final"
            else float(np.max(np.abs(jax_rec[k] - ref[k]))) for k in ref}


horizons = sorted({min(h, steps) for h in (500, 1000, 2000, steps)})
by_horizon = {h: {k: v for k, v in max_difference(h).items() if k != "q_final"} for h in horizons}
full = max_difference(steps)


def position_gap(a, b):
    """The largest position difference of each scenario and step, (B, steps)."""
    return np.max([np.abs(np.asarray(a[k]) - np.asarray(b[k])).max(-1) for k in ("p_slave", "p_master", "p_ref")], 0)


def onset_steps(gap):
    """Per scenario, the first step where the gap passes 1e-12 / 1e-9 / 1e-6 m (None: never)."""
    return {f"{level:g}": [int(np.argmax(g > level)) if np.any(g > level) else None for g in gap] for level in (1e-12, 1e-9, 1e-6)}


def first(onsets):
    return {lv: min((s for s in v if s is not None), default=None) for lv, v in onsets.items()}


# How rounding grows in this loop by itself: tdpa_jax against tdpa_jax with q0 moved by 1 ulp-scale (1e-15).
# If the reference drifts from tdpa_jax no sooner than that, the two agree to within the loop's own sensitivity.
nudged = jparams._replace(slave=jparams.slave._replace(q0=jparams.slave.q0 + 1e-15))
_, _, records_nudged = jax.block_until_ready(compiled(nudged))
gap_reference = position_gap(jax_rec, ref)
gap_self = position_gap(jax_rec, {k: getattr(records_nudged, k) for k in ("p_slave", "p_master", "p_ref")})
onsets, onsets_self = onset_steps(gap_reference), onset_steps(gap_self)
first_onset, first_onset_self = first(onsets), first(onsets_self)
pc_steps = {"master": int(np.sum(np.diff(ref["energy_pc_master"], axis=1) > 0)),
            "slave": int(np.sum(np.diff(ref["energy_pc_slave"], axis=1) > 0))}
row = {"device": str(jax.devices()[0]), "jax": jax.__version__, "mujoco": mujoco.__version__, "batch": args.batch,
       "cases": [c.name for c in study.cases], "steps": steps, "q0_noise": args.q0_noise,
       "reference_s": t_ref, "tdpa_jax_s": t_jax, "tdpa_jax_compile_s": t_compile, "speedup": t_ref / t_jax,
       "reference_instance_steps_per_s": args.batch * steps / t_ref, "tdpa_jax_instance_steps_per_s": args.batch * steps / t_jax,
       "max_abs_difference_by_horizon": by_horizon, "max_abs_difference_full": full,
       "thrust_feasible_fraction_difference": float(np.max(np.abs(np.asarray(feasible_jax) - feasible_ref))),
       "steps_with_mujoco_constraint_rows": int(constrained.sum()), "pc_active_steps_reference": pc_steps,
       "max_lambda_off_diagonal_block": block_coupling, "position_gap_onset_steps": onsets,
       "position_gap_onset_steps_tdpa_vs_nudged_tdpa": onsets_self,
       "position_gap_every_10_steps": gap_reference.max(0)[::10].tolist(),
       "position_gap_tdpa_vs_nudged_every_10_steps": gap_self.max(0)[::10].tolist()}
for h, diff in by_horizon.items():
    worst = max(diff, key=diff.get)
    print(f"cross-check, first {h} steps: max |difference| {diff[worst]:.2g} ({worst}); positions "
          f"{max(diff[k] for k in ('p_slave', 'p_master', 'p_ref')):.2g} m")
print(f"first step where some scenario's positions differ by more than 1e-12 / 1e-9 / 1e-6 m: "
      f"{' / '.join(str(v) for v in first_onset.values())}; scenarios ever above 1e-9 m: "
      f"{sum(s is not None for s in onsets['1e-09'])} of {args.batch}")
print(f"the same for tdpa_jax against itself with q0 + 1e-15: {' / '.join(str(v) for v in first_onset_self.values())}; "
      f"scenarios above 1e-9 m: {sum(s is not None for s in onsets_self['1e-09'])}")
print(f"final q: {full['q_final']:.2g}; thrust-feasible fraction: {row['thrust_feasible_fraction_difference']:.2g}; "
      f"MuJoCo constraint rows on {row['steps_with_mujoco_constraint_rows']} instance-steps; PC active steps (reference) "
      f"{pc_steps}; |Lambda_xn| <= {block_coupling:.1g}")
print(f"batch {args.batch} x {steps} steps: tdpa_jax {t_jax:.2f} s (compile {t_compile:.0f} s), reference (NumPy + MuJoCo C) "
      f"{t_ref:.1f} s: {t_ref / t_jax:.1f}x")
if args.json:
    with open(args.json, "w") as f:
        json.dump(row, f, indent=2)
print(json.dumps(row))

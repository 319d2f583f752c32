"""tdpa_jax against a straightforward NumPy reference of the same 1-DoF P-F loop on this CPU (issue 9 (e)).

The reference is written from the thesis's equations, not from tdpa_jax's code: the ch3-1dof-wall
scenarios (constant delays, no loss, so no random draws are needed), vectorised over the batch with
NumPy and a Python loop over time, with per-step histories as the delay lines. It cross-checks the
final positions, drift, energies and PC dissipation of every scenario against tdpa_jax, then times both
on the same batch.

    python bench/bench_reference_1dof.py [--batch 1024] [--seconds 5] [--json OUT.json]
"""
from __future__ import annotations

import argparse
import json
import os
import time

parser = argparse.ArgumentParser()
parser.add_argument("--batch", type=int, default=1024)
parser.add_argument("--seconds", type=float, default=5.0)
parser.add_argument("--json", default=None)
args = parser.parse_args()
os.environ.setdefault("JAX_ENABLE_X64", "1")

import jax  # noqa: E402
import numpy as np  # noqa: E402

from tdpa_jax import kinds
from tdpa_jax.kinds import scenario
from tdpa_jax.loops import teleop  # noqa: E402

study = kinds.resolve_study("ch3-1dof-wall")
study = kinds.with_duration(study, args.seconds)
base, base_axes = scenario.study_params(study)
idx = np.arange(args.batch) % len(study.cases)  # the nine cases tiled, every leaf batched (as bench_1dof)
host = jax.tree.map(lambda x, a: np.asarray(x)[idx] if a == 0 else np.broadcast_to(np.asarray(x), (args.batch,) + np.shape(x)).copy(),
                    base, base_axes)
steps = study.sim.steps
cfg = scenario.loop_config(study, steps=steps, record_every=0)


def reference(p, steps):
    """The P-F loop of section 3.3 with the coupled (1-DoF) PO-PC (3.11)-(3.24) and the gain-K compensator
    (3.30)-(3.32), in NumPy over the batch (each array (B,))."""
    B = p.x0.shape[0]
    dt = p.dt
    x0 = p.x0[:, 0]
    xm, vm, xs, vs = x0.copy(), np.zeros(B), x0.copy(), np.zeros(B)
    x_ref, v_ref, x_del, err = x0.copy(), np.zeros(B), x0.copy(), np.zeros(B)
    ein_m, eout_m, epc_m = np.zeros(B), np.zeros(B), np.zeros(B)
    ein_s, eout_s, epc_s = np.zeros(B), np.zeros(B), np.zeros(B)
    df, db = p.forward.delay_steps, p.backward.delay_steps
    v_hist, f_hist = np.zeros((steps, B)), np.zeros((steps, B))
    em_hist, es_hist = np.zeros((steps, B)), np.zeros((steps, B))
    rows = np.arange(B)
    mm, bm, ms, bs = p.master.mass[:, 0], p.master.damping[:, 0], p.slave.mass[:, 0], p.slave.damping[:, 0]
    kp, kd, c = p.slave_pd.stiffness[:, 0], p.slave_pd.damping[:, 0], np.broadcast_to(p.slave_pd.feedforward, (B,))
    op = p.operator
    K = p.comp_gain[:, 0, 0]
    wall = p.wall
    tiny = np.sqrt(np.finfo(float).tiny)

    def delayed(hist, k, d):
        i = k - d
        return np.where(i >= 0, hist[np.maximum(i, 0), rows], 0.0)

    for k in range(steps):
        t = k * dt
        f_s = kp * (x_ref - xs) + kd * (c * v_ref - vs)  # damping on the measured velocity by default (c = 0)
        v_hist[k], f_hist[k] = vm, f_s
        v_d, f_hat = delayed(v_hist, k, df), delayed(f_hist, k, db)
        p_m = f_hat * vm
        ein_m += dt * np.maximum(p_m, 0)
        eout_m += dt * np.maximum(-p_m, 0)
        v_in = v_d + K * err / dt
        p_s = -(f_s * v_in)
        ein_s += dt * np.maximum(p_s, 0)
        eout_s += dt * np.maximum(-p_s, 0)
        em_hist[k], es_hist[k] = ein_m, ein_s
        w_m = delayed(es_hist, k, db) - eout_m + epc_m
        lv = mm * vm  # Lambda V_m
        n_m = vm * lv
        a_m = np.where((w_m < 0) & (n_m > tiny), -w_m / (dt * np.where(n_m > tiny, n_m, 1.0)), 0.0)
        force_m = -f_hat - a_m * lv
        epc_m += dt * a_m * n_m
        w_s = delayed(em_hist, k, df) - eout_s + epc_s
        lf = (1.0 / ms) * f_s  # Lambda^-1 F_s
        n_s = f_s * lf
        a_s = np.where((w_s < 0) & (n_s > tiny), -w_s / (dt * np.where(n_s > tiny, n_s, 1.0)), 0.0)
        v_ref = v_in - a_s * lf
        epc_s += dt * a_s * n_s
        x_ref = x_ref + dt * v_ref
        x_del = x_del + dt * v_d
        err = err + dt * (v_d - v_ref)
        x_op = op.offset[:, 0] + op.amplitude[:, 0] * np.sin(2 * np.pi * op.frequency[:, 0] * t + op.phase[:, 0])
        f_op = op.stiffness[:, 0] * (x_op - xm) - op.damping[:, 0] * vm
        vm = (vm + dt * (f_op + force_m) / mm) / (1 + dt * bm / mm)
        xm = xm + dt * vm
        pen = wall.normal[:, 0] * xs - wall.position
        rate = wall.normal[:, 0] * vs
        f_e = -np.where(pen > 0, np.maximum(wall.stiffness * pen + wall.damping * rate, 0), 0) * wall.normal[:, 0]
        vs = (vs + dt * (f_s + f_e) / ms) / (1 + dt * bs / ms)
        xs = xs + dt * vs
    return {"x_master": xm, "x_slave": xs, "drift": err, "energy_in_master": ein_m, "energy_pc_slave": epc_s,
            "energy_pc_master": epc_m}


def tdpa(params, loop_config):
    state, _, _ = teleop.rollout(loop_config, params)
    return {"x_master": state.master.position[0], "x_slave": state.slave.position[0], "drift": state.drift[0],
            "energy_in_master": state.port_master.energy_in[0], "energy_pc_slave": state.port_slave.energy_pc[0],
            "energy_pc_master": state.port_master.energy_pc[0]}


np_params = jax.tree.map(np.asarray, host)
assert np.all(np.asarray(np_params.operator.waypoint_positions) == 0), "the reference has no waypoint ramps"
fn = jax.jit(jax.vmap(lambda prm: tdpa(prm, cfg)))
jparams = jax.tree.map(lambda x: scenario._as_jnp(x), host)

# 1. cross-check: identical to rounding over the first 0.2 s; later the loop amplifies rounding (PC switching)
check_steps = min(200, steps)
short = jax.jit(jax.vmap(lambda prm: tdpa(prm, cfg._replace(steps=check_steps))))(jparams)
ref_short = reference(np_params, check_steps)
check = {k: float(np.max(np.abs(np.asarray(short[k]) - ref_short[k]))) for k in ref_short}
assert max(check.values()) < 1e-12, check

# 2. timing on the full horizon: the vectorised NumPy reference, and the per-scenario loop (16 scenarios, scaled)
t0 = time.perf_counter()
ref = reference(np_params, steps)
t_ref = time.perf_counter() - t0
n_loop = min(16, args.batch)
t0 = time.perf_counter()
for i in range(n_loop):
    reference(jax.tree.map(lambda x: x[i:i + 1], np_params), steps)
t_loop = (time.perf_counter() - t0) * args.batch / n_loop
t0 = time.perf_counter()
out = jax.block_until_ready(fn(jparams))
t_first = time.perf_counter() - t0
times = []
for _ in range(3):
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(jparams))
    times.append(time.perf_counter() - t0)
t_jax = float(np.median(times))
diff = {k: float(np.max(np.abs(np.asarray(out[k]) - ref[k]))) for k in ref}
row = {"device": str(jax.devices()[0]), "jax": jax.__version__, "batch": args.batch, "steps": steps,
       "check_steps": check_steps, "check_max_abs_difference": check,
       "reference_vectorised_s": t_ref, "reference_per_scenario_loop_s": t_loop, "tdpa_jax_s": t_jax,
       "tdpa_jax_compile_and_first_s": t_first, "speedup_vs_vectorised": t_ref / t_jax,
       "speedup_vs_per_scenario_loop": t_loop / t_jax, "full_horizon_max_abs_difference": diff}
print(f"cross-check over {check_steps} steps: max |difference| {max(check.values()):.2g}; full horizon {max(diff.values()):.2g} "
      f"(rounding amplified by the loop)")
print(f"batch {args.batch} x {steps} steps: tdpa_jax {t_jax:.3f} s (first call with compile {t_first:.1f} s); NumPy "
      f"vectorised over the batch {t_ref:.2f} s ({t_ref / t_jax:.1f}x); per-scenario loop {t_loop:.1f} s ({t_loop / t_jax:.0f}x)")
if args.json:
    with open(args.json, "w") as f:
        json.dump(row, f, indent=2)
print(json.dumps(row))

"""Figures in the style of the thesis (Figs. 3.7-3.22): positions, forces/torques, energies per side.

Every function returns a ``matplotlib.figure.Figure`` drawn without pyplot, so the library never
switches the global backend (a notebook shows the returned figure inline) and needs no display;
``encode(fig, "png" | "pdf" | "svg")`` gives the file's bytes.
"""
from __future__ import annotations

import numpy as np


def _subplots(*args, figsize=None, **kwargs):
    """(figure, axes) as ``pyplot.subplots`` returns them, without pyplot's global state."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize)
    return fig, fig.subplots(*args, **kwargs)


def trace(ax, traj: dict, key: str, column=None, **style):
    """Plot ``traj[key]`` (or its ``column``) against ``traj["t"]``. Where the trajectory keeps each
    window's min and max (``<key>_min``, ``<key>_max``: ``core.scanning.Envelope``) the line runs through
    both at every sample time (min-max decimation), so its peaks are the ones the metrics report."""
    def pick(a):
        return a if column is None else a[..., column]

    t, y = traj["t"], pick(traj[key])
    if key + "_min" in traj and key + "_max" in traj:
        low, high = pick(traj[key + "_min"]), pick(traj[key + "_max"])
        t = np.repeat(t, 2, axis=0)
        y = np.stack([low, high], axis=1).reshape((-1,) + low.shape[1:])
    return ax.plot(t, y, **style)


def contact_mask(traj: dict, key: str) -> np.ndarray:
    """Samples whose window had any environment force ``traj[key]`` (its envelope where recorded): the
    slave in contact (none where the trajectory has no such key)."""
    if key not in traj:
        return np.zeros(len(traj["t"]), bool)
    force = np.abs(traj[key])
    if key + "_max" in traj:
        force = np.maximum(np.abs(traj[key + "_max"]), np.abs(traj[key + "_min"]))
    return np.any(force.reshape(force.shape[0], -1) > 0, axis=-1)


def shade_contacts(axes, t, in_contact: np.ndarray, label: str = "slave in contact"):
    """Grey bands over the contact intervals in every panel of ``axes`` (labelled once)."""
    if not np.any(in_contact):
        return
    for k, ax in enumerate(np.ravel(axes)):
        ax.fill_between(t, 0, 1, where=in_contact, transform=ax.get_xaxis_transform(), color="0.88", lw=0,
                        step="pre", zorder=0, label=label if k == 0 else None)


def euclidean_case_figure(traj: dict, title: str, rotary: bool, wall: tuple | None = None) -> "Figure":
    """Four panels per axis as in Figs. 3.7-3.15: (a) positions, (b) forces, (c) energies at the
    master (E_in^S received vs E_out^M), (d) energies at the slave (E_in^M vs E_out^S, E_ad). Grey bands:
    the slave in contact; ``wall`` = (position, unit normal or None) draws the wall in the position
    panel of the axis it is normal to."""
    t = traj["t"]
    n = traj["x_master"].shape[-1]
    unit_x, unit_f = ("rad", "N m") if rotary else ("m", "N")
    fig, axes = _subplots(4, n, figsize=(6 * n, 10), sharex=True, squeeze=False)
    normal = None if wall is None else (np.ones(1) if wall[1] is None and n == 1 else
                                        np.eye(n)[0] if wall[1] is None else np.asarray(wall[1], float))
    for i in range(n):
        ax = axes[0, i]
        ax.plot(t, traj["x_master"][:, i], label="master $x_m$")
        ax.plot(t, traj["x_slave"][:, i], label="slave $x_s$")
        ax.plot(t, traj["x_delayed"][:, i], "--", lw=0.8, label=r"delayed master $\tilde x_{sd}$")
        if normal is not None and np.isclose(abs(normal[i]), 1.0):
            ax.axhline(np.sign(normal[i]) * wall[0], color="k", lw=1.2, ls=":", label="wall")
        ax.set_ylabel(f"(a) position [{unit_x}]")
        ax = axes[1, i]
        trace(ax, traj, "force_master", i, lw=0.9, label="master $F_m$")
        trace(ax, traj, "force_slave", i, lw=0.9, label="slave $F_s$")
        ax.set_ylabel(f"(b) {'torque' if rotary else 'force'} [{unit_f}]")
        # the coupled PC observes one energy for all axes, the concatenated one per axis: a total is drawn
        # once (in the first column) and labelled so, not repeated in every axis's panels
        per_axis = traj["energy_in_slave"].shape[-1] > 1
        j = i if per_axis else 0
        total = "" if per_axis or n == 1 else " (all axes)"
        if per_axis or i == 0:
            ax = axes[2, i]
            ax.plot(t, traj["energy_in_slave"][:, j], label=r"$E_{in}^S$" + total)
            ax.plot(t, traj["energy_out_master"][:, j] - traj["energy_pc_master"][:, j],
                    label=r"$E_{out}^M - E_{PC}^M$" + total)
            ax = axes[3, i]
            ax.plot(t, traj["energy_in_master"][:, j], label=r"$E_{in}^M$" + total)
            ax.plot(t, traj["energy_out_slave"][:, j] - traj["energy_pc_slave"][:, j], label=r"$E_{out}^S - E_{PC}^S$" + total)
        if i == 0 and np.any(traj["energy_drift_comp"] > 0):  # E_ad is the compensator's total over the axes
            axes[3, i].plot(t, traj["energy_drift_comp"], label=r"$E_{ad}$" + (" (all axes)" if n > 1 else ""))
        axes[2, i].set_ylabel("(c) master side [J]")
        axes[3, i].set_ylabel("(d) slave side [J]")
        ax.set_xlabel("time [s]")
        shade_contacts(axes[:, i], t, contact_mask(traj, "force_env"))
        for ax in axes[:, i]:
            ax.grid(alpha=0.3)
            if ax.lines:
                ax.legend(loc="upper left", fontsize=7)
        if n > 1:
            axes[0, i].set_title("xyz"[i])
    fig.suptitle(title)
    # fixed margins: the panels are the same in every case, and tight_layout's measuring pass was a third
    # of each figure's time (nine of these in the default study)
    width = 6 * n  # inches: margins in inches, so one and three axes look alike
    fig.subplots_adjust(left=0.8 / width, right=1 - 0.15 / width, bottom=0.05, top=0.93 if n > 1 else 0.95,
                        hspace=0.08, wspace=0.25)
    return fig


def wbc_case_figure(traj: dict, title: str) -> "Figure":
    """Figs. 4.4-4.7 for one controller: (a) tool positions and (b) RPY orientations, desired
    dashed; (c) torque norms |tau_x|, |tau_n|, |tau_mu|; (d) ||q_1-6||^2 and manipulability w(q);
    (e) the eight propeller thrusts the allocation asked for, and (black, where they differ: the MuJoCo
    plant's rotors saturate) what the rotors gave."""
    t = traj["t"]
    fig, axes = _subplots(5, 1, figsize=(8, 13), sharex=True)
    for i, axis in enumerate("xyz"):
        line, = axes[0].plot(t, traj["p_tool"][:, i], label=axis)
        axes[0].plot(t, traj["p_desired"][:, i], "--", color=line.get_color(), lw=0.9)
    axes[0].set_ylabel("(a) tool position [m]")
    for i, axis in enumerate(["roll", "pitch", "yaw"]):
        line, = axes[1].plot(t, np.unwrap(traj["rpy_tool"][:, i]), label=axis)
        axes[1].plot(t, np.unwrap(traj["rpy_desired"][:, i]), "--", color=line.get_color(), lw=0.9)
    axes[1].set_ylabel("(b) tool RPY [rad]")
    for key, label in (("tau_x", r"$|\tau_x|$"), ("tau_n", r"$|\tau_n|$"), ("tau_mu", r"$|\tau_\mu|$")):
        trace(axes[2], traj, key, lw=0.9, label=label)
    axes[2].set_ylabel("(c) torque norms [N m, N]")
    axes[3].plot(t, traj["base_sq"], label=r"$\|q_{1-6}\|^2$")
    twin = axes[3].twinx()
    twin.plot(t, traj["manipulability"], color="C3", label="w(q)")
    twin.set_ylabel("w(q)")
    twin.legend(loc="upper right", fontsize=7)
    axes[3].set_ylabel(r"(d) $\|q_{1-6}\|^2$")
    trace(axes[4], traj, "thrusts", lw=0.8)
    applied = traj.get("thrusts_applied")
    if applied is not None and not np.allclose(applied, traj["thrusts"]):
        trace(axes[4], traj, "thrusts_applied", color="k", lw=0.6)
        axes[4].plot([], [], color="k", lw=0.6, label="applied (saturated)")
        axes[4].legend(loc="upper left", fontsize=7)
    axes[4].axhline(0.0, color="k", lw=0.6)
    axes[4].set_ylabel("(e) thrusts [N]")
    axes[4].set_xlabel("time [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
    for ax in axes[:4]:
        ax.legend(loc="upper left", fontsize=7)
    fig.suptitle(title + " (dashed: desired)")
    fig.tight_layout()
    return fig


def se3_teleop_figure(traj: dict, title: str) -> "Figure":
    """Figs. 5.1-5.5 for one case: (a) master and slave positions, (b) RPY orientations, (c) tool-frame
    forces and (d) torques (master F_m, slave F_s), (e) energies: slave side E_in^M vs E_out^S - E_PC^S,
    master side E_in^S vs E_out^M - E_PC^M; (f) position and rotation drift |p_E|, |phi_E|."""
    t = traj["t"]
    fig, axes = _subplots(6, 1, figsize=(8, 15), sharex=True)
    for i, axis in enumerate("xyz"):
        line, = axes[0].plot(t, traj["p_master"][:, i], label=f"master {axis}")
        axes[0].plot(t, traj["p_slave"][:, i], "--", color=line.get_color(), lw=0.9, label=f"slave {axis}")
        line, = axes[1].plot(t, np.unwrap(traj["rpy_master"][:, i]), label=f"master {['roll', 'pitch', 'yaw'][i]}")
        axes[1].plot(t, np.unwrap(traj["rpy_slave"][:, i]), "--", color=line.get_color(), lw=0.9)
        line, = trace(axes[2], traj, "wrench_master", 3 + i, lw=0.7, label=f"$F_m$ {axis}")
        trace(axes[2], traj, "wrench_slave", 3 + i, ls="--", color=line.get_color(), lw=0.7, label=f"$F_s$ {axis}")
        line, = trace(axes[3], traj, "wrench_master", i, lw=0.7, label=f"master {axis}")
        trace(axes[3], traj, "wrench_slave", i, ls="--", color=line.get_color(), lw=0.7, label=f"slave {axis}")
    axes[0].set_ylabel("(a) position [m]")
    axes[1].set_ylabel("(b) RPY [rad]")
    axes[2].set_ylabel("(c) force [N]")
    axes[3].set_ylabel("(d) torque [N m]")
    axes[4].plot(t, traj["energy_in_master"], label=r"$E_{in}^M$")
    axes[4].plot(t, traj["energy_out_slave"] - traj["energy_pc_slave"], label=r"$E_{out}^S - E_{PC}^S$")
    axes[4].plot(t, traj["energy_in_slave"], label=r"$E_{in}^S$")
    axes[4].plot(t, traj["energy_out_master"] - traj["energy_pc_master"], label=r"$E_{out}^M - E_{PC}^M$")
    axes[4].set_ylabel("(e) energy [J]")
    axes[5].plot(t, traj["pos_drift"], label=r"$|p_E|$ [m]")
    axes[5].plot(t, traj["rot_drift"], label=r"$|\varphi_E|$ [rad]")
    axes[5].set_ylabel("(f) drift")
    axes[5].set_xlabel("time [s]")
    shade_contacts(axes, t, contact_mask(traj, "wrench_env"), label="tool in contact")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(loc="upper left", fontsize=6, ncol=3)
    fig.suptitle(title + " (dashed: slave)")
    fig.tight_layout()
    return fig


def spectrum_figure(freqs, spectra, names: list[str], title: str, unit: str = "PSD") -> "Figure":
    """Spectra (one line style per case, log scale), e.g. the master force's PSD: the impedance PC's
    high-frequency oscillations show as the band above a few Hz."""
    fig, ax = _subplots(figsize=(8, 4))
    for k, (spectrum, name) in enumerate(zip(spectra, names)):
        ax.semilogy(freqs[1:], spectrum[1:] + 1e-30, ["-", "--", ":", "-."][k % 4], lw=1.0, label=name)
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel(unit)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def tuning_figure(history, names: list[str]) -> "Figure":
    """(a) training loss per iteration, (b) each tuned gain per iteration (log scale); ``history`` one run's
    rows, or {label: rows} of several runs (the training seeds)."""
    fig, axes = _subplots(2, 1, figsize=(7, 6), sharex=True)
    runs = history if isinstance(history, dict) else {"": history}
    for label, rows in runs.items():
        it = [h["iteration"] for h in rows]
        line, = axes[0].semilogy(it, [h["loss"] for h in rows], label=label or None)
        for j, name in enumerate(names):
            axes[1].semilogy(it, [h[name] for h in rows], ["-", "--", ":", "-."][j % 4], color=line.get_color()
                             if len(runs) > 1 else None, label=f"{name} {label}".strip())
    axes[0].set_ylabel("(a) training objective")
    if len(runs) > 1:
        axes[0].legend(fontsize=8)
    axes[1].set_ylabel("(b) gain")
    axes[1].set_xlabel("iteration")
    from matplotlib.ticker import MaxNLocator

    axes[1].xaxis.set_major_locator(MaxNLocator(integer=True))  # iterations are whole numbers
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=8)
    fig.tight_layout()
    return fig


def holdout_figure(per_scenario: dict) -> "Figure":
    """Tuning before and after over the whole held-out set: per term of the objective, each scenario's
    value with the tuned gains against the initial ones (below the diagonal: lower after tuning, which is
    better for every term but a passivity margin), with the fraction of scenarios lower and the medians. ``per_scenario``: {"initial_<term>" /
    "tuned_<term>": array}."""
    terms = [k[len("initial_"):] for k in per_scenario if k.startswith("initial_") and f"tuned_{k[8:]}" in per_scenario]
    terms = ["objective"] + [t for t in terms if t != "objective"] if "objective" in terms else terms
    cols = min(3, len(terms))
    rows = -(-len(terms) // cols)
    fig, axes = _subplots(rows, cols, figsize=(4.2 * cols, 4 * rows), squeeze=False)
    for ax, term in zip(axes.ravel(), terms):
        before, after = per_scenario[f"initial_{term}"], per_scenario[f"tuned_{term}"]
        ax.scatter(before, after, s=8, alpha=0.6)
        finite = np.concatenate([before, after])
        finite = finite[np.isfinite(finite)]
        low, high = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
        ax.plot([low, high], [low, high], "k--", lw=0.8)
        if low > 0 and high > 20 * low and high > 1e-9:  # decades of a quantity, not rounding noise
            ax.set_xscale("log")
            ax.set_yscale("log")
        improved = np.mean(after < before) if before.size else 0.0
        ax.set_title(f"{term}: tuned lower in {100 * improved:.0f} % of {before.size}\n"
                     f"median {np.median(before):.3g} -> {np.median(after):.3g}", fontsize=9)
        ax.set_xlabel("initial gains")
        ax.set_ylabel("tuned gains")
        ax.grid(alpha=0.3)
    for ax in axes.ravel()[len(terms):]:
        ax.set_visible(False)
    fig.suptitle("held-out scenarios, exact PC law (below the diagonal: lower with the tuned gains)")
    fig.tight_layout()
    return fig


def _gains_differ(traces: dict, field: str) -> bool:
    """Whether the labelled runs used different compensator gains (a learned schedule among them)."""
    gains = [tr[field] for tr in traces.values() if field in tr]
    return len(gains) > 1 and any(not np.array_equal(g, gains[0]) for g in gains[1:])


def comparison_figure(per_scenario: dict, policies: list[str]) -> "Figure":
    """Policies on the held-out set (a tuning's ``[compare]``, initial and tuned gains): per term, each
    policy's distribution over the scenarios (box: quartiles; whiskers: 5-95 %; dot: mean).
    ``per_scenario``: holdout.csv's columns, "<policy>_<term>" -> array."""
    terms = [k[len("initial_"):] for k in per_scenario if k.startswith("initial_")]
    terms = [t for t in terms if all(f"{p}_{t}" in per_scenario for p in policies)]
    cols = min(4, len(terms))
    rows = -(-len(terms) // cols)
    fig, axes = _subplots(rows, cols, figsize=(3.6 * cols, 3.4 * rows), squeeze=False)
    for ax, term in zip(axes.ravel(), terms):
        data = [np.asarray(per_scenario[f"{p}_{term}"], float) for p in policies]
        ax.boxplot(data, whis=(5, 95), showfliers=False)
        ax.plot(range(1, len(policies) + 1), [np.mean(d) for d in data], "o", ms=4, color="k")
        ax.set_xticks(range(1, len(policies) + 1), policies, rotation=30, ha="right", fontsize=8)
        ax.set_title(term, fontsize=9)
        ax.grid(alpha=0.3)
    for ax in axes.ravel()[len(terms):]:
        ax.set_visible(False)
    n = len(next(iter(per_scenario.values())))
    fig.suptitle(f"policies on the {n} held-out scenarios, exact PC law (lower is better but for the margin)")
    fig.tight_layout()
    return fig


def schedule_figure(schedules: dict) -> "Figure":
    """What learned gain schedules do (core.schedule): per schedule (a row), the gain against each of its
    inputs from 0 to 4x its typical value, the others held at theirs (physical: drift, energy, force,
    delay in steps, e.g. the medians along a held-out run; dotted lines), one curve per labelled
    parameter set.
    ``schedules``: {name: ({label: parameters}, {feature: typical value})}."""
    import jax.numpy as jnp

    from ..core import schedule

    names = schedule.FEATURES
    fig, axes = _subplots(len(schedules), len(names), figsize=(3.6 * len(names), 3.4 * len(schedules)), squeeze=False)
    for row, (gain_name, (policies, typical)) in zip(axes, schedules.items()):
        for ax, name in zip(row, names):
            label, low, high = schedule.FEATURE_AXES[name]
            # around the operating point: up to 4x its typical value (the default range where that is 0)
            values = np.linspace(low, 4.0 * typical[name] if typical[name] > 0 else high, 201)
            for policy, theta in policies.items():
                point = {**typical, name: values}
                inputs = jnp.stack(jnp.broadcast_arrays(*schedule.feature_values(**point)), axis=-1)
                ax.plot(values, np.asarray(schedule.gain(jnp.asarray(theta), inputs)), label=policy)
            ax.axvline(typical[name], color="k", ls=":", lw=0.8)
            ax.set_xlabel(label)
            ax.set_yscale("log")
            ax.grid(alpha=0.3)
        row[0].set_ylabel(f"{gain_name}: gain in (0, 2) (3.49)")
        row[0].legend(fontsize=7)
    fig.suptitle("learned gains against each input (0 to 4x its typical value), the others at their typical values (dotted)")
    fig.tight_layout()
    return fig


def before_after_figure(traces: dict, title: str) -> "Figure":
    """Master/slave positions and slave forces of one scenario, for each labelled run (first DoF); where
    the runs' compensator gains differ (a learned schedule), K(t) in a fourth panel."""
    with_gain = _gains_differ(traces, "drift_gain")
    fig, axes = _subplots(3 + with_gain, 1, figsize=(8, 8 + 2.5 * with_gain), sharex=True)
    for label, tr in traces.items():  # tr: field name -> recorded array
        t = tr["t"]
        line, = axes[0].plot(t, tr["x_slave"][:, 0], label=f"slave ({label})")
        axes[0].plot(t, tr["x_master"][:, 0], ":", color=line.get_color(), lw=0.8, label=f"master ({label})")
        axes[1].plot(t, tr["drift"][:, 0], label=label)
        axes[2].plot(t, tr["force_slave"][:, 0], lw=0.8, label=label)
        if with_gain:
            axes[3].plot(t, tr["drift_gain"], lw=0.8, label=label)
    rotary = next(iter(traces.values()))["x_master"].shape[-1] == 1  # the 1-DoF task is rotary (config.SimSpec.dof)
    unit_x, unit_f, force = ("rad", "N m", "torque") if rotary else ("m", "N", "force")
    axes[0].set_ylabel(f"(a) position [{unit_x}]")
    axes[1].set_ylabel(f"(b) drift x_err [{unit_x}]")
    axes[2].set_ylabel(f"(c) slave {force} [{unit_f}]")
    if with_gain:
        axes[3].set_ylabel("(d) compensator gain K")
        axes[3].set_yscale("log")
    axes[-1].set_xlabel("time [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def se3_before_after_figure(traces: dict, title: str) -> "Figure":
    """SE(3) tuning: slave and master x positions, position and rotation drift, slave force norm of one
    scenario, for each labelled run (``se3_teleop.Output`` fields as numpy)."""
    with_gain = _gains_differ(traces, "comp_gains")
    fig, axes = _subplots(4 + with_gain, 1, figsize=(8, 10 + 2.5 * with_gain), sharex=True)
    for label, tr in traces.items():
        t = tr["t"]
        line, = axes[0].plot(t, tr["p_slave"][:, 0], label=f"slave x ({label})")
        axes[0].plot(t, tr["p_master"][:, 0], ":", color=line.get_color(), lw=0.8, label=f"master x ({label})")
        axes[1].plot(t, 1e3 * tr["pos_drift"], label=label)
        axes[2].plot(t, 1e3 * tr["rot_drift"], label=label)
        axes[3].plot(t, np.linalg.norm(tr["wrench_slave"][:, 3:], axis=-1), lw=0.8, label=label)
        if with_gain:  # a learned schedule: k_R (solid) and K_T (dashed) over time
            line, = axes[4].plot(t, tr["comp_gains"][:, 0], lw=0.8, label=f"k_R ({label})")
            axes[4].plot(t, tr["comp_gains"][:, 1], "--", color=line.get_color(), lw=0.8, label=f"K_T ({label})")
    labels = ["(a) position [m]", "(b) |p_E| [mm]", "(c) angle(R_E) [mrad]", "(d) |f_s| [N]", "(e) k_R, K_T"]
    if with_gain:
        axes[4].set_yscale("log")
    for ax, label in zip(axes, labels):
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def delay_figure(rows: list[dict]) -> "Figure":
    """Final position drift and peak slave force against RTT, one line per (compensator, loss)."""
    fig, axes = _subplots(1, 2, figsize=(11, 4))
    groups = sorted({(r["compensator"], r["loss"]) for r in rows})
    for comp, loss in groups:
        sel = sorted((r for r in rows if r["compensator"] == comp and r["loss"] == loss), key=lambda r: r["rtt_ms"])
        rtt = [r["rtt_ms"] for r in sel]
        style = "-" if comp != "none" else "--"
        axes[0].plot(rtt, [r["pos_drift_final"] for r in sel], style, marker="o", ms=3, label=f"{comp}, loss {loss:g}")
        axes[1].plot(rtt, [r["peak_force_slave"] for r in sel], style, marker="o", ms=3, label=f"{comp}, loss {loss:g}")
    axes[0].set_ylabel("final position drift [m]")
    axes[1].set_ylabel("peak slave force [N]")
    for ax in axes:
        ax.set_xlabel("round-trip delay [ms]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def overview_figure(traj: dict, rows: list[dict]) -> "Figure":
    """Drift |x_err| over time for every case, and peak slave force and drift RMS per case (markers on
    linear axes: a bar on a log axis starts nowhere, so 1.31 against 1.33 looked like zero against full)."""
    rotary = traj["drift"].shape[-1] == 1  # the 1-DoF task is rotary (config.SimSpec.dof)
    unit_x, unit_f = ("rad", "N m") if rotary else ("m", "N")
    fig, (ax0, ax1) = _subplots(2, 1, figsize=(10, 8))
    for i, row in enumerate(rows):
        ax0.plot(traj["t"][i], np.linalg.norm(traj["drift"][i], axis=-1), label=row["name"], lw=1)
    ax0.set_xlabel("time [s]")
    ax0.set_ylabel(rf"drift $|x_{{err}}|$ [{unit_x}]")
    ax0.grid(alpha=0.3)
    ax0.legend(fontsize=7, ncol=2)
    names = [r["name"] for r in rows]
    x = np.arange(len(rows))
    ax1.plot(x - 0.1, [r["peak_slave_force"] for r in rows], "o", label=f"peak slave {'torque' if rotary else 'force'}")
    ax1.set_ylabel(f"peak slave {'torque' if rotary else 'force'} [{unit_f}]")
    ax1.set_ylim(0, 1.25 * max(max(r["peak_slave_force"] for r in rows), 1e-12))  # room for the legend
    ax2 = ax1.twinx()
    ax2.plot(x + 0.1, [r["drift_rms"] for r in rows], "s", color="C1", label="drift RMS")
    ax2.set_ylabel(f"drift RMS [{unit_x}]")
    ax2.set_ylim(0, 1.25 * max(max(r["drift_rms"] for r in rows), 1e-12))
    ax1.set_xticks(x, names, rotation=30, ha="right", fontsize=7)
    ax1.grid(alpha=0.3)
    ax1.legend(loc="upper left")
    ax2.legend(loc="upper right")
    fig.tight_layout()
    return fig


def contacts_figure(contacts: dict, rows: list[dict], rotary: bool) -> "Figure":
    """Section 3.6.1 as the thesis argues it: per wall contact, the master's position at the slave's
    contact onset (falling = contacts earlier each time, Fig. 3.7a), the drift at onset, and the
    operator's peak force (growing = pushing harder, Fig. 3.7b); one line a case."""
    unit_x, unit_f = ("rad", "N m") if rotary else ("m", "N")
    fig, axes = _subplots(1, 3, figsize=(15, 4.5))
    panels = (("contact_onset_master", f"master position at contact onset [{unit_x}]"),
              ("contact_onset_drift", f"drift $|x_{{err}}|$ at onset [{unit_x}]"),
              ("contact_peak_force_operator", f"operator's peak force in the contact [{unit_f}]"))
    styles = {"none": "-o", "accumulator": "--s", "gain": ":^"}
    for ax, (key, label) in zip(axes, panels):
        for i, row in enumerate(rows):
            values = contacts[row["name"]][key]
            if values:
                ax.plot(np.arange(1, len(values) + 1), values, styles.get(row.get("compensator"), "-o"),
                        color=f"C{i % 10}", label=row["name"], ms=4)
        ax.set_xlabel("contact")
        ax.set_ylabel(label)
        ax.xaxis.get_major_locator().set_params(integer=True)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, ncol=1)
    fig.tight_layout()
    return fig


def claims_map_figure(result: dict) -> "Figure":
    """Where each claim holds: one heat map a swept parameter, claims down, the parameter's thirds across,
    colour = fraction of the points in the third where the claim holds (``engines.sensitivity``'s summary)."""
    names = list(result["bins"])
    rows = result["table"]
    cols = min(len(names), 3)
    nrows = -(-len(names) // cols)
    fig, axes = _subplots(nrows, cols, figsize=(5.5 * cols, 0.22 * len(rows) * nrows + 1.5), squeeze=False)
    fig.set_layout_engine("constrained")
    image = None
    for k, name in enumerate(names):
        ax = axes[k // cols, k % cols]
        data = np.array([[np.nan if f is None else f for f in row["by_parameter"][name]] for row in rows], float)
        image = ax.imshow(data, vmin=0.0, vmax=1.0, cmap="RdYlGn", aspect="auto")
        edges = result["bins"][name]
        ax.set_xticks(range(len(edges) - 1), [f"{a:.3g}-{b:.3g}" for a, b in zip(edges, edges[1:])], fontsize=7)
        ax.set_title(name, fontsize=9)
        ax.set_yticks(range(len(rows)), [r["claim"] + ("" if r["calibrate"] else " *") for r in rows] if k % cols == 0 else [],
                      fontsize=7)
    for k in range(len(names), nrows * cols):
        axes[k // cols, k % cols].set_visible(False)
    if image is not None:
        fig.colorbar(image, ax=axes.ravel().tolist(), shrink=0.6, label="fraction of points where the claim holds")
    fig.suptitle(f"claims of {result['base']}: {result['all_hold_points']} of {result['points']} points hold them all")
    return fig


FORMATS = ("png", "pdf", "svg")


def encode(fig, fmt: str = "png") -> bytes:
    """A figure as the bytes of a ``fmt`` file (png at 90 dpi, or pdf / svg); ``fig`` may be ``deferred``."""
    import io

    buf = io.BytesIO()
    figure(fig).savefig(buf, dpi=90, format=fmt)
    return buf.getvalue()


def deferred(draw, *args, **kwargs):
    """A figure drawn only when it is encoded: ``draw(*args, **kwargs)`` (a module-level function and
    picklable arguments), so that ``encode_all`` can draw it in another process. ``figure(entry)`` draws it."""
    import functools

    return functools.partial(draw, *args, **kwargs)


def figure(entry):
    """The Figure of a figures dict's entry: the entry itself, or a ``deferred`` one drawn now."""
    return entry() if callable(entry) else entry


def encode_all(figures: dict, fmt: str = "png", workers=1) -> dict[str, bytes]:
    """Every entry's file bytes, in the dict's order; the ``deferred`` ones drawn by ``workers``
    processes (an int, this one included, or a started ``figure_workers.FigureWorkers``)."""
    from .figure_workers import FigureWorkers

    if isinstance(workers, FigureWorkers):
        return workers.encode_all(figures, fmt)
    with FigureWorkers(workers) as started:
        return started.encode_all(figures, fmt)


def _is_numeric(series) -> bool:
    return np.issubdtype(np.asarray(series).dtype, np.number)


def _binned_mean(ax, fig, x, y, z, bins, label, vmin, vmax):
    """Mean of z in 2-D bins; a shared log colour scale [vmin, vmax] across facets."""
    from matplotlib.colors import LogNorm, Normalize

    total, xe, ye = np.histogram2d(x, y, bins=bins, weights=z)
    count, _, _ = np.histogram2d(x, y, bins=bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = total / count
    norm = LogNorm(vmin, vmax) if vmin > 0 else Normalize(vmin, vmax)
    mesh = ax.pcolormesh(xe, ye, mean.T, shading="auto", norm=norm)
    fig.colorbar(mesh, ax=ax, label=f"mean {label}")


def _heatmap_margins(fig, rows: int) -> None:
    """Fixed margins for rows of heatmap panels 4.5 in high (a title above, axis labels, a colour bar beside):
    ``tight_layout`` measured every tick label and took a third of a 10^6-scenario sweep's figures. 0.6 in
    below, 0.35 in above, 0.95 in between rows (hspace is a fraction of the 3.55 in axes height that leaves)."""
    height = 4.5 * rows
    fig.subplots_adjust(left=0.065, right=0.975, bottom=0.6 / height, top=1 - 0.35 / height, wspace=0.3,
                        hspace=0.95 / 3.55)


def _edges(values: np.ndarray, log: bool) -> np.ndarray:
    """20 bins over the values: log-spaced for a log-distributed parameter (positive values)."""
    low, high = values.min(), values.max()
    if log and low > 0:
        return np.geomspace(low, high * (1 + 1e-12), 21)
    return np.linspace(low, high + 1e-12, 21)


MARGIN_LINEAR = 1e-12  # J: the histogram's linear range around 0


def _margin_bins(margin: np.ndarray) -> np.ndarray:
    """Bins that show every decade of the margins: log-spaced on each side of a linear band at 0."""
    finite = margin[np.isfinite(margin)]
    high = max(float(finite.max()) if finite.size else 1.0, 10 * MARGIN_LINEAR)
    positive = np.geomspace(MARGIN_LINEAR, high * 1.0001, 40)
    negative = -np.geomspace(1e-6, MARGIN_LINEAR, 12)
    return np.concatenate([negative, [0.0], positive])


GRID_VALUES = 30  # a numeric axis with at most this many distinct values is a grid: drawn as lines
LINE_GROUPS = 8  # lines per panel at most (the second axis's values, or the facet's)


def _grid_lines(ax, df, x: str, col: str, groups: str | None, log_x: bool):
    """``col`` against the grid axis ``x``: per value of ``groups`` the mean at each grid value (markers
    and line) and the band from min to max over the scenarios there."""
    for key, sub in (df.groupby(groups) if groups is not None else [(None, df)]):
        stats = sub.groupby(x)[col].agg(["mean", "min", "max"]).sort_index()
        line, = ax.plot(stats.index, stats["mean"], "o-", ms=3, lw=1.2, label=None if key is None else f"{groups} = {key}")
        ax.fill_between(stats.index, stats["min"], stats["max"], color=line.get_color(), alpha=0.15, lw=0)
    if log_x and (df[x] > 0).all():
        ax.set_xscale("log")
    if (df[col] > 0).all() and df[col].max() > 20 * df[col].min():
        ax.set_yscale("log")
    if groups is not None:
        ax.legend(fontsize=7)


def sweep_figures(df, axes: list[str], maps=None, facet: str = "compensator", log_axes=(),
                  labels: dict | None = None) -> "dict[str, Figure]":
    """Sweep plots: per entry of ``maps`` ({file name: ((column, label), ...)}, the kind's
    ``SweepReport.maps``; default the Euclidean drift RMS and peak slave force) those metrics against
    the config's two axes, and the passivity-margin histogram where the kind has a passivity margin.
    A numeric grid axis (at most GRID_VALUES values) gets metric-against-parameter lines (mean, and the
    min-max band) with one line per value of the other axis or of ``facet``; two sampled numeric axes
    get binned-mean heatmaps (one row per ``facet`` value when it was swept); a categorical axis a
    scatter. Axes in ``log_axes`` (log-uniform parameters) are drawn on a log scale; ``labels`` maps a
    parameter to its axis label (with units: ``engines.reference.parameter_labels``)."""
    figs = {}
    labels = labels or {}
    if maps is None:
        maps = {"drift_force_map.png": (("drift_rms", "drift RMS"), ("peak_slave_force", "peak slave force"))}
    for figure_name, metrics in (maps.items() if axes else []):
        metrics = [(col, label) for col, label in metrics if col in df]
        if not metrics:
            continue
        a0, a1 = axes[0], (axes[1] if len(axes) > 1 else None)
        width = 6.5 * len(metrics)
        fixed_margins = False
        grid_axis = next((a for a in (a0, a1) if a is not None and _is_numeric(df[a]) and df[a].nunique() <= GRID_VALUES), None)
        other = None if grid_axis is None else (a1 if grid_axis == a0 else a0)
        if other is None and grid_axis is not None and facet in df and 1 < df[facet].nunique() <= LINE_GROUPS:
            other = facet
        if grid_axis is not None and (other is None or df[other].nunique() <= LINE_GROUPS):
            fig, panels = _subplots(1, len(metrics), figsize=(width, 4.5), squeeze=False)
            for ax, (col, label) in zip(panels[0], metrics):
                _grid_lines(ax, df, grid_axis, col, other, grid_axis in log_axes)
                ax.set_xlabel(labels.get(grid_axis, grid_axis))
                ax.set_ylabel(label)
                ax.set_title(f"{label} (mean; band: min to max)")
                ax.grid(alpha=0.3)
        elif a1 is not None and _is_numeric(df[a0]) and _is_numeric(df[a1]):
            groups = list(df.groupby(facet)) if facet in df and df[facet].nunique() > 1 and facet not in axes else [("all", df)]
            x_all, y_all = df[a0].to_numpy(float), df[a1].to_numpy(float)
            bins = [_edges(x_all, a0 in log_axes), _edges(y_all, a1 in log_axes)]
            fig, panels = _subplots(len(groups), len(metrics), figsize=(width, 4.5 * len(groups)), squeeze=False)
            for row, (key, sub) in zip(panels, groups):
                for ax, (col, label) in zip(row, metrics):
                    finite = df[col][np.isfinite(df[col])]
                    low, high = (float(finite.min()), float(finite.max())) if len(finite) else (0.0, 1.0)
                    _binned_mean(ax, fig, sub[a0].to_numpy(float), sub[a1].to_numpy(float), sub[col].to_numpy(float),
                                 bins, label, low, high)
                    ax.set_xlabel(labels.get(a0, a0))
                    ax.set_ylabel(labels.get(a1, a1))
                    ax.set_xscale("log" if a0 in log_axes and x_all.min() > 0 else "linear")
                    ax.set_yscale("log" if a1 in log_axes and y_all.min() > 0 else "linear")
                    ax.set_title(f"{label}" + (f" ({facet} = {key})" if key != "all" else ""))
            _heatmap_margins(fig, len(groups))
            fixed_margins = True
        else:
            numeric = a0 if _is_numeric(df[a0]) else a1
            groups = a1 if numeric == a0 else a0
            if numeric is None:
                numeric, groups = a0, None
            fig, panels = _subplots(1, len(metrics), figsize=(width, 5), squeeze=False)
            for ax, (col, label) in zip(panels[0], metrics):
                for key, sub in (df.groupby(groups) if groups is not None else [("all", df)]):
                    ax.scatter(sub[numeric], sub[col], s=4, alpha=0.5, label=str(key))
                if (df[col] > 0).all():
                    ax.set_yscale("log")
                if numeric in log_axes and (df[numeric] > 0).all():
                    ax.set_xscale("log")
                ax.set_xlabel(labels.get(numeric, numeric))
                ax.set_ylabel(label)
                ax.set_title(label)
                ax.legend(fontsize=7, markerscale=3)
        if not fixed_margins:
            fig.tight_layout()
        figs[figure_name] = fig
    if "min_passivity_margin" not in df:
        return figs
    fig, ax = _subplots(figsize=(7, 4))
    margin = df["min_passivity_margin"].to_numpy(float)
    ax.hist(np.clip(margin, -1e-6, None), bins=_margin_bins(margin))
    ax.set_xscale("symlog", linthresh=MARGIN_LINEAR)  # margins span decades: 1e-12 J .. the energies handled
    ax.axvspan(-1e-9, 0.0, color="r", alpha=0.15, label="tolerance: -1e-9 J")
    ax.axvline(-1e-9, color="r", ls="--")
    ax.set_xlabel("min passivity margin [J] (symlog; clipped at -1e-6)")
    ax.set_ylabel("scenarios")
    ax.set_title(f"passive: {100 * df['passive'].mean():.2f} % of {len(df)}")
    ax.legend()
    fig.tight_layout()
    figs["passivity_margin_hist.png"] = fig
    return figs

"""Figures say what the metrics say: units, scales and ticks (the plotting functions return Figures)."""
import numpy as np
import pandas as pd

from tdpa_jax.engines.sampling import log_axes
from tdpa_jax.io import plots


def test_sweep_maps_draw_log_distributed_axes_on_a_log_scale():
    rng = np.random.default_rng(0)
    n = 200
    df = pd.DataFrame({"K": 10 ** rng.uniform(-3, 0, n), "rtt_ms": rng.uniform(0, 500, n),
                       "drift_rms": rng.uniform(0.1, 1, n), "peak_slave_force": rng.uniform(1, 2, n),
                       "min_passivity_margin": rng.uniform(0, 1, n), "passive": np.ones(n, bool)})
    params = {"K": {"dist": "log_uniform", "low": 1e-3, "high": 1.0}, "rtt_ms": {"dist": "uniform", "low": 0, "high": 500}}
    assert log_axes(["K", "rtt_ms"], params) == ["K"]
    fig = plots.sweep_figures(df, ["K", "rtt_ms"], log_axes=log_axes(["K", "rtt_ms"], params))["drift_force_map.png"]
    ax = fig.axes[0]
    assert (ax.get_xscale(), ax.get_yscale(), ax.get_xlabel()) == ("log", "linear", "K")
    linear = plots.sweep_figures(df, ["K", "rtt_ms"])["drift_force_map.png"]
    assert linear.axes[0].get_xscale() == "linear"


def test_the_rotary_before_after_is_labelled_in_rad_and_n_m_and_iterations_are_whole():
    t = np.linspace(0, 1, 11)
    trace = {"t": t, **{k: np.zeros((11, 1)) for k in ("x_master", "x_slave", "drift", "force_slave")}}
    fig = plots.before_after_figure({"initial": trace, "tuned": trace}, "x")
    assert "[rad]" in fig.axes[0].get_ylabel() and "[N m]" in fig.axes[2].get_ylabel()
    translational = {k: (np.zeros((11, 3)) if k != "t" else t) for k in trace}
    assert "[N]" in plots.before_after_figure({"a": translational}, "x").axes[2].get_ylabel()
    rows = [{"iteration": i, "loss": 1.0 / (i + 1), "K": 0.1} for i in range(3)]
    fig = plots.tuning_figure(rows, ["K"])
    ticks = fig.axes[1].get_xticks()
    assert np.allclose(ticks, np.round(ticks))


def test_the_passivity_histogram_shows_every_scenario_on_a_symlog_axis():
    margin = np.array([-2.5e-10, -2.4e-10, 0.0, 1e-6, 3e-3, 12.0])
    df = pd.DataFrame({"min_passivity_margin": margin, "passive": np.ones(6, bool)})
    fig = plots.sweep_figures(df, [])["passivity_margin_hist.png"]
    ax = fig.axes[0]
    assert ax.get_xscale() == "symlog"
    heights = [bar.get_height() for container in ax.containers for bar in container]
    assert sum(heights) == len(margin)
    # margins decades apart land in different bars (60 linear bins put the five smallest in one)
    assert sum(h > 0 for h in heights) >= 4


def test_totals_over_the_axes_are_drawn_once_in_the_3dof_case_figure():
    T, n = 11, 3
    traj = {"t": np.linspace(0, 1, T), **{k: np.ones((T, n)) for k in ("x_master", "x_slave", "x_delayed", "force_master",
                                                                         "force_slave")},
            **{k: np.ones((T, 1)) for k in ("energy_in_slave", "energy_out_master", "energy_pc_master", "energy_in_master",
                                            "energy_out_slave", "energy_pc_slave")},
            "energy_drift_comp": np.linspace(0, 1, T)}
    fig = plots.euclidean_case_figure(traj, "x", rotary=False)
    grid = np.array(fig.axes).reshape(4, n)
    labels = [[line.get_label() for line in ax.lines] for ax in grid[3]]
    assert sum("$E_{ad}$" in label for column in labels for label in column) == 1  # once, not per axis
    assert all(not ax.lines for ax in grid[2:, 1:].ravel())  # the coupled totals only in the first column


def test_the_envelope_keeps_every_windows_extremes_and_the_trace_is_drawn_through_them():
    """core.scanning's min-max decimation on a toy step: the sample is the plain decimation's, the bounds
    the window's min and max over every step (a spike between samples survives), and plots.trace
    draws through the bounds."""
    from typing import NamedTuple

    import jax.numpy as jnp

    from tdpa_jax.core.scanning import recorded_scan, trajectory_arrays

    class Out(NamedTuple):
        t: jnp.ndarray
        force: jnp.ndarray
        active: jnp.ndarray

    def step(k):
        k = k + 1
        return k, Out(0.1 * k, jnp.where(k == 13, 50.0, jnp.sin(1.3 * k)), k % 3 == 0)

    _, plain = recorded_scan(step, jnp.int32(0), 23, 5)
    _, envelope = recorded_scan(step, jnp.int32(0), 23, 5, envelope=True)
    arrays = trajectory_arrays(envelope)
    full = np.where(np.arange(1, 21) == 13, 50.0, np.sin(1.3 * np.arange(1, 21))).reshape(4, 5)
    np.testing.assert_allclose(arrays["force"], np.asarray(plain.force))
    np.testing.assert_allclose(arrays["force_min"], full.min(axis=1), rtol=1e-6)
    np.testing.assert_allclose(arrays["force_max"], full.max(axis=1), rtol=1e-6)
    assert arrays["force_max"].max() == 50.0 and np.asarray(plain.force).max() < 1.0  # the spike at step 13
    assert "t_min" not in arrays and arrays["active_max"].all() and not arrays["active_min"].any()
    fig, ax = plots._subplots()
    line, = plots.trace(ax, arrays, "force")
    assert line.get_ydata().max() == 50.0 and len(line.get_xdata()) == 8


def test_grid_axes_get_metric_lines_and_every_swept_axis_its_unit():
    """A numeric grid (few values) is drawn as metric-against-parameter lines with a min-max band, one
    line per value of the other axis; the labels carry the units written in the case model."""
    from tdpa_jax.engines.reference import parameter_labels

    rtt = np.repeat([0.0, 100.0, 200.0, 500.0], 6)
    comp = np.tile(["none", "gain", "accumulator"], 8)
    df = pd.DataFrame({"rtt_ms": rtt, "compensator": comp, "drift_rms": 1e-3 * (1 + rtt) * (comp == "none") + 1e-3,
                       "peak_slave_force": np.linspace(1, 2, 24)})
    labels = parameter_labels("teleop", ["rtt_ms", "master.damping", "channel.forward.loss"])
    assert labels == {"rtt_ms": "rtt_ms [ms]", "master.damping": "master.damping [N m s/rad]",
                      "channel.forward.loss": "channel.forward.loss"}
    assert parameter_labels("teleop", ["slave_pd.stiffness"], rotary=False)["slave_pd.stiffness"] == "slave_pd.stiffness [N/m]"
    from tdpa_jax.engines.reference import one_unit

    assert (one_unit("drift RMS [rad or m]", True), one_unit("peak [N m or N]", False)) == ("drift RMS [rad]", "peak [N]")
    fig = plots.sweep_figures(df, ["rtt_ms", "compensator"], labels=labels)["drift_force_map.png"]
    ax = fig.axes[0]
    assert ax.get_xlabel() == "rtt_ms [ms]" and len(ax.lines) == 3  # one line per compensator
    none = next(line for line in ax.lines if line.get_label().endswith("none"))
    np.testing.assert_allclose(none.get_xdata(), [0, 100, 200, 500])
    np.testing.assert_allclose(none.get_ydata(), 1e-3 * (2 + np.array([0, 100, 200, 500])))
    assert ax.get_yscale() == "log"  # the drift spans decades


def test_axis_label_notes_are_the_reference_pages_notes():
    """The axis labels read one key's note along its path of models; the reference pages read them all:
    the same note for every key of every kind."""
    from tdpa_jax.engines import reference
    from tdpa_jax.kinds import KINDS

    for kind, spec in KINDS.items():
        for key, *_, note in reference._rows(spec.case_model):
            assert reference._field_note(spec.case_model, key) == note, (kind, key)
        assert reference._field_note(spec.case_model, "master.no_such_field") == ""


def _case_traj(T=50, n=1, scale=1.0):
    keys = ("x_master", "x_slave", "x_delayed", "force_master", "force_slave")
    energies = ("energy_in_slave", "energy_out_master", "energy_pc_master", "energy_in_master", "energy_out_slave",
                "energy_pc_slave")
    t = np.linspace(0, 1, T)
    return {"t": t, **{k: scale * np.sin(t[:, None] * (i + 1)) * np.ones((T, n)) for i, k in enumerate(keys)},
            **{k: scale * np.cumsum(np.ones((T, 1)), 0) for k in energies}, "energy_drift_comp": np.zeros(T)}


def test_figures_drawn_by_worker_processes_are_the_same_files_in_the_same_order():
    """io.figure_workers: deferred figures drawn by spawned workers while this process draws others give
    exactly the bytes of drawing everything here, keyed in the caller's order (the CLI's default path)."""
    from tdpa_jax.io.figure_workers import FigureWorkers

    figures = {f"case-{i}.png": plots.deferred(plots.euclidean_case_figure, _case_traj(scale=i + 1), f"case {i}",
                                               rotary=True) for i in range(5)}
    figures["eager.png"] = plots.euclidean_case_figure(_case_traj(scale=9.0), "eager", rotary=False)
    alone = plots.encode_all(figures, workers=1)
    with FigureWorkers(3) as workers:
        assert workers._pool is not None  # the workers did start (pytest's __main__ can be re-imported)
        shared = plots.encode_all(figures, workers=workers)
    assert list(shared) == list(figures)
    assert shared == alone
    assert len(set(alone.values())) == len(alone)  # six different figures, not one drawn six times

"""The P-F loop: passivity over randomised scenarios, transparency at zero delay, the drift law's
contraction inside the loop, coupled == concatenated in 1-DoF, vmap == loop, no recompilation."""
import jax
import numpy as np
import pytest

from tdpa_jax.io import config
from tdpa_jax import kinds
from tdpa_jax.kinds import scenario
from tdpa_jax.loops import teleop

from conftest import as_float32, scan_unrolls, scan_unrolls_by_platform

rng = np.random.default_rng(7)
SEEDED_DRAWS = 2400  # scenario i of test_float32_pcs_act_where_float64_ones_do draws from default_rng(2400 + i)


def _random_case(i, dof, draws=None):
    rng = globals()["rng"] if draws is None else draws  # the module's generator unless the caller brings one
    vec = lambda lo, hi: [float(v) for v in rng.uniform(lo, hi, dof)] if dof > 1 else float(rng.uniform(lo, hi))
    ch = lambda: {
        "delay_ms": float(rng.uniform(0, 1000)),
        "jitter_ms": float(rng.choice([0.0, rng.uniform(0, 80)])),
        "loss": float(rng.uniform(0, 0.5)),
        "loss_model": str(rng.choice(["bernoulli", "gilbert_elliott"])),
        "p_good_to_bad": float(rng.uniform(0, 0.1)),
        "p_bad_to_good": float(rng.uniform(0.05, 0.5)),
        "loss_bad": float(rng.uniform(0.5, 1.0)),
    }
    comp = str(rng.choice(["none", "accumulator", "gain"]))
    return {
        "name": f"random{i}", "seed": i, "compensator": comp, "K": float(10 ** rng.uniform(-4, np.log10(1.99))),
        "channel": {"forward": ch(), "backward": ch()},
        "master": {"mass": vec(0.005, 0.5), "damping": vec(0.0, 2.0)},
        "slave": {"mass": vec(0.005, 0.5), "damping": vec(0.0, 2.0)},
        "operator": {"stiffness": vec(1, 300), "damping": vec(0, 3), "offset": vec(-0.5, 0.5), "amplitude": vec(0, 2),
                     "frequency": vec(0.1, 3), "phase": vec(0, 6)},
        "wall": {"position": float(rng.uniform(-0.5, 1.0)), "stiffness": float(rng.uniform(0, 3000)), "damping": float(rng.uniform(0, 5))},
        "slave_pd": {"stiffness": vec(0.5, 300), "damping": vec(0.0, 5)},
    }


def _study(cases, dof=1, pc="coupled", duration=3.0, record_every=0, max_delay_ms=1100):
    raw = {"name": "t", "sim": {"dt": 0.001, "duration": duration, "dof": dof, "pc": pc, "record_every": record_every,
                                "max_delay_ms": max_delay_ms}, "cases": cases}
    return config.parse_study(raw)


def _run(study, **cfg_overrides):
    params, axes = scenario.study_params(study)
    cfg = scenario.loop_config(study, **cfg_overrides)
    summary, traj = teleop.batched_rollout(cfg, params, axes)
    return params, axes, cfg, summary, traj


@pytest.fixture(scope="module")
def random_1dof():
    study = _study([_random_case(i, 1) for i in range(24)])
    return study, _run(study)


@pytest.mark.parametrize("dof,pc", [(3, "coupled"), (3, "concatenated")])
def test_passivity_randomised_multi_dof(dof, pc):
    study = _study([_random_case(i, dof) for i in range(8)], dof=dof, pc=pc)
    summary = _run(study)[3]
    margin = np.asarray(summary.min_passivity_margin)
    assert np.all(margin >= -1e-9), margin
    assert np.all(np.asarray(summary.finite))


def test_passivity_randomised_1dof(random_1dof):
    _, (_, _, _, summary, _) = random_1dof
    margin = np.asarray(summary.min_passivity_margin)
    assert np.all(margin >= -1e-9), margin
    # the scenarios are hard enough that the PCs actually work
    assert np.mean(np.asarray(summary.pc_fraction_slave) > 0.01) > 0.5


def test_vmap_equals_loop_and_no_recompile(random_1dof):
    study, (params, axes, cfg, summary, _) = random_1dof
    single = jax.jit(teleop.rollout, static_argnums=0)
    for i in (0, 5, 17):
        p_i = jax.tree_util.tree_map(lambda x, a: x[i] if a == 0 else x, params, axes)
        s_i = single(cfg, p_i)[1]
        for name, a, b in zip(teleop.Summary._fields, s_i, summary):
            # A PC switch at W = 0 to within rounding may flip between the two compilations
            # (it dissipates ~1e-16 J); the activation counts get a few steps of slack.
            atol = 3e-3 if name.startswith("pc_fraction") else 1e-11
            # (and such a flip moves the drift by ~1e-8 relative over the run)
            np.testing.assert_allclose(np.asarray(a), np.asarray(b)[i], rtol=1e-6, atol=atol, err_msg=name)
    before = teleop.batched_rollout._cache_size()
    shuffled = jax.tree_util.tree_map(lambda x, a: x[::-1] if a == 0 else x, params, axes)
    jax.block_until_ready(teleop.batched_rollout(cfg, shuffled, axes))
    assert teleop.batched_rollout._cache_size() == before


def test_float32_pcs_act_where_float64_ones_do():
    """A float32 rollout (GPU sweeps) switches its PCs at the steps float64 does: E_in is carried as hi + lo
    and the PCs let pass only rounding of this step's energies (passivity's docstring). 32 random scenarios
    x 5 s of their own draws: the median |float32 - float64| of the PC step fractions is below 1e-5 (measured
    1e-8 / 3e-8; when the allowance followed the run's cumulative energies, 6e-4 / 2e-4: the float32 PCs acted
    later and in bursts), and no float32 margin falls below -1e-9 J (measured -2.4e-10 J; then -7.8e-3 J:
    deficits of that size passed as rounding). Figures: bench/experiments/float32_pc_statistics.py 32 5
    --seeded. The median, not a tail: a few scenarios' switching is chaotic in any precision (a
    rounding-level change moves their fractions by 1e-2; see test_vmap_equals_loop_and_no_recompile)."""
    study = _study([_random_case(i, 1, np.random.default_rng(SEEDED_DRAWS + i)) for i in range(32)], duration=5.0)
    params, axes, cfg, summary, _ = _run(study)
    summary32 = teleop.batched_rollout(cfg, as_float32(params), axes)[0]
    for side in ("master", "slave"):
        difference = np.asarray(getattr(summary32, f"pc_fraction_{side}"), float) - \
            np.asarray(getattr(summary, f"pc_fraction_{side}"))
        assert np.median(np.abs(difference)) < 1e-5, (side, difference)
    assert np.asarray(summary.pc_fraction_slave).mean() > 0.2  # the PCs work
    assert np.all(np.asarray(summary32.min_passivity_margin) >= -1e-9), summary32.min_passivity_margin


WALL_CASE = {
    "master": {"mass": 0.02, "damping": 0.05}, "slave": {"mass": 0.02, "damping": 0.05},
    "operator": {"stiffness": 5.0, "damping": 0.2, "offset": 0.95, "amplitude": 0.95, "frequency": 0.25, "phase": -1.5707963},
    "wall": {"position": 1.5, "stiffness": 500.0, "damping": 1.0}, "slave_pd": {"stiffness": 10.0, "damping": 0.3},
}


@pytest.mark.slow
def test_transparency_at_zero_delay():
    """Zero delay, no loss, a passive slave (with the wall): the POs read exactly zero; PCs never act."""
    cases = [dict(WALL_CASE, name=f"c{c}", compensator=c) for c in ("none", "gain")]
    for dof, pc in ((1, "coupled"), (3, "concatenated"), (3, "coupled")):
        cs = cases if dof == 1 else [dict(c, operator=dict(WALL_CASE["operator"], offset=[0.95, 0.1, 0.0], amplitude=[0.95, 0.3, 0.2])) for c in cases]
        params, axes, cfg, summary, _ = _run(_study(cs, dof=dof, pc=pc, duration=6.0, max_delay_ms=10))
        assert np.all(np.asarray(summary.pc_fraction_master) == 0)
        assert np.all(np.asarray(summary.pc_fraction_slave) == 0)
        assert np.all(np.asarray(summary.drift_max) == 0)
        # float32: E_in carried as hi + lo (passivity's docstring), so the received increments are the sent
        # ones and the POs read zero to well below the PCs' 2.5e-10 J floor (with E_in alone: -1e-7 J)
        summary32 = teleop.batched_rollout(cfg, as_float32(params), axes)[0]
        assert np.all(np.asarray(summary32.pc_fraction_master) == 0)
        assert np.all(np.asarray(summary32.pc_fraction_slave) == 0)
        assert np.all(np.asarray(summary32.min_passivity_margin) >= -1e-9)


def test_drift_contracts_in_the_loop_where_pc_is_inactive():
    """x_err(k) = (1 - K) x_err(k-1) at every step where the slave PC does not act (3.32), and the
    accumulator (K = 1) empties the drift in one such step."""
    cases = [dict(WALL_CASE, name=f"K{k}", compensator="gain", K=k, rtt_ms=200) for k in (0.0025, 0.3)]
    cases.append(dict(WALL_CASE, name="acc", compensator="accumulator", rtt_ms=200))
    study = _study(cases, duration=5.0, record_every=1, max_delay_ms=100)
    _, _, _, summary, traj = _run(study)
    drift, active = np.asarray(traj.drift)[..., 0], np.asarray(traj.pc_active_slave)
    for i, K in enumerate((0.0025, 0.3, 1.0)):
        free = ~active[i, 1:]
        assert free.sum() > 500 and (~free).sum() > 100  # both regimes occur
        np.testing.assert_allclose(drift[i, 1:][free], (1 - K) * drift[i, :-1][free], rtol=1e-9, atol=1e-15)


@pytest.mark.slow
def test_coupled_equals_concatenated_in_1dof_loop():
    cases = [dict(WALL_CASE, name=f"c{c}", compensator=c, rtt_ms=200, channel={"forward": {"loss": 0.1, "jitter_ms": 10}})
             for c in ("none", "accumulator", "gain")]
    a = _run(_study(cases, pc="coupled", duration=4.0, record_every=10, max_delay_ms=120))
    b = _run(_study(cases, pc="concatenated", duration=4.0, record_every=10, max_delay_ms=120))
    for name, x, y in zip(teleop.StepOutput._fields, a[4], b[4]):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-9, atol=1e-12, err_msg=name)


@pytest.mark.slow
def test_deterministic_channel_path_is_the_random_path_without_draws():
    """With no loss and no jitter the rollout skips the per-packet draws (LoopConfig.random_channel): the
    results are bit for bit those of the random path; any loss or jitter, in a case or swept, keeps the draws."""
    study = kinds.resolve_study("ch3-1dof-wall")
    study = study.model_copy(update={"sim": study.sim.model_copy(update={"duration": 1.0, "record_every": 50})})
    params, axes = scenario.study_params(study)
    cfg = scenario.loop_config(study)
    assert not cfg.random_channel
    fast = teleop.batched_rollout(cfg, params, axes)
    drawn = teleop.batched_rollout(cfg._replace(random_channel=True), params, axes)
    for a, b in zip(jax.tree.leaves(fast), jax.tree.leaves(drawn)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    lossy = study.model_copy(update={"cases": [study.cases[0].model_copy(update={"channel": config.ChannelsSpec(
        forward=config.ChannelSpec(loss=0.1))})] + study.cases[1:]})
    assert scenario.loop_config(lossy).random_channel
    from tdpa_jax.kinds.teleop import sweep_loop_config
    from tdpa_jax.engines.sampling import load_sweep, sweep_study

    sweep = load_sweep("mc-1dof-stability")
    assert sweep_loop_config(sweep, sweep_study(sweep)).random_channel  # the base is lossless, the sweep is not


def _copies_in_loop_bodies(compiled_text: str, shape) -> int:
    """The copy instructions with a result of ``shape`` in the while-loop bodies of a compiled program's HLO."""
    import re

    computations, name = {}, None
    for line in compiled_text.splitlines():
        if line and not line.startswith(" ") and line.rstrip().endswith("{"):
            name = line.split()[1] if line.startswith("ENTRY") else line.split()[0]
        elif name is not None:
            computations.setdefault(name, []).append(line)
    bodies = set(re.findall(r"body=(%[\w.\-]+)", compiled_text))
    pattern = re.compile(r"= [a-z0-9]+\[" + ",".join(map(str, shape)) + r"\]\{[0-9,]*\} copy\(")
    return sum(bool(pattern.search(line)) for body in bodies for line in computations.get(body, []))


@pytest.mark.slow
@pytest.mark.parametrize("unroll", [1, 2])
def test_each_step_writes_the_rings_in_place_unrolled_or_not(monkeypatch, unroll):
    """The loop body holds no copy of a channel's ring buffer, also with every scan unrolled 2 steps an iteration
    (as bench_1dof.py --unroll). Unrolled, XLA fused one step's due-row read into the next step's consumers and
    copied both rings every iteration: 4 copies of 8.7 GB a ring at 2^20 (bench/RESULTS.md, session 27);
    ``channel.energy_phase`` makes those reads inputs of the next write."""
    draws = np.random.default_rng(27)  # not the module's generator: the later tests keep their cases
    study = _study([_random_case(i, 1, draws) for i in range(3)])
    params, axes = scenario.study_params(study)
    cfg = scenario.loop_config(study, steps=50 + unroll)  # its own static config: jit traces it anew, unrolled
    state = jax.eval_shape(lambda p: jax.vmap(lambda q: teleop.init(cfg, q), in_axes=(axes,))(p), params)
    shapes = {state.forward.ring.shape, state.backward.ring.shape}
    plain = jax.lax.scan
    monkeypatch.setattr(jax.lax, "scan", lambda *a, **k: plain(*a, **{**k, "unroll": unroll}))
    traced = teleop.batched_rollout.trace(cfg, params, axes)
    assert unroll in set(scan_unrolls(traced.jaxpr.jaxpr))  # the rollout's scan was traced unrolled
    text = traced.lower().compile().as_text()
    for shape in shapes:
        assert _copies_in_loop_bodies(text, shape) == 0, shape


def test_a_sweeps_rollout_unrolls_its_scan_off_the_cpu_only(monkeypatch):
    """Without a trajectory (a sweep's chunk) the rollout's scan is unrolled ``UNROLL_OFF_CPU`` steps in the
    program's non-CPU branch and not on the CPU; with a trajectory there is one plain scan nest and no platform
    branch. Both branches give the recorded run's summaries (the GPU's branch run here on the CPU)."""
    draws = np.random.default_rng(30)
    study = _study([_random_case(i, 1, draws) for i in range(2)], duration=0.05)
    params, axes = scenario.study_params(study)
    assert teleop.UNROLL_OFF_CPU > 1
    cfg = scenario.loop_config(study)
    branches = scan_unrolls_by_platform(teleop.batched_rollout.trace(cfg, params, axes).jaxpr.jaxpr)
    assert set(branches) == {("cpu",), None}  # the rollout's scan first, then the scans inside its step
    assert (branches[("cpu",)][0], branches[None][0]) == (1, teleop.UNROLL_OFF_CPU)
    assert branches[("cpu",)][1:] == branches[None][1:]
    recording = scenario.loop_config(study, record_every=5)
    assert scan_unrolls_by_platform(teleop.batched_rollout.trace(recording, params, axes).jaxpr.jaxpr) == {}
    summary, _ = teleop.batched_rollout(cfg, params, axes)
    recorded, _ = teleop.batched_rollout(recording, params, axes)
    for got, expected in zip(jax.tree.leaves(summary), jax.tree.leaves(recorded)):
        np.testing.assert_array_equal(np.asarray(got), np.asarray(expected))
    monkeypatch.setattr(jax.lax, "platform_dependent", lambda *args, cpu, default: default(*args))
    off_cpu = scenario.loop_config(study, steps=cfg.steps + 1)  # its own static config: traced anew, patched
    unrolled, _ = teleop.batched_rollout(off_cpu, params, axes)
    plain, _ = teleop.batched_rollout(recording._replace(steps=off_cpu.steps), params, axes)
    assert scan_unrolls_by_platform(teleop.batched_rollout.trace(off_cpu, params, axes).jaxpr.jaxpr) == {}
    for got, expected in zip(jax.tree.leaves(unrolled), jax.tree.leaves(plain)):  # an odd count: 1 + 2 x (n/2)
        np.testing.assert_allclose(np.asarray(got), np.asarray(expected), rtol=1e-12, atol=1e-15)


@pytest.mark.slow
def test_every_summary_metric_has_a_finite_derivative_at_rest():
    """d(summary)/dK is finite for every metric, also where the drift and the forces are exactly 0 (zero
    delay: the norms and square roots of the metrics sit at 0, where jnp.linalg.norm's derivative is 0/0),
    and by reverse mode one metric at a time: a NaN there poisons any gradient that carries a zero cotangent
    through the metric (a packed or custom VJP of the step, a loss mixing metrics)."""
    cases = [dict(WALL_CASE, name=f"rtt{rtt}", compensator="gain", K=0.05, rtt_ms=rtt) for rtt in (0, 100)]
    study = _study(cases, duration=0.3, max_delay_ms=60)
    params, axes = scenario.study_params(study)
    cfg = scenario.loop_config(study)
    fields = [f for f in teleop.Summary._fields if not f.startswith(("pc_", "finite", "contact_count"))]

    def metrics(K, i):
        p_i = jax.tree_util.tree_map(lambda x, a: x[i] if a == 0 else x, params, axes)
        summary = teleop.rollout(cfg, p_i._replace(comp_gain=K * np.eye(1)))[1]
        return [getattr(summary, f) for f in fields]

    for i in range(2):
        values = metrics(0.05, i)
        assert all(np.all(np.isfinite(np.asarray(v))) for v in values)
        if i == 0:
            assert float(values[fields.index("drift_max")]) == 0.0  # the at-rest case really sits at 0
        for name, d in zip(fields, jax.jit(jax.jacrev(metrics), static_argnums=1)(0.05, i)):
            assert np.all(np.isfinite(np.asarray(d))), (cases[i]["name"], name)


def test_master_torque_limit_the_po_counts_the_applied_torque():
    """With the master's motor limited below what the impedance PC asks, the master PO's energy account
    (E_in - E_out + E_PC, cumulative) is the energy the applied torque took from the master, step by step,
    and no applied torque exceeds the limit; the steps clipped are counted."""
    from tdpa_jax import kinds
    from tdpa_jax.io.config import parse_overrides
    from tdpa_jax.kinds import scenario

    study = kinds.resolve_study("ch3-1dof-wall", parse_overrides([
        "defaults.master.force_limit=0.4", "sim.record_every=1", "sim.duration=6.0", 'grid.compensator=["none"]']))
    params, axes = scenario.study_params(study)
    summary, tr = teleop.batched_rollout(scenario.loop_config(study), params, axes)
    tr = {k: np.asarray(v) for k, v in tr._asdict().items()}
    assert np.abs(tr["force_master"]).max() <= 0.4
    assert np.all(np.asarray(summary.saturation_fraction_master) > 0.002)
    dt = study.sim.dt
    counted = tr["energy_in_master"][..., 0] - tr["energy_out_master"][..., 0] + tr["energy_pc_master"][..., 0]
    applied = np.cumsum(-dt * tr["force_master"][..., 0] * tr["v_port_master"][..., 0], axis=-1)
    np.testing.assert_allclose(counted, applied, rtol=1e-9, atol=1e-12)

"""core.scanning: the batched rollout with its initial state broadcast gives vmap's numbers; the checkpointed
scan's gradients and its memory-optimal segment; the CLI's CPU flags for MJX programs."""
import jax
import jax.numpy as jnp
import numpy as np

from tdpa_jax.core.scanning import batched_from_start, checkpointed_scan, memory_optimal_segment, recorded_scan


def _toy(params):
    """A rollout whose carries start unbatched (a step counter, a zero accumulator) and become batched
    through the batched gain, beside one that starts batched (x, from the batched x0)."""
    def start(p):
        return {"k": jnp.array(0, jnp.int32), "x": p["x0"] * jnp.ones(2), "acc": jnp.zeros(())}

    def run_from(p, state):
        def step(s):
            x = s["x"] * p["shared"] + p["gain"] * jnp.sin(s["k"].astype(s["x"].dtype))
            out = {"x": x, "k": s["k"]}
            return {"k": s["k"] + 1, "x": x, "acc": s["acc"] + x.sum()}, out

        final, records = recorded_scan(step, state, 23, 4, envelope=True)
        return final, records

    return start, run_from


def test_batched_from_start_is_vmap_of_the_whole_rollout():
    params = {"x0": jnp.linspace(0.5, -0.3, 5), "shared": jnp.array(0.97), "gain": jnp.linspace(0.1, 1.0, 5)}
    in_axes = {"x0": 0, "shared": None, "gain": 0}
    start, run_from = _toy(params)
    expected = jax.jit(jax.vmap(lambda p: run_from(p, start(p)), in_axes=(in_axes,)))(params)
    got = jax.jit(batched_from_start(start, run_from, in_axes))(params)
    assert jax.tree.structure(got) == jax.tree.structure(expected)
    for g, e in zip(jax.tree.leaves(got), jax.tree.leaves(expected)):
        assert g.shape == e.shape and g.shape[0] == 5
        np.testing.assert_array_equal(np.asarray(g), np.asarray(e))
    # every instance is its own unbatched rollout
    one = jax.jit(lambda p: run_from(p, start(p)))({**params, "x0": params["x0"][3], "gain": params["gain"][3]})
    for g, e in zip(jax.tree.leaves(got), jax.tree.leaves(one)):
        np.testing.assert_allclose(np.asarray(g)[3], np.asarray(e), rtol=1e-14, atol=0)


def test_the_cpu_flags_for_mjx_programs_keep_what_the_user_set():
    """cli.cpu_mjx_xla_flags adds fusion off and LLVM's expensive passes off, each unless the user's
    XLA_FLAGS already set it, and keeps the user's other flags."""
    from tdpa_jax.cli import CPU_MJX_XLA_FLAGS, cpu_mjx_xla_flags

    assert cpu_mjx_xla_flags("").split() == list(CPU_MJX_XLA_FLAGS)
    assert {"--xla_disable_hlo_passes=fusion", "--xla_llvm_disable_expensive_passes=true"} <= set(CPU_MJX_XLA_FLAGS)
    user = "--xla_force_host_platform_device_count=4 --xla_llvm_disable_expensive_passes=false"
    flags = cpu_mjx_xla_flags(user).split()
    assert flags[:2] == user.split() and flags[2:] == ["--xla_disable_hlo_passes=fusion"]
    assert cpu_mjx_xla_flags(cpu_mjx_xla_flags("")) == cpu_mjx_xla_flags("")  # idempotent


def _ring_loop(buffer_slots: int):
    """A TDPA-like step: a large carry (a ring buffer the step writes one slot of and reads a delayed one
    from) and a few nonlinear scalars, i.e. few residuals a step against a big carry; and its start."""
    def step(s):
        k, ring, x = s
        delayed = jax.lax.dynamic_index_in_dim(ring, (k + 1) % buffer_slots, keepdims=False)
        x = x + 0.01 * jnp.tanh(3.0 * delayed - x) * jnp.cos(x)
        return (k + 1, jax.lax.dynamic_update_index_in_dim(ring, x, k % buffer_slots, 0), x), None

    def start(gain):
        return jnp.array(0, jnp.int32), jnp.zeros((buffer_slots, 4)), gain * jnp.arange(1.0, 5.0)

    return step, start


def _final_x_sq(gain, step, start, steps, segment):
    return jnp.sum(checkpointed_scan(step, start(gain), steps, segment)[2] ** 2)


def test_checkpointed_scan_gives_the_plain_scans_gradient_at_every_segment():
    """Segments only change what reverse mode stores, never the derivative: the default segment, none (0),
    one that leaves a tail, and one segment of every step give the gradient of an uncheckpointed scan."""
    step, start = _ring_loop(32)
    steps = 101

    def plain(gain):
        return jnp.sum(jax.lax.scan(lambda s, _: step(s), start(gain), None, length=steps)[0][2] ** 2)

    reference = jax.grad(plain)(0.7)
    assert abs(float(reference)) > 1e-3
    for segment in (None, 0, 7, steps):
        gradient = jax.grad(_final_x_sq)(0.7, step, start, steps, segment)
        np.testing.assert_allclose(gradient, reference, rtol=1e-12)


def test_the_default_segment_follows_the_carry_and_takes_less_memory_than_sqrt_steps():
    """The memory-optimal segment sqrt(steps C / R) grows with the carry C (the ring buffer) against the
    step's residuals R, stays within [1, steps], and a reverse-mode gradient compiled with it needs less
    scratch memory than with the sqrt(steps) segments the scan used before (measured by XLA here)."""
    steps = 4000
    segments = {}
    for slots in (8, 512):
        step, start = _ring_loop(slots)
        segments[slots] = memory_optimal_segment(step, start(1.0), steps)
        assert 1 <= segments[slots] <= steps
    assert segments[512] > 4 * segments[8], segments
    assert segments[512] > 2 * round(steps ** 0.5), segments

    def scratch(segment):  # the last loop's: 512 slots
        gradient = jax.grad(lambda g: _final_x_sq(g, step, start, steps, segment))
        return jax.jit(gradient).lower(0.7).compile().memory_analysis().temp_size_in_bytes

    assert scratch(None) < 0.6 * scratch(round(steps ** 0.5)), (scratch(None), scratch(round(steps ** 0.5)))
    assert memory_optimal_segment(lambda s: (s, None), jnp.ones(3), 10) == 10  # nothing to store: one segment

"""core.scanning: the batched rollout with its initial state broadcast gives vmap's numbers; the CLI's CPU flags for MJX programs."""
import jax
import jax.numpy as jnp
import numpy as np

from tdpa_jax.core.scanning import batched_from_start, recorded_scan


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

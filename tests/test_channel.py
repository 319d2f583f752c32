"""The TDPN ring buffer: delay, loss, hold-last-sample, reordering, and energy bookkeeping."""
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tdpa_jax.core import channel

N_STEPS, MAX_DELAY = 400, 40


def _params(delay=5, jitter=0, loss=0.0, p_gb=0.0, p_bg=1.0, loss_bad=None, trace=(0,), seed=0):
    return channel.ChannelParams(
        delay_steps=jnp.int32(delay), jitter_steps=jnp.int32(jitter), delay_trace=jnp.asarray(trace, jnp.int32),
        p_good_to_bad=jnp.float64(p_gb), p_bad_to_good=jnp.float64(p_bg), loss_good=jnp.float64(loss),
        loss_bad=jnp.float64(loss if loss_bad is None else loss_bad),
        key=jax.random.key_data(jax.random.key(seed)),
    )


@jax.jit
def _drive(params):
    """Send sample = k and energy = k^2 at each step; record what the receiver holds."""

    def body(state, k):
        state, packet, sample = channel.sample_phase(state, jnp.array([k], jnp.float64), k, params)
        state, energy = channel.energy_phase(state, packet, jnp.array([k * k], jnp.float64), k)
        return state, (sample[0], energy[0], state.held_stamp, packet.fresh | packet.direct)

    state = channel.init(1, 1, MAX_DELAY)
    return jax.lax.scan(body, state, jnp.arange(N_STEPS))[1]


def test_constant_delay_is_a_pure_shift():
    for d in (0, 1, 7, MAX_DELAY):
        sample, energy, stamp, _ = map(np.asarray, _drive(_params(delay=d)))
        k = np.arange(N_STEPS)
        expect = np.where(k >= d, k - d, 0)
        np.testing.assert_array_equal(sample, expect)
        np.testing.assert_array_equal(energy, expect**2)


def test_total_loss_holds_nothing_and_bernoulli_rate():
    sample, _, stamp, fresh = map(np.asarray, _drive(_params(loss=1.0)))
    assert not fresh.any() and np.all(sample == 0) and np.all(stamp == -1)
    _, _, _, fresh = map(np.asarray, _drive(_params(loss=0.3, delay=0)))
    assert abs(1 - fresh.mean() - 0.3) < 0.07


def test_hold_last_sample_and_energy_pairing_under_loss_and_jitter():
    sample, energy, stamp, fresh = map(np.asarray, _drive(_params(delay=3, jitter=12, loss=0.4, seed=3)))
    # the held sample and energy are always those of the held timestamp (they travel together)
    held = stamp >= 0
    np.testing.assert_array_equal(sample[held], stamp[held])
    np.testing.assert_array_equal(energy[held], stamp[held] ** 2)
    # newest timestamp wins: the held stamp never goes back; held data are at least 3 steps old
    assert np.all(np.diff(stamp) >= 0)
    k = np.arange(N_STEPS)
    assert np.all(k[held] - stamp[held] >= 3)
    # with nothing fresh the receiver holds the previous sample
    stale = ~fresh[1:]
    np.testing.assert_array_equal(sample[1:][stale], sample[:-1][stale])


def test_jitter_reorders_and_old_packets_are_dropped():
    """With large jitter some packets arrive after a newer one and must be ignored."""
    sample, _, stamp, fresh = map(np.asarray, _drive(_params(delay=0, jitter=30, seed=1)))
    accepted = np.unique(stamp[fresh])
    assert len(accepted) < N_STEPS - 30  # some packets were overtaken and dropped
    age = np.arange(N_STEPS) - stamp
    assert age[stamp >= 0].max() <= 30


def test_delay_trace_and_gilbert_elliott_burst_loss():
    trace = np.concatenate([np.zeros(100), 20 * np.ones(300)]).astype(int)
    _, _, stamp, _ = map(np.asarray, _drive(_params(delay=2, trace=trace)))
    k = np.arange(N_STEPS)
    assert np.all(k[50:100] - stamp[50:100] == 2)
    assert np.all(k[130:] - stamp[130:] == 22)
    # bursty: bad state loses everything, good state nothing; stationary loss p_gb / (p_gb + p_bg)
    _, _, _, fresh = map(np.asarray, _drive(_params(delay=0, p_gb=0.05, p_bg=0.2, loss=0.0, loss_bad=1.0, seed=2)))
    lost = ~fresh
    assert 0.1 < lost.mean() < 0.3
    runs = np.diff(np.flatnonzero(np.diff(lost.astype(int)) != 0))
    assert runs.mean() > 2.0  # losses come in bursts (Bernoulli at 20 % gives runs ~1.25)


@pytest.mark.slow
def test_state_structure_is_stable_and_vmappable():
    state = channel.init(3, 1, 8)
    params = _params(delay=2)

    def one_step(params):
        new, packet, _ = channel.sample_phase(state, jnp.ones(3), jnp.int32(0), params)
        return channel.energy_phase(new, packet, jnp.ones(1), jnp.int32(0))[0]

    new = one_step(params)
    assert jax.tree_util.tree_structure(new) == jax.tree_util.tree_structure(state)
    for a, b in zip(jax.tree_util.tree_leaves(new), jax.tree_util.tree_leaves(state)):
        assert a.shape == b.shape and a.dtype == b.dtype
    batch = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), params)
    out = jax.vmap(one_step)(batch)
    assert out.ring.shape == (2, 9, 3 + 1 + 1)  # sample | energy | stamp


def test_float32_channel_refuses_runs_its_stamps_cannot_count():
    import pytest

    n = channel.MAX_FLOAT32_STAMP
    channel.init(1, 1, 8, jnp.float32, steps=n - 100)  # fits
    with pytest.raises(ValueError, match="allowed range"):
        channel.init(1, 1, 8, jnp.float32, steps=n)
    channel.init(1, 1, 8, jnp.float64, steps=n)  # float64 stamps are exact far beyond


"""The time-delay power network (TDPN, Fig. 3.3) for one direction: a fixed-size ring buffer of packets.

A packet carries the sample (velocity or force, any dimension ``dim``), the sender's cumulative
input energy E_in (3.8) (``energy_dim`` values: 1 for the coupled PO-PC, one per DoF for the
concatenated one) and the send timestamp. Per packet:

- delay d(k) = delay_steps + delay_trace[min(k, L-1)] + U{0..jitter_steps} steps, clipped to the
  static ``max_delay_steps`` (the config layer rejects parameters that could exceed it);
- loss from a Gilbert-Elliott chain (good/bad state, per-state loss probability); Bernoulli loss is
  the special case p_good_to_bad = 0, loss_good = p;
- arrival at step k + d(k) is written to ring slot (k + d) mod N, so delivery costs O(1) per step;
- reordering: the receiver keeps the packet with the newest timestamp and ignores older ones;
- hold-last-sample: with nothing new, the receiver keeps the last sample and its energy.

The held energy is always the sender's energy at the held sample's timestamp, which never exceeds
the true delayed energy, so the observers (3.11)-(3.12) stay conservative under loss and jitter.

One step of a direction has two phases, so that with zero delay both ports see the same
flow/effort pair in the same step (and the POs of a transparent channel read exactly zero):
``send_sample``/``receive_sample`` exchange the samples, then, after each side has computed its
port power, ``send_energy``/``receive_energy`` exchange the energies of those same packets.
Randomness is ``fold_in(params.key, k)``: a scenario's draws depend on its key and the step only.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp


class ChannelParams(NamedTuple):
    """Per-direction channel parameters (all arrays, so they can be swept and batched)."""

    delay_steps: jnp.ndarray  # () int32, base delay
    jitter_steps: jnp.ndarray  # () int32, extra delay uniform in {0..jitter_steps}
    delay_trace: jnp.ndarray  # (L,) int32, time-varying extra delay; [0] for none
    p_good_to_bad: jnp.ndarray  # () Gilbert-Elliott transition probabilities per step
    p_bad_to_good: jnp.ndarray
    loss_good: jnp.ndarray  # () loss probability in the good state (Bernoulli: this alone)
    loss_bad: jnp.ndarray  # () loss probability in the bad state
    key: jnp.ndarray  # (2,) uint32 raw PRNG key of this direction


class ChannelState(NamedTuple):
    ring_sample: jnp.ndarray  # (N, dim)
    ring_energy: jnp.ndarray  # (N, energy_dim)
    ring_stamp: jnp.ndarray  # (N,) int32, send step of the packet in the slot (-1: empty)
    ring_arrival: jnp.ndarray  # (N,) int32, arrival step of the packet in the slot
    held_sample: jnp.ndarray  # (dim,)
    held_energy: jnp.ndarray  # (energy_dim,)
    held_stamp: jnp.ndarray  # () int32
    bad: jnp.ndarray  # () bool, Gilbert-Elliott state
    sent_slot: jnp.ndarray  # () int32, slot of this step's packet (for send_energy)
    sent_ok: jnp.ndarray  # () bool, this step's packet was not lost
    fresh: jnp.ndarray  # () bool, receive_sample accepted a new packet this step
    fresh_slot: jnp.ndarray  # () int32


def init(dim: int, energy_dim: int, max_delay_steps: int, dtype=jnp.float64) -> ChannelState:
    """An empty channel with N = max_delay_steps + 1 slots (static)."""
    n = max_delay_steps + 1
    i32 = jnp.int32
    return ChannelState(
        ring_sample=jnp.zeros((n, dim), dtype),
        ring_energy=jnp.zeros((n, energy_dim), dtype),
        ring_stamp=jnp.full((n,), -1, i32),
        ring_arrival=jnp.full((n,), -1, i32),
        held_sample=jnp.zeros((dim,), dtype),
        held_energy=jnp.zeros((energy_dim,), dtype),
        held_stamp=jnp.array(-1, i32),
        bad=jnp.array(False),
        sent_slot=jnp.array(0, i32),
        sent_ok=jnp.array(False),
        fresh=jnp.array(False),
        fresh_slot=jnp.array(0, i32),
    )


def packet_delay_and_loss(bad, k, params: ChannelParams, max_delay_steps: int):
    """The delay (steps) and loss of the packet sent at step k, and the next Gilbert-Elliott state."""
    u_transition, u_loss, u_jitter = jax.random.uniform(
        jax.random.fold_in(jax.random.wrap_key_data(params.key), k), (3,)
    )
    bad_next = jnp.where(bad, u_transition >= params.p_bad_to_good, u_transition < params.p_good_to_bad)
    lost = u_loss < jnp.where(bad_next, params.loss_bad, params.loss_good)
    jitter = jnp.minimum(jnp.floor(u_jitter * (params.jitter_steps + 1)).astype(jnp.int32), params.jitter_steps)
    delay = jnp.clip(deterministic_delay(k, params, max_delay_steps) + jitter, 0, max_delay_steps)
    return delay, lost, bad_next


def _write_row(ring, slot, row, ok):
    old = jax.lax.dynamic_index_in_dim(ring, slot, keepdims=False)
    return jax.lax.dynamic_update_index_in_dim(ring, jnp.where(ok, row, old), slot, 0)


def deterministic_delay(k, params: ChannelParams, max_delay_steps: int):
    """The delay of the packet sent at step k when the channel has no loss and no jitter."""
    trace = params.delay_trace[jnp.minimum(k, params.delay_trace.shape[0] - 1)]
    return jnp.clip(params.delay_steps + trace, 0, max_delay_steps)


def send_sample(state: ChannelState, sample, k, params: ChannelParams, random: bool = True) -> ChannelState:
    """Phase 1 at the sender: schedule this step's sample for arrival at k + d(k) unless it is lost.

    ``random=False`` (static) skips the per-packet draws, for channels whose loss and jitter are zero:
    the same delays and no losses as the random path gives them, without the threefry work (75 % of
    the 1-DoF loop's time on a CPU).

    Packets are sent in timestamp order, so a packet overwriting an earlier one due at the same
    step is always the newer one (reordering rule). A slot's previous occupant, if due at another
    step, was already delivered, since all delays are below the ring size.
    """
    n = state.ring_stamp.shape[0]
    if random:
        delay, lost, bad = packet_delay_and_loss(state.bad, k, params, n - 1)
    else:
        delay, lost, bad = deterministic_delay(k, params, n - 1), jnp.array(False), state.bad
    arrival = k + delay
    slot = arrival % n
    ok = ~lost
    return state._replace(
        ring_sample=_write_row(state.ring_sample, slot, sample, ok),
        ring_stamp=_write_row(state.ring_stamp, slot, jnp.asarray(k, jnp.int32), ok),
        ring_arrival=_write_row(state.ring_arrival, slot, arrival.astype(jnp.int32), ok),
        bad=bad,
        sent_slot=slot.astype(jnp.int32),
        sent_ok=ok,
    )


def receive_sample(state: ChannelState, k):
    """Phase 1 at the receiver: take the packet due now if it is newer than the held one.

    Returns (state, held sample, age in steps of the held sample).
    """
    n = state.ring_stamp.shape[0]
    slot = (k % n).astype(jnp.int32)
    stamp = state.ring_stamp[slot]
    fresh = (state.ring_arrival[slot] == k) & (stamp > state.held_stamp)
    held_sample = jnp.where(fresh, state.ring_sample[slot], state.held_sample)
    held_stamp = jnp.where(fresh, stamp, state.held_stamp)
    state = state._replace(held_sample=held_sample, held_stamp=held_stamp, fresh=fresh, fresh_slot=slot)
    return state, held_sample


def send_energy(state: ChannelState, energy) -> ChannelState:
    """Phase 2 at the sender: attach the sender's cumulative input energy to this step's packet."""
    return state._replace(ring_energy=_write_row(state.ring_energy, state.sent_slot, energy, state.sent_ok))


def receive_energy(state: ChannelState):
    """Phase 2 at the receiver: the energy that travelled with the held sample."""
    held_energy = jnp.where(state.fresh, state.ring_energy[state.fresh_slot], state.held_energy)
    return state._replace(held_energy=held_energy), held_energy

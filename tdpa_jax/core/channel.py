"""The time-delay power network (TDPN, Fig. 3.3) for one direction: a fixed-size ring buffer of packets.

A packet carries the sample (velocity or force, any dimension ``dim``), the sender's cumulative
input energy E_in (3.8) (``energy_dim`` values: 1 for the coupled PO-PC, one per DoF for the
concatenated one; in float32 twice as many, E_in as hi + lo: ``passivity.payload``) and the send
timestamp. Per packet:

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
``sample_phase`` decides this step's packet (delay, loss) and hands the receiver the newest sample
due by now; after each side has computed its port power, ``energy_phase`` hands it the energy of
that same packet and writes this step's whole packet into the ring.
Randomness is ``fold_in(params.key, k)``: a scenario's draws depend on its key and the step only.

Memory layout, for speed (issue 9): one packet is one ring row [sample | energy | stamp], written
once per step with one scatter. Under vmap the write slot differs per instance, so each write is a
scatter, the most expensive kernel of the 1-DoF loop on a GPU (one per ring and phase before: 8 a
step; now 2). The stamp is stored as a float (exact below 2^24 steps in float32: 4.6 h at 1 kHz;
``init`` rejects longer float32 runs). No arrival step is stored: with N = max delay + 1 slots, the
packet in slot k mod N is due now iff its stamp s > k - N (a stale one, due at k - N or earlier, has
s <= k - N), so a stamp comparison tells fresh from stale. A packet with zero delay is handed
over directly in the same step (it is always the newest).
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
    ring: jnp.ndarray  # (N, dim + energy_dim + 1): sample | sender's E_in | send step (float); stamp -1: empty
    due: jnp.ndarray  # (dim + energy_dim + 1,) ring row of slot k mod N, read after step k-1's write
    held_sample: jnp.ndarray  # (dim,)
    held_energy: jnp.ndarray  # (energy_dim,)
    held_stamp: jnp.ndarray  # () int32
    bad: jnp.ndarray  # () bool, Gilbert-Elliott state


class Pending(NamedTuple):
    """What ``sample_phase`` decided, for ``energy_phase`` of the same step (not carried between steps)."""

    sample: jnp.ndarray  # this step's outgoing sample
    slot: jnp.ndarray  # () int32, ring slot of its arrival, N if lost (the write is dropped)
    direct: jnp.ndarray  # () bool, delivered in this same step (zero delay, not lost)
    fresh: jnp.ndarray  # () bool, the receiver took a new packet from the ring this step
    ring_energy: jnp.ndarray  # (energy_dim,) the energy that came with that ring packet


MAX_FLOAT32_STAMP = 2**24  # float32 represents every integer below this exactly


def init(dim: int, energy_dim: int, max_delay_steps: int, dtype=jnp.float64, steps: int | None = None) -> ChannelState:
    """An empty channel with N = max_delay_steps + 1 slots (static).

    ``steps`` (static, optional): the run length, checked against the float32 stamp range."""
    n = max_delay_steps + 1
    if steps is not None and jnp.dtype(dtype) == jnp.float32 and steps + n >= MAX_FLOAT32_STAMP:
        raise ValueError(f"steps = {steps}: a float32 channel stamps packets exactly only up to "
                         f"{MAX_FLOAT32_STAMP - n} steps (allowed range [1, {MAX_FLOAT32_STAMP - n - 1}]); "
                         "run in float64 (JAX_ENABLE_X64=1) or split the run")
    ring = jnp.zeros((n, dim + energy_dim + 1), dtype).at[:, -1].set(-1.0)
    return ChannelState(
        ring=ring,
        due=ring[0],
        held_sample=jnp.zeros((dim,), dtype),
        held_energy=jnp.zeros((energy_dim,), dtype),
        held_stamp=jnp.array(-1, jnp.int32),
        bad=jnp.array(False),
    )


def packet_delay_and_loss(bad, k, params: ChannelParams, max_delay_steps: int):
    """The delay (steps) and loss of the packet sent at step k, and the next Gilbert-Elliott state.

    The uniforms are drawn in jax's default float (x64 on: float64), whatever the parameters' type, so a
    float32 rollout of float32-cast parameters under x64 draws the float64 run's packets (the tuning's
    float32 gradient test compares the two on the same packets). Float32 sweeps trace with x64 off and
    draw float32 uniforms, as ``run --precision float32`` does."""
    u_transition, u_loss, u_jitter = jax.random.uniform(
        jax.random.fold_in(jax.random.wrap_key_data(params.key), k), (3,)
    )
    bad_next = jnp.where(bad, u_transition >= params.p_bad_to_good, u_transition < params.p_good_to_bad)
    lost = u_loss < jnp.where(bad_next, params.loss_bad, params.loss_good)
    jitter = jnp.minimum(jnp.floor(u_jitter * (params.jitter_steps + 1)).astype(jnp.int32), params.jitter_steps)
    delay = jnp.clip(deterministic_delay(k, params, max_delay_steps) + jitter, 0, max_delay_steps)
    return delay, lost, bad_next


def deterministic_delay(k, params: ChannelParams, max_delay_steps: int):
    """The delay of the packet sent at step k when the channel has no loss and no jitter."""
    trace = params.delay_trace[jnp.minimum(k, params.delay_trace.shape[0] - 1)]
    return jnp.clip(params.delay_steps + trace, 0, max_delay_steps)


def sample_phase(state: ChannelState, sample, k, params: ChannelParams, random: bool = True):
    """Phase 1: decide this step's packet (delay, loss) and give the receiver the newest sample due by k.

    Returns (state, Pending, held sample). ``random=False`` (static) skips the per-packet draws, for
    channels whose loss and jitter are zero: the same delays and no losses as the random path gives
    them, without the threefry work (75 % of the 1-DoF loop's time on a CPU).

    Reordering rule: a packet is taken only if it is newer than the held one. Two packets due at the
    same step share a slot; the later write (the newer packet, since packets are sent in timestamp
    order) wins, and a slot's earlier occupant due at another step was already delivered, since all
    delays are below the ring size.
    """
    n, dim = state.ring.shape[0], state.held_sample.shape[0]
    if random:
        delay, lost, bad = packet_delay_and_loss(state.bad, k, params, n - 1)
    else:
        delay, lost, bad = deterministic_delay(k, params, n - 1), jnp.array(False), state.bad
    row = state.due
    stamp = row[-1].astype(jnp.int32)
    fresh = (stamp > k - n) & (stamp > state.held_stamp)  # due now (not stale) and newer than the held one
    direct = (delay == 0) & ~lost
    held_sample = jnp.where(direct, sample, jnp.where(fresh, row[:dim], state.held_sample))
    held_stamp = jnp.where(direct, k, jnp.where(fresh, stamp, state.held_stamp)).astype(jnp.int32)
    slot = jnp.where(lost, n, (k + delay) % n).astype(jnp.int32)
    pending = Pending(sample, slot, direct, fresh, row[dim:-1])
    return state._replace(held_sample=held_sample, held_stamp=held_stamp, bad=bad), pending, held_sample


def energy_phase(state: ChannelState, pending: Pending, energy, k):
    """Phase 2: the receiver gets the energy of the held sample's packet; this step's packet
    (sample, the sender's E_in ``energy``, stamp k) goes into the ring. Returns (state, held energy)."""
    held_energy = jnp.where(pending.direct, energy, jnp.where(pending.fresh, pending.ring_energy, state.held_energy))
    packet = jnp.concatenate([pending.sample, energy, jnp.asarray(k, energy.dtype)[None]])
    # Never taken (a held packet was sent at k or before), but it makes every value read from the due row (the
    # held sample, stamp and energy) an input of this write, so XLA orders those reads before it and writes the
    # ring in place. Without it, a scan unrolled U steps an iteration fused step k's due-row read into step
    # k + 1's consumers and copied both rings every iteration (8.7 GB a ring at 2^20: bench/RESULTS.md, session 27).
    held = jnp.concatenate([state.held_sample, held_energy, state.held_stamp.astype(energy.dtype)[None]])
    packet = jnp.where(state.held_stamp > k, held, packet)
    ring = state.ring.at[pending.slot].set(packet, mode="drop")  # slot N (lost): no write
    # the row due next step is read after this write: reading a ring before writing it in the same
    # step made XLA:CPU copy the whole ring every step (20x slower); a packet sent at k + 1 can only
    # arrive later than k + 1 or directly, so nothing it needs is missing from this row
    due = ring[(k + 1) % ring.shape[0]]
    return state._replace(ring=ring, due=due, held_energy=held_energy), held_energy

"""What the channel's ring buffer costs a step in two memory layouts (issue 22 item 1: the ring's scatter and
row read were half the 1-DoF loop's kernel time on an H200, bench/results/profile_h200_1dof_full_packed_ring.txt).

The library's rings are per instance, (N, row), so under vmap the batch is the major axis: (B, N, row). One
instance's ring rows are N * row floats apart, so neither the shared-slot read of the due row (slot k+1 mod N,
the same for every instance) nor the per-instance write coalesces. Slot-major, (N, B, row), makes the read one
contiguous block, and the write contiguous wherever neighbouring instances share a slot; blocked, (B/G, N, G,
row), makes the read G-row runs and keeps each write inside its block's N * G rows.

One scan step here is what ``channel.energy_phase`` does for one direction, twice (both directions): write
this step's packet at slot (k + d_b(k)) mod N, then read the row of slot (k + 1) mod N; the packet depends on
the row read, so nothing is dead. Delays: ``random`` (d_b uniform per instance, plus jitter per step),
``sorted`` (the same delays sorted across the batch), ``equal`` (one delay for all); each with per-packet jitter in {0..J} for every J of ``--jitters``.

    python bench/experiments/ring_layout.py [--batches 131072,1048576] [--steps 200] [--jitters 0,5] [--block G]
        [--layouts instance-major,slot-major,blocked] [--delays random,sorted,equal] [--unique] [--json OUT]
"""
import argparse
import functools
import json
import os
import time

parser = argparse.ArgumentParser()
parser.add_argument("--batches", default="131072,1048576")
parser.add_argument("--steps", type=int, default=200)
parser.add_argument("--slots", type=int, default=521, help="ring slots N (max delay 520 steps + 1)")
parser.add_argument("--row", type=int, default=4, help="floats a packet: sample | E_in hi, lo | stamp")
parser.add_argument("--jitters", default="0,5", help="extra delay uniform in {0..J} steps a packet, for each J")
parser.add_argument("--block", type=int, default=32, help="instances a block of the blocked layout")
parser.add_argument("--unique", action="store_true",
                    help="declare the slot-major and blocked writes' indices unique (one (slot, instance) pair an "
                         "instance; the vmapped instance-major write is declared so by jax's batching rule)")
parser.add_argument("--layouts", default="instance-major,slot-major,blocked")
parser.add_argument("--delays", default="random,sorted,equal")
parser.add_argument("--json", default=None)
args = parser.parse_args()
os.environ.setdefault("JAX_ENABLE_X64", "0")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

N, ROW = args.slots, args.row


def instance_major_step(carry, k, delays, jitter):
    """The library's layout: per-instance code, vmapped (ring (B, N, row))."""
    def one(ring, due, delay, jit):
        packet = due * 0.5 + k.astype(due.dtype)
        slot = (k + delay + jit) % N
        ring = ring.at[slot].set(packet, mode="drop")
        return ring, ring[(k + 1) % N]
    (ring_a, due_a), (ring_b, due_b) = carry
    a = jax.vmap(one)(ring_a, due_a, delays, jitter)
    b = jax.vmap(one)(ring_b, due_b, delays[::-1], jitter)
    return (a, b)


def slot_major_step(carry, k, delays, jitter):
    """Batch-minor ring (N, B, row): the write a scatter at (slot_b, b), the read one contiguous row block."""
    batch = jnp.arange(delays.shape[0])

    def one(ring, due, delay, jit):
        packet = due * 0.5 + k.astype(due.dtype)
        slot = (k + delay + jit) % N
        ring = ring.at[slot, batch].set(packet, mode="drop", unique_indices=args.unique)
        return ring, jax.lax.dynamic_index_in_dim(ring, (k + 1) % N, axis=0, keepdims=False)
    (ring_a, due_a), (ring_b, due_b) = carry
    return (one(ring_a, due_a, delays, jitter), one(ring_b, due_b, delays[::-1], jitter))


def blocked_step(carry, k, delays, jitter):
    """Blocks of G instances, slot-major inside a block (B/G, N, G, row): the due rows of a block one contiguous
    G * row run, and a block's writes inside its own N * G * row floats (instance-major's locality for the scatter,
    where slot-major spreads a step's random-delay writes over the whole N * B * row)."""
    batch = delays.shape[0]
    block, lane = jnp.arange(batch) // args.block, jnp.arange(batch) % args.block

    def one(ring, due, delay, jit):
        packet = due * 0.5 + k.astype(due.dtype)
        slot = (k + delay + jit) % N
        ring = ring.at[block, slot, lane].set(packet, mode="drop", unique_indices=args.unique)
        return ring, jax.lax.dynamic_index_in_dim(ring, (k + 1) % N, axis=1, keepdims=False).reshape(batch, ROW)
    (ring_a, due_a), (ring_b, due_b) = carry
    return (one(ring_a, due_a, delays, jitter), one(ring_b, due_b, delays[::-1], jitter))


SHAPES = {"instance-major": lambda b: (b, N, ROW), "slot-major": lambda b: (N, b, ROW),
          "blocked": lambda b: (b // args.block, N, args.block, ROW)}
STEPS = {"instance-major": instance_major_step, "slot-major": slot_major_step, "blocked": blocked_step}


@functools.partial(jax.jit, static_argnums=(0, 3))
def run(layout, delays, key, max_jitter):
    batch = delays.shape[0]
    ring = jnp.zeros(SHAPES[layout](batch), jnp.float32)
    due = jnp.zeros((batch, ROW), jnp.float32)
    step = STEPS[layout]

    def body(carry, k):
        jitter = jax.random.randint(jax.random.fold_in(key, k), (batch,), 0, max_jitter + 1)
        return step(carry, k, delays, jitter), None
    carry, _ = jax.lax.scan(body, ((ring, due), (ring, due)), jnp.arange(args.steps))
    return carry[0][1].sum() + carry[1][1].sum()


rows = []
for batch in [int(b) for b in args.batches.split(",")]:
    for max_jitter in [int(j) for j in args.jitters.split(",")]:
        rng = np.random.default_rng(0)
        random_delays = rng.integers(0, N - 1 - max_jitter, batch).astype(np.int32)
        delay_sets = {"random": random_delays, "sorted": np.sort(random_delays),
                      "equal": np.full(batch, (N - 1) // 2, np.int32)}
        for layout in args.layouts.split(","):
            for name in args.delays.split(","):
                delays = delay_sets[name]
                delays = jax.device_put(delays)
                key = jax.random.PRNGKey(0)
                t0 = time.perf_counter()
                checksum = float(run(layout, delays, key, max_jitter))  # the same in every layout
                compile_s = time.perf_counter() - t0
                times = []
                for _ in range(3):
                    t0 = time.perf_counter()
                    jax.block_until_ready(run(layout, delays, key, max_jitter))
                    times.append(time.perf_counter() - t0)
                t = float(np.median(times))
                row = {"batch": batch, "jitter": max_jitter, "layout": layout, "delays": name,
                       "s_per_step": t / args.steps, "instance_steps_per_s": batch * args.steps / t,
                       "first_call_s": compile_s, "checksum": checksum}
                rows.append(row)
                print(f"batch {batch:8d}  jitter {max_jitter}  {layout:15s} {name:7s}  {1e6 * t / args.steps:8.1f} us a "
                      f"step (both directions)  {row['instance_steps_per_s']:.3e} instance-steps/s  "
                      f"(checksum {checksum:.6g})", flush=True)
info = {"device": str(jax.devices()[0]), "jax": jax.__version__, "slots": N, "row": ROW,
        "steps": args.steps, "rows": rows}
if args.json:
    with open(args.json, "w") as f:
        json.dump(info, f, indent=2)

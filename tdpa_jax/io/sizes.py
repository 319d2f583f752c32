"""Sizes before compiling: what a rollout batch needs in memory, what it costs in time, and the
float32 stamp range; refusals name the field to change.

The memory of a batched rollout is dominated by three things, each per instance: the two channel
rings ((max delay + 1) packets of sample | energy | stamp), the recorded trajectory (steps //
record_every rows of the step's outputs) and the per-step parameters (delay traces). The estimate
counts these (a lower bound: XLA adds temporaries of the same order as the ring and the state) and
is compared with the memory of the device the batch runs on.
"""
from __future__ import annotations

import os

from .config import StudyError

MEMORY_FRACTION = 0.8  # of the device's memory that one batch may claim


def device_memory_bytes() -> int:
    """The memory of the first local device: the accelerator's limit, or the host's RAM on a CPU."""
    import jax

    device = jax.local_devices()[0]
    try:
        stats = device.memory_stats() or {}
    except Exception:  # CPU clients may not implement it
        stats = {}
    if stats.get("bytes_limit"):
        return int(stats["bytes_limit"])
    return int(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))


def rollout_bytes(batch: int, ring_slots: int, packet_width: int, records: int, record_width: int,
                  trace_length: int, itemsize: int) -> dict:
    """Bytes of a batch, by part: {"rings", "trajectory", "traces", "total"}."""
    parts = {
        "rings": batch * 2 * ring_slots * packet_width * itemsize,
        "trajectory": batch * records * record_width * itemsize,
        "traces": batch * 2 * trace_length * 4,
    }
    parts["total"] = sum(parts.values())
    return parts


FIELD_OF_PART = {
    "rings": "sim.max_delay_ms (or the cases' delays, jitter and delay traces)",
    "trajectory": "sim.record_every (0 records nothing) or sim.duration",
    "traces": "channel.*.delay_trace_ms",
}


def check_memory(parts: dict, batch_field: str, limit: int | None = None):
    """StudyError naming the dominant part's field (and the batch) when the batch cannot fit."""
    limit = int(MEMORY_FRACTION * (device_memory_bytes() if limit is None else limit))
    if parts["total"] <= limit:
        return
    dominant = max(FIELD_OF_PART, key=lambda part: parts[part])
    detail = ", ".join(f"{part} {parts[part] / 2**30:.3g} GiB" for part in FIELD_OF_PART)
    raise StudyError(f"the batch needs at least {parts['total'] / 2**30:.3g} GiB ({detail}) but may use "
                     f"{limit / 2**30:.3g} GiB of this device's memory: reduce {FIELD_OF_PART[dominant]}, "
                     f"or {batch_field}")


def check_float32_stamps(steps: int, ring_slots: int, itemsize: int):
    """A float32 channel stamps packets exactly only below 2^24 steps (``channel.init``)."""
    from ..core.channel import MAX_FLOAT32_STAMP

    if itemsize == 4 and steps + ring_slots >= MAX_FLOAT32_STAMP:
        raise StudyError(f"field 'sim.duration': {steps} steps; a float32 run stamps packets exactly only up to "
                         f"{MAX_FLOAT32_STAMP - ring_slots - 1} steps (allowed range [1, {MAX_FLOAT32_STAMP - ring_slots - 1}]): "
                         "shorten the run, or run in float64 (--precision float64)")


def delay_trace_steps(channel, dt: float) -> int:
    """The length of a channel spec's delay trace in steps as the loops hold it (zero-order hold at
    trace_dt, plus the trailing entry): the trace term of ``check_batch``."""
    return len(channel.delay_trace_ms) * max(1, round(channel.trace_dt / dt)) + 1


def describe_cost(batch: int, steps: int) -> str:
    """The run's size in instance-steps, for the progress line."""
    return f"{batch * steps:.3g} instance-steps"


def check_batch(batch: int, steps: int, ring_slots: int, packet_width: int, record_every: int, record_width: int,
                trace_length: int, batch_field: str, limit: int | None = None, itemsize: int | None = None) -> dict:
    """Every size check of one batch (default: at jax's default float precision); returns the memory estimate."""
    import jax.numpy as jnp

    itemsize = itemsize or jnp.dtype(jnp.result_type(float)).itemsize
    check_float32_stamps(steps, ring_slots, itemsize)
    records = steps // record_every if record_every > 0 else 0
    parts = rollout_bytes(batch, ring_slots, packet_width, records, record_width, trace_length, itemsize)
    check_memory(parts, batch_field, limit)
    return parts

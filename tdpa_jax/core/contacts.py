"""Wall contacts as the thesis argues with them (section 3.6.1): per contact, where the master was when
the slave touched, how much drift there was, and how hard slave and operator pushed.

A contact begins on the first step the slave penetrates the wall after it has been out of contact for
at least ``RELEASE_S``; it ends once the slave has stayed out for that long. The debounce keeps the
accumulator's bounces (the slave oscillating at its natural frequency against the wall, Fig. 3.8a)
inside one contact. The first ``MAX_CONTACTS`` contacts are recorded; later ones are counted only.

Pure arrays in and out, accumulated in the loop's scan (no trajectory needed, so sweeps have them).
"""
from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

MAX_CONTACTS = 8
RELEASE_S = 0.2  # s out of the wall before the next penetration counts as a new contact


class ContactLog(NamedTuple):
    in_contact: jnp.ndarray  # bool: inside a contact (penetrating, or out for less than RELEASE_S)
    out_time: jnp.ndarray  # () s since the slave last penetrated
    count: jnp.ndarray  # int32, every contact begun (may exceed MAX_CONTACTS)
    onset_master: jnp.ndarray  # (MAX_CONTACTS,) the master's position along the wall normal at onset
    onset_drift: jnp.ndarray  # (MAX_CONTACTS,) |x_err| at onset
    peak_force_env: jnp.ndarray  # (MAX_CONTACTS,) peak |F_e| during the contact
    peak_force_operator: jnp.ndarray  # (MAX_CONTACTS,) peak |F_h| during the contact


def init(dtype) -> ContactLog:
    zeros = jnp.zeros((MAX_CONTACTS,), dtype)
    return ContactLog(jnp.array(False), jnp.array(jnp.inf, dtype), jnp.array(0, jnp.int32), zeros, zeros, zeros, zeros)


def update(log: ContactLog, penetrating, dt, master_position, drift_norm, force_env, force_operator) -> ContactLog:
    """One step: ``penetrating`` (bool) whether the slave is in the wall now; the rest are scalars."""
    out_time = jnp.where(penetrating, 0.0, log.out_time + dt)
    begins = penetrating & ~log.in_contact
    count = log.count + begins.astype(jnp.int32)
    slot = jnp.arange(MAX_CONTACTS, dtype=count.dtype) == count - 1  # the current contact's slot (none beyond MAX_CONTACTS)
    inside = log.in_contact | begins
    at_onset = slot & begins
    during = slot & inside
    in_contact = penetrating | (log.in_contact & (out_time < RELEASE_S))
    return ContactLog(
        in_contact=in_contact,
        out_time=out_time,
        count=count,
        onset_master=jnp.where(at_onset, master_position, log.onset_master),
        onset_drift=jnp.where(at_onset, drift_norm, log.onset_drift),
        peak_force_env=jnp.where(during, jnp.maximum(log.peak_force_env, jnp.abs(force_env)), log.peak_force_env),
        peak_force_operator=jnp.where(during, jnp.maximum(log.peak_force_operator, jnp.abs(force_operator)),
                                      log.peak_force_operator),
    )


def trend(values, count):
    """Least-squares slope of ``values`` (..., MAX_CONTACTS) over the contact index, using the first
    min(count, MAX_CONTACTS) entries; 0 where fewer than two contacts were recorded. For the onset
    positions: negative = the contacts happen earlier each time (Fig. 3.7a)."""
    n = jnp.minimum(count, MAX_CONTACTS).astype(values.dtype)
    index = jnp.arange(MAX_CONTACTS, dtype=values.dtype)
    valid = index < n[..., None]
    mean_i = jnp.sum(jnp.where(valid, index, 0.0), -1) / jnp.maximum(n, 1.0)
    mean_v = jnp.sum(jnp.where(valid, values, 0.0), -1) / jnp.maximum(n, 1.0)
    di = jnp.where(valid, index - mean_i[..., None], 0.0)
    cov = jnp.sum(di * jnp.where(valid, values - mean_v[..., None], 0.0), -1)
    var = jnp.sum(di * di, -1)
    return jnp.where(n >= 2, cov / jnp.where(n >= 2, var, 1.0), 0.0)

"""A human-like operator for the Euclidean devices: the variability of a person, drawn per scenario from
its key, and reactions to the felt force (issue 20; section 3.6.1: "the human operator had to add extra
low amplitude movements to the sinusoidal reference in order to create extra passivity gaps").

On top of the scripted target x_ref(t) of ``euclidean.OperatorParams`` (its sinusoid and waypoints):

- **arm impedance** K_h, B_h drawn log-uniformly in [scale_low, scale_high] x the case's nominal values
  (a tense or relaxed grip; the studies' nominal values sit inside physiological ranges: a wrist
  1-20 N m/rad, an arm endpoint 100-1000 N/m);
- **motion**: the scripted target's excursion from its start scaled per axis by 1 + U(-jitter, jitter)
  (amplitude_jitter), its time by 1 + U(-jitter, jitter) (frequency_jitter: a slower or faster approach,
  sinusoid and waypoints alike), and up to PAUSES holds (the target's time stops for pause_s at random
  instants: t_eff = t - sum_i clip(t - s_i, 0, pause_s));
- **extra movements**: two sinusoids of amplitude U(0, 1) x wobble_amplitude each, frequencies
  log-uniform in [wobble_low_hz, wobble_high_hz], random phases;
- **pushing harder when the slave stops short**: a leaky integral of the hand's position error,
  push += dT (push_gain e - push / push_leak_s), |push| <= push_max, added to the target;
- **retracting on contact**: once the force the master applies to the hand exceeds retract_force, the
  target moves by retract_depth along that force (away from the contact) for retract_s.

``enabled = 0`` gives the scripted operator exactly (``euclidean.operator_force``). Every draw is a pure
function of the scenario's key: the same key gives the same operator, whatever the batch.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from . import euclidean
from ..core.numerics import safe_norm

PAUSES = 3  # pause instants drawn per scenario (each with probability pause_probability)
WOBBLES = 2  # extra sinusoids per axis


class HumanParams(NamedTuple):
    """Per scenario (shape () unless marked); ``key``: raw PRNG key data (2,) uint32, derived from the
    scenario's key (``scenario.batch_params``)."""

    enabled: jnp.ndarray  # 0 or 1
    key: jnp.ndarray
    scale_low: jnp.ndarray  # impedance scale range (log-uniform)
    scale_high: jnp.ndarray
    amplitude_jitter: jnp.ndarray  # relative, uniform +-
    frequency_jitter: jnp.ndarray
    pause_probability: jnp.ndarray  # per pause instant
    pause_s: jnp.ndarray  # duration of a pause
    wobble_amplitude: jnp.ndarray  # (n,) rad or m, the largest extra movement per component
    wobble_low_hz: jnp.ndarray
    wobble_high_hz: jnp.ndarray
    push_gain: jnp.ndarray  # 1/s
    push_leak_s: jnp.ndarray  # s
    push_max: jnp.ndarray  # (n,) rad or m
    retract_force: jnp.ndarray  # N m or N (inf: never)
    retract_depth: jnp.ndarray  # (n,) rad or m
    retract_s: jnp.ndarray  # s


class HumanDraws(NamedTuple):
    """What one scenario's key drew (constant over the run)."""

    stiffness_scale: jnp.ndarray  # ()
    damping_scale: jnp.ndarray  # ()
    amplitude_scale: jnp.ndarray  # (n,)
    time_scale: jnp.ndarray  # ()
    pause_start: jnp.ndarray  # (PAUSES,) s; inf where no pause
    wobble_amplitude: jnp.ndarray  # (WOBBLES, n)
    wobble_frequency: jnp.ndarray  # (WOBBLES, n) Hz
    wobble_phase: jnp.ndarray  # (WOBBLES, n)


class HumanState(NamedTuple):
    draws: HumanDraws
    push: jnp.ndarray  # (n,)
    retract_left: jnp.ndarray  # () s of retraction left
    retract_direction: jnp.ndarray  # (n,) unit


def draw(human: HumanParams, n: int, duration, dtype) -> HumanDraws:
    """The scenario's operator, from its key alone (``duration``: the run's length, for the pauses)."""
    keys = jax.random.split(jax.random.wrap_key_data(human.key), 8)
    u = lambda k, shape=(): jax.random.uniform(k, shape, dtype)  # noqa: E731
    log_range = lambda k, lo, hi, shape=(): jnp.exp(jnp.log(lo) + u(k, shape) * (jnp.log(hi) - jnp.log(lo)))  # noqa: E731
    pause_on = u(keys[5], (PAUSES,)) < human.pause_probability
    return HumanDraws(
        stiffness_scale=log_range(keys[0], human.scale_low, human.scale_high),
        damping_scale=log_range(keys[1], human.scale_low, human.scale_high),
        amplitude_scale=1.0 + human.amplitude_jitter * (2.0 * u(keys[2], (n,)) - 1.0),
        time_scale=1.0 + human.frequency_jitter * (2.0 * u(keys[3]) - 1.0),
        pause_start=jnp.where(pause_on, u(keys[6], (PAUSES,)) * duration, jnp.inf),
        wobble_amplitude=human.wobble_amplitude * u(jax.random.fold_in(keys[7], 0), (WOBBLES, n)),
        wobble_frequency=log_range(jax.random.fold_in(keys[7], 1), human.wobble_low_hz, human.wobble_high_hz, (WOBBLES, n)),
        wobble_phase=2.0 * jnp.pi * u(jax.random.fold_in(keys[7], 2), (WOBBLES, n)),
    )


def init(human: HumanParams, n: int, duration, dtype) -> HumanState:
    zeros = jnp.zeros((n,), dtype)
    return HumanState(draw(human, n, duration, dtype), zeros, jnp.zeros((), dtype), zeros)


def target(t, operator: euclidean.OperatorParams, d: HumanDraws, pause_s):
    """The hand's intended position: the scripted target with the drawn motion, pauses and extra movements."""
    t_eff = d.time_scale * (t - jnp.sum(jnp.clip(t - d.pause_start, 0.0, pause_s)))
    start = euclidean.operator_reference(jnp.zeros_like(t), operator)
    excursion = euclidean.operator_reference(t_eff, operator) - start
    # the extra movements fade in over their first period, so the hand starts at rest
    wobble = d.wobble_amplitude * jnp.sin(2.0 * jnp.pi * d.wobble_frequency * t + d.wobble_phase)
    fade = jnp.clip(t * d.wobble_frequency, 0.0, 1.0)
    return start + d.amplitude_scale * excursion + jnp.sum(fade * (wobble - d.wobble_amplitude * jnp.sin(d.wobble_phase)), axis=0)


def force(t, master: euclidean.DeviceState, operator: euclidean.OperatorParams, human: HumanParams,
          state: HumanState, felt, dt):
    """(F_h, next HumanState): the scripted operator where ``human.enabled`` is 0, else the human-like one.
    ``felt``: the force the master applied to the hand last step (F_m), for the retraction."""
    scripted = euclidean.operator_force(t, master, operator)
    d = state.draws
    felt_norm = safe_norm(felt)
    starts = (felt_norm > human.retract_force) & (state.retract_left <= 0.0)
    retract_left = jnp.where(starts, human.retract_s, jnp.maximum(state.retract_left - dt, 0.0))
    direction = jnp.where(starts, felt / jnp.maximum(felt_norm, 1e-12), state.retract_direction)
    goal = target(t, operator, d, human.pause_s) + jnp.where(retract_left > 0.0, human.retract_depth, 0.0) * direction
    error = goal + state.push - master.position
    push = state.push + dt * (human.push_gain * (goal - master.position) - state.push / human.push_leak_s)
    push = jnp.clip(push, -human.push_max, human.push_max)
    stiffness, damping = operator.stiffness * d.stiffness_scale, operator.damping * d.damping_scale
    human_force = stiffness * error - damping * master.velocity
    on = human.enabled > 0
    new_state = HumanState(d, jnp.where(on, push, state.push), jnp.where(on, retract_left, 0.0),
                           jnp.where(on, direction, state.retract_direction))
    return jnp.where(on, human_force, scripted), new_state

"""Energy-consistent SE(3) ports (se3_teleop.port_maps): at zero delay and with drift present, the channel
delivers at the slave port exactly the power it takes at the master port, step by step, so both POs read
W = 0 and neither PC acts. Shown for the Cartesian device slave (ch3-6dof-hug) and the SAM
(ch5-sam-teleop, controller-model plant).

Drift at zero delay is made by hand: the slave reference starts offset from the master pose (as a PC
would have left it) and the master is given an initial twist, so power flows through both ports."""
import copy
import tomllib
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tdpa_jax import kinds
from tdpa_jax.core import lie
from tdpa_jax.loops import se3_teleop

ROOT = Path(__file__).resolve().parents[1]
STEPS = 300
OFFSET = [0.25, -0.15, 0.2, 0.04, -0.03, 0.02]  # [omega; v] dT-free: the drift g_E as an exponential
KICK = [0.4, -0.3, 0.2, 0.08, 0.1, -0.06]  # the master's initial body twist


def zero_delay_rollout(raw: dict, build_with_slave):
    """The study's zero-delay case without compensator, drift injected, STEPS steps recorded."""
    raw = copy.deepcopy(raw)
    raw["sim"].update(duration=STEPS * raw["sim"].get("dt", 0.001), record_every=1)
    case = copy.deepcopy(next(c for c in raw["cases"] if c.get("rtt_ms", raw["defaults"].get("rtt_ms")) == 0.0))
    case.update(name="zero-delay-drift", compensator="none")
    raw["cases"] = [case]
    study = kinds.parse_any_study(raw)
    batches, make_slave = build_with_slave(study)[:2]
    (_, params, in_axes, cfg), = batches.values()
    params = jax.tree.map(lambda x, axis: x if axis is None else x[0], params, in_axes, is_leaf=lambda x: x is None)
    slave = make_slave(params)
    state = se3_teleop.init(slave, cfg, params)
    dtype = state.g_ref.p.dtype
    state = state._replace(g_ref=lie.compose(state.g_ref, lie.se3_exp(jnp.asarray(OFFSET, dtype))),
                           master=state.master._replace(twist=jnp.asarray(KICK, dtype)))

    @jax.jit
    def run(state):
        return jax.lax.scan(lambda s, _: se3_teleop.step(slave, cfg, params, s), state, None, length=STEPS)[1]

    return jax.tree.map(np.asarray, run(state))


def assert_balanced(out):
    assert out.pos_drift.min() > 0.02 and out.rot_drift.min() > 0.1  # the drift is there throughout
    assert not out.pc_active_master.any() and not out.pc_active_slave.any()
    scale = max(out.energy_in_master.max(), out.energy_in_slave.max())
    assert scale > 1e-3  # power flowed both ways
    np.testing.assert_allclose(out.energy_in_master, out.energy_out_slave, rtol=0, atol=1e-12 * scale + 1e-15)
    np.testing.assert_allclose(out.energy_in_slave, out.energy_out_master, rtol=0, atol=1e-12 * scale + 1e-15)
    # step by step: the master port's -F_m . V_m (no PC acting) is the slave port's wrench_D . V_sd
    np.testing.assert_allclose((out.wrench_port * out.v_port_master).sum(-1), -(out.wrench_port_slave * out.v_ref).sum(-1),
                               rtol=1e-9, atol=1e-12 * scale)


def test_device_slave_ports_balance_at_zero_delay_under_drift():
    from tdpa_jax.kinds import device_study

    raw = tomllib.loads((ROOT / "tdpa_jax" / "studies" / "ch3-6dof-hug.toml").read_text())
    assert_balanced(zero_delay_rollout(raw, device_study.build_with_slave))


@pytest.mark.slow
def test_sam_ports_balance_at_zero_delay_under_drift():
    from tdpa_jax.kinds import sam_teleop_study

    raw = tomllib.loads((ROOT / "tdpa_jax" / "studies" / "ch5-sam-teleop.toml").read_text())
    raw["sim"]["plant"] = "controller-model"
    assert_balanced(zero_delay_rollout(raw, sam_teleop_study.build_with_slave))


def test_slave_port_power_is_the_rate_of_the_pd_springs_energy():
    """The slave port's effort is the PD's wrench on the reference frame D: moving D with twist V against a
    tool at rest, wrench_D . V is the rate of the spring's potential k_v |p_DT|^2 / 2 (exact for the
    translational spring, whatever R_DT; the tool-frame F_s . V is not once the tool is rotated)."""
    from tdpa_jax.core import geometric_pd

    g_ref = lie.se3_exp(jnp.array([0.3, -0.2, 0.5, 0.1, 0.2, -0.1]))
    g_tool = lie.compose(g_ref, lie.se3_exp(jnp.array([0.6, 0.4, -0.7, 0.05, -0.08, 0.12])))
    k_v, V, h = 800.0, jnp.array([0.3, -0.5, 0.2, 0.4, 0.1, -0.3]), 1e-6
    wrench_tool = geometric_pd.pd_wrench(g_ref, jnp.zeros(6), g_tool, jnp.zeros(6), k_v, 0.0, jnp.eye(6))
    wrench_ref = se3_teleop.port_maps(g_ref, g_tool, g_ref).tool_to_ref_wrench @ wrench_tool
    energy = lambda t: geometric_pd.spring_energy(lie.compose(g_ref, lie.se3_exp(V * t)), g_tool, k_v, 0.0)  # noqa: E731
    rate = (energy(h) - energy(-h)) / (2 * h)
    np.testing.assert_allclose(float(wrench_ref @ V), float(rate), rtol=1e-6)
    assert abs(float(wrench_tool @ V) - float(rate)) > 0.05 * abs(float(rate))


def test_device_saturation_keeps_direction_caps_each_part_and_has_finite_gradients():
    """cartesian.saturate: an unlimited device applies the command exactly (identity Jacobian); a limited
    one scales the force and torque parts back to their limits' norms, direction kept, each on its own;
    the Jacobian is finite at a zero command and with inf limits (the where-guards)."""
    import jax
    import jax.numpy as jnp

    from tdpa_jax.devices import cartesian

    inertia = jnp.eye(6)
    unlimited = cartesian.CartesianDeviceParams(inertia, inertia)
    limited = cartesian.CartesianDeviceParams(inertia, inertia, 2.0, 0.5)
    wrench = jnp.array([0.3, -0.4, 0.0, 3.0, 0.0, -4.0])  # |torque| 0.5 (at its limit), |force| 5
    applied, saturated = cartesian.saturate(wrench, unlimited)
    assert np.array_equal(applied, wrench) and not saturated
    applied, saturated = cartesian.saturate(wrench, limited)
    assert saturated
    np.testing.assert_allclose(applied[:3], wrench[:3])  # at the limit, not beyond: untouched
    np.testing.assert_allclose(np.linalg.norm(applied[3:]), 2.0)
    np.testing.assert_allclose(applied[3:] / 2.0, wrench[3:] / 5.0)
    for params, at in ((unlimited, wrench), (limited, wrench), (limited, jnp.zeros(6)), (unlimited, jnp.zeros(6))):
        jac = jax.jacobian(lambda w: cartesian.saturate(w, params)[0])(at)
        assert np.all(np.isfinite(jac))
    np.testing.assert_allclose(jax.jacobian(lambda w: cartesian.saturate(w, unlimited)[0])(wrench), np.eye(6))

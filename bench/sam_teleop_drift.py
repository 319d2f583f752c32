"""Exploration run for issue 4 (until ch5-sam-teleop exists): the SE(3) P-F loop with the SAM slave,
RTT = 2 x DELAY ms, without and with the SE(3) compensator (k_R = K_T = 0.02), STEPS steps at 1 kHz, float64.

    XLA_FLAGS=--xla_disable_hlo_passes=fusion python3 bench/sam_teleop_drift.py STEPS DELAY_STEPS [MAX_DELAY_STEPS]
    e.g. python3 bench/sam_teleop_drift.py 8000 350      (about 2.5 min on a 2-core CPU)
"""
import time, sys, jax, jax.numpy as jnp, numpy as np
jax.config.update("jax_enable_x64", True)
from tdpa_jax import trajectory, cartesian, channel
from tdpa_jax.sam import plant, wbc, thrust, teleop
m = plant.load_model(); mx, sites = plant.put(m)
B = thrust.allocation_matrix()
steps = int(sys.argv[1]); delay = int(sys.argv[2]); maxd = int(sys.argv[3]) if len(sys.argv) > 3 else max(delay, 1)
def ch(d, seed):
    return channel.ChannelParams(jnp.array(d, jnp.int32), jnp.array(0, jnp.int32), jnp.zeros(1, jnp.int32), jnp.array(0.), jnp.array(1.), jnp.array(0.), jnp.array(1.), jnp.array([0, seed], jnp.uint32))
G = wbc.WbcGains(jnp.array(500.), jnp.array(300.), jnp.diag(jnp.array([100,100,300,230,230,230.])), 100*jnp.eye(6), 200*jnp.eye(6), jnp.array(0.2), jnp.array(2.), jnp.array(1.), jnp.array(1.))
wp = trajectory.PoseWaypoints(jnp.array([0., 0.5, 2.5, 3.5, 5.5]), jnp.array([[0,0,0],[0,0,0],[0.3,0.1,-0.2],[0.3,0.1,-0.2],[0,0,0.]]), jnp.array([[0,0,0],[0,0,0],[0.,0.3,0.3],[0,0.3,0.3],[0,0,0.]]))
op = cartesian.PoseOperatorParams(jnp.array(300.), jnp.array(10.), jnp.diag(jnp.array([1.,1,1,30,30,30])), wp)
dev = cartesian.CartesianDeviceParams(jnp.diag(jnp.array([1.,1,1,10,10,10.])), jnp.diag(jnp.array([1.,1,1,10,10,10.])))
wall = cartesian.PlaneWallParams(jnp.zeros(3), jnp.array([0,0,1.]), jnp.array(0.), jnp.array(0.))
def P(kr, kt):
    return teleop.SamTeleopParams(dev, op, G, plant.nominal_params(m), jnp.asarray(m.key_qpos[0]), jnp.array(kr), kt*jnp.eye(3), wall, ch(delay, 1), ch(delay, 2), jnp.asarray(np.linalg.pinv(B)), jnp.array(150.))
Ps = P(0., 0.)._replace(k_rot=jnp.array([0., 0.02]), K_trans=jnp.stack([0*jnp.eye(3), 0.02*jnp.eye(3)]))
in_axes = jax.tree.map(lambda _: None, P(0.,0.))._replace(k_rot=0, K_trans=0)
cfg = teleop.SamTeleopConfig(steps, 0.001, maxd, 100)
f = teleop.batched_rollout(mx, sites, cfg, in_axes)
t = time.time(); s, tr = jax.block_until_ready(f(Ps)); print("compile+run", time.time() - t)
for k, v in s._asdict().items(): print(k, np.asarray(v, float).round(5).tolist())
tr = jax.tree.map(np.asarray, tr)

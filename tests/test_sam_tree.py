"""rigid_tree against MuJoCo's C functions (float64, 1e-12): poses, M, the bias, Jacobians and J-dot, on the SAM
and on a branched model with several joints per body, joint anchors and ref positions, rotated body and
inertia frames and a tilted gravity; and with a scenario's parameters applied (``plant.apply_params``)."""
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from tdpa_jax.slaves.sam import plant, rigid_tree

BRANCHED = """
<mujoco>
  <option gravity="0.3 -0.2 -9.81"/>
  <worldbody>
    <body name="a" pos="0.1 0.2 0.3" quat="0.9 0.1 0.3 0.2">
      <joint type="slide" axis="0.3 0.4 1" ref="0.2" armature="0.1"/>
      <joint type="hinge" axis="1 0.5 0" pos="0.05 0 0.1" ref="-0.3"/>
      <geom type="box" size="0.1 0.2 0.05" mass="2" pos="0.02 0.01 0" euler="0 15 0"/>
      <site name="on_a" pos="0.1 0 0"/>
      <body name="b" pos="0 0.3 0" euler="10 20 30">
        <joint type="hinge" axis="0 1 0" pos="0 0 0.05" armature="0.05"/>
        <geom type="capsule" fromto="0 0 0 0.2 0.1 0" size="0.03" mass="0.5"/>
        <site name="tip_b" pos="0.2 0.1 0" euler="5 0 3"/>
        <body name="b2" pos="0.2 0.1 0">
          <joint type="slide" axis="1 0 0"/>
          <geom type="sphere" size="0.05" mass="0.3" pos="0.01 0 0"/>
          <site name="tip_b2" pos="0.05 0 0" euler="0 30 0"/>
        </body>
      </body>
      <body name="c" pos="0 -0.3 0">
        <joint type="hinge" axis="0 0 1"/>
        <joint type="hinge" axis="1 0 0" pos="0.1 0 0"/>
        <inertial pos="0.1 0 0" quat="0.7 0.7 0.1 0" mass="1" diaginertia="0.01 0.02 0.03"/>
        <site name="tip_c" pos="0.2 0 0"/>
      </body>
    </body>
  </worldbody>
</mujoco>
"""

MODELS = {"sam": plant.load_model, "branched": lambda: mujoco.MjModel.from_xml_string(BRANCHED)}


def tree_quantities(mx, q, qd):
    kin = rigid_tree.kinematics(mx, q)
    terms = rigid_tree.body_terms(mx, kin)
    sites = range(kin.site_pos.shape[0])
    J = jnp.stack([rigid_tree.site_jacobian(mx, kin, s) for s in sites])
    site_bodies = np.asarray(mx.site_bodyid)
    jacp, _ = rigid_tree.point_jacobians(mx, kin, kin.site_pos, site_bodies)
    jacp_dot, jacr_dot = rigid_tree.point_jacobian_dots(mx, kin, kin.site_pos, site_bodies, qd, jacp)
    return dict(
        kin=kin, M=rigid_tree.mass_matrix(mx, terms), bias=rigid_tree.bias(mx, kin, terms, qd),
        gravity=rigid_tree.bias(mx, kin, terms, jnp.zeros_like(qd)), J=J,
        J_dot=jnp.stack([rigid_tree.site_jacobian_dot(mx, kin, s, qd, J[s]) for s in sites]),
        jacp_dot=jacp_dot, jacr_dot=jacr_dot,
    )


@pytest.fixture(scope="module", params=list(MODELS))
def tree(request):
    model = MODELS[request.param]()
    mx = mjx.put_model(model)
    return model, mx, jax.jit(lambda mx, q, qd: tree_quantities(mx, q, qd))


def c_api(model, q, qd):
    d = mujoco.MjData(model)
    d.qpos[:], d.qvel[:] = q, qd
    mujoco.mj_forward(model, d)
    M = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, d, M)
    J, jacp_dot, jacr_dot = [], [], []
    for s in range(model.nsite):
        jacp, jacr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
        mujoco.mj_jacSite(model, d, jacp, jacr, s)
        R = d.site_xmat[s].reshape(3, 3)
        J.append(np.vstack([R.T @ jacr, R.T @ jacp]))
        mujoco.mj_jacDot(model, d, jacp, jacr, d.site_xpos[s], model.site_bodyid[s])
        jacp_dot.append(jacp.copy())
        jacr_dot.append(jacr.copy())
    return d, M, np.array(J), np.array(jacp_dot), np.array(jacr_dot)


def states(model, n, seed=0):
    rng = np.random.default_rng(seed)
    return [(rng.uniform(-1.0, 1.0, model.nq), rng.normal(size=model.nv)) for _ in range(n)]


def close(actual, desired, rel=1e-12):
    """Equal to ``rel`` of the reference's largest entry (what float64 rounding leaves)."""
    np.testing.assert_allclose(actual, desired, rtol=0, atol=rel * max(1.0, float(np.abs(desired).max())))


def test_tree_matches_mujoco_c(tree):
    model, mx, quantities = tree
    for q, qd in states(model, 3):
        got = jax.tree.map(np.asarray, quantities(mx, q, qd))
        d, M, J, jacp_dot, jacr_dot = c_api(model, q, qd)
        kin = got["kin"]
        close(kin.body_pos, d.xpos)
        close(kin.body_rot, d.xmat.reshape(-1, 3, 3))
        close(kin.com, d.xipos)
        close(kin.site_pos, d.site_xpos)
        close(kin.site_rot, d.site_xmat.reshape(-1, 3, 3))
        close(kin.axis, d.xaxis[model.dof_jntid])
        close(got["M"], M)
        close(got["bias"], d.qfrc_bias)
        close(got["J"], J)
        close(got["jacp_dot"], jacp_dot)
        close(got["jacr_dot"], jacr_dot)
        d.qvel[:] = 0.0
        mujoco.mj_forward(model, d)
        close(got["gravity"], d.qfrc_bias)


def test_site_jacobian_dot_is_the_site_jacobians_derivative(tree):
    """The site frame's J-dot (with R-dot^T) against central differences of MuJoCo's site Jacobian along qd."""
    model, mx, quantities = tree
    h = 1e-6
    for q, qd in states(model, 2, seed=1):
        J_dot = np.asarray(quantities(mx, q, qd)["J_dot"])
        fd = (c_api(model, q + h * qd, qd)[2] - c_api(model, q - h * qd, qd)[2]) / (2 * h)
        np.testing.assert_allclose(J_dot, fd, atol=1e-7 * max(1.0, np.abs(fd).max()))


def test_the_scenario_parameters_reach_every_quantity():
    """Masses, inertias and armature changed through ``plant.apply_params`` match MuJoCo with the same model edits."""
    model = plant.load_model()
    mx, sites = plant.put(model)
    rng = np.random.default_rng(3)
    params = plant.PlantParams(mass_scale=rng.uniform(0.5, 2.0, model.nbody), damping=np.asarray(model.dof_damping),
                               armature=rng.uniform(0.0, 2.0, model.nv))
    edited = plant.load_model()
    edited.body_mass[:] *= params.mass_scale
    edited.body_inertia[:] *= params.mass_scale[:, None]
    edited.dof_armature[:] = params.armature
    f = jax.jit(lambda q, qd: plant.dynamics(plant.apply_params(mx, params), sites, q, qd))
    for q, qd in states(model, 2, seed=2):
        dyn = f(q, qd)
        d, M, *_ = c_api(edited, q, qd)
        close(np.asarray(dyn.M), M)
        close(np.asarray(dyn.bias), d.qfrc_bias)
        assert np.abs(np.asarray(dyn.M) - c_api(model, q, qd)[1]).max() > 1e-3  # the edits matter

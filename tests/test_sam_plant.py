"""The SAM model, and its MJX quantities (the second oracle of rigid_tree, test_sam_tree.py) against MuJoCo's C functions (float64)."""
import jax
import mujoco
import numpy as np
import pytest

from tdpa_jax.slaves.sam import plant


@pytest.fixture(scope="module")
def model():
    return plant.load_model()


@pytest.fixture(scope="module")
def mjx_dynamics(model):
    mx, sites = plant.put(model)
    return jax.jit(lambda q, qd: plant.mjx_dynamics(mx, sites, q, qd)), sites.tool


def _random_states(model, n, seed=0):
    rng = np.random.default_rng(seed)
    q = rng.uniform(-1, 1, (n, model.nq)) * np.r_[0.3 * np.ones(3), 0.5 * np.ones(3), 1.5 * np.ones(7)]
    return q, rng.normal(size=(n, model.nv))


def test_model_compiles_with_13_dof_and_positive_definite_inertias(model):
    assert model.nq == model.nv == 13 and model.nu == 13
    assert model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT
    assert np.all(model.body_mass[1:] > 0) and np.all(model.body_inertia[1:] > 0)
    for inertia in model.body_inertia[1:]:  # principal moments: triangle inequality
        a, b, c = inertia
        assert a + b >= c and b + c >= a and a + c >= b
    d = mujoco.MjData(model)
    for q in _random_states(model, 5)[0]:
        d.qpos[:] = q
        mujoco.mj_forward(model, d)
        M = np.zeros((model.nv, model.nv))
        mujoco.mj_fullM(model, d, M)
        assert np.all(np.linalg.eigvalsh(M) > 0)


@pytest.mark.slow
def test_mjx_matches_mujoco_c(model, mjx_dynamics):
    f, site = mjx_dynamics
    d = mujoco.MjData(model)
    for q, qd in zip(*_random_states(model, 4)):
        dyn = f(q, qd)
        d.qpos[:], d.qvel[:] = q, qd
        mujoco.mj_forward(model, d)
        M = np.zeros((model.nv, model.nv))
        mujoco.mj_fullM(model, d, M)
        np.testing.assert_allclose(dyn.M, M, atol=1e-10)
        np.testing.assert_allclose(dyn.bias, d.qfrc_bias, atol=1e-9)
        jacp, jacr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
        mujoco.mj_jacSite(model, d, jacp, jacr, site)
        R = d.site_xmat[site].reshape(3, 3)
        np.testing.assert_allclose(dyn.J_tool, np.vstack([R.T @ jacr, R.T @ jacp]), atol=1e-10)
        np.testing.assert_allclose(dyn.R_world_tool, R, atol=1e-12)
        np.testing.assert_allclose(dyn.p_world_tool, d.site_xpos[site], atol=1e-12)
        d.qvel[:] = 0
        mujoco.mj_forward(model, d)
        np.testing.assert_allclose(dyn.gravity, d.qfrc_bias, atol=1e-9)


def test_bad_models_are_named(tmp_path):
    with pytest.raises(plant.ModelError, match="not found"):
        plant.load_model(tmp_path / "nope.xml")
    bad = tmp_path / "bad.xml"
    bad.write_text("<mujoco><worldbody><body><joint type='hinge'/></body></worldbody></mujoco>")
    with pytest.raises(plant.ModelError, match="bad.xml"):
        plant.load_model(bad)
    small = tmp_path / "small.xml"
    small.write_text("<mujoco><worldbody><body><joint type='hinge'/><geom size='0.1'/></body></worldbody></mujoco>")
    with pytest.raises(plant.ModelError, match="13 joints"):
        plant.load_model(small)

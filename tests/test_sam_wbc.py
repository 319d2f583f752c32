"""The null-space construction of the whole-body controller on the SAM model: J Z^T = 0, full row
rank, continuity along a trajectory, finite derivatives, and the block-diagonal Lambda (4.5)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tdpa_jax.sam import plant, wbc


@pytest.fixture(scope="module")
def quantities():
    model = plant.load_model()
    mx, site = plant.put(model)
    S = jnp.asarray(wbc.basis_selection())

    @jax.jit
    def f(q):
        dyn = plant.dynamics(mx, site, q, jnp.zeros_like(q))
        Z = wbc.nullspace_basis(dyn.J_tool, S)
        N = wbc.dynamic_nullspace_map(Z, dyn.M)
        Lam = wbc.task_inertia(wbc.extended_jacobian(dyn.J_tool, N), dyn.M)
        return dyn.J_tool, Z, Lam

    home = np.asarray(model.key_qpos[0])
    return f, home, mx, site


def test_nullspace_basis_properties(quantities):
    f, home, mx, site = quantities
    rng = np.random.default_rng(4)
    for _ in range(5):
        q = home + rng.normal(scale=0.3, size=13)
        J, Z, Lam = map(np.asarray, f(jnp.asarray(q)))
        np.testing.assert_allclose(J @ Z.T, 0.0, atol=1e-10)
        assert np.linalg.matrix_rank(Z, tol=1e-8) == 7
        np.testing.assert_allclose(Lam[:6, 6:], 0.0, atol=1e-8 * np.abs(Lam).max())  # (4.5)
        np.testing.assert_allclose(Lam, Lam.T, atol=1e-8 * np.abs(Lam).max())


def test_nullspace_basis_is_continuous_and_differentiable(quantities):
    f, home, _, _ = quantities
    direction = np.random.default_rng(5).normal(size=13)
    direction /= np.linalg.norm(direction)
    steps = [np.asarray(f(jnp.asarray(home + s * direction))[1]) for s in np.linspace(0.0, 0.5, 51)]
    jumps = [np.abs(b - a).max() for a, b in zip(steps, steps[1:])]
    assert max(jumps) < 20 * np.median(jumps) and max(jumps) < 0.05  # no SVD-like jumps
    dZ = jax.jacfwd(lambda q: f(q)[1])(jnp.asarray(home))
    assert np.all(np.isfinite(np.asarray(dZ)))


def test_thesis_secondary_coordinates_span_only_six_null_directions(quantities):
    """Why Z is not built from J_2 of (4.18): with the elbow q_10 selected, J_2 (I - J^+ J) has rank 6
    (the elbow-locked LWR keeps its self-motion about the shoulder-wrist line)."""
    f, home, mx, site = quantities
    q = jnp.asarray(home + np.random.default_rng(6).normal(scale=0.3, size=13))
    J = plant.dynamics(mx, site, q, jnp.zeros_like(q)).J_tool
    Z2 = np.asarray(wbc.nullspace_basis(J, jnp.asarray(wbc.secondary_selection())))
    s = np.linalg.svd(Z2, compute_uv=False)
    assert s[-1] < 1e-9 * s[0] and s[-2] > 1e-3 * s[0]

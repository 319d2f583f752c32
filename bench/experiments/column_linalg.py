"""Session 29's next GPU candidate for item 2: the elementwise factorisations with O(n) operations, not O(n^3).

``sim.factorisations = "unrolled"`` (``core.products.cholesky_elementwise`` / ``triangular_solve_elementwise``)
made the controller-model teleop step 1.24x faster on an H100 but its compile 10x longer (20 s -> 224-235 s):
they are written entry by entry, ~n^3/6 scalar multiply-adds a 13x13 Cholesky and ~n^2/2 row operations a solve,
thousands of HLO operations for whole_body's 4 factorisations and 10 solves, and the factor is assembled from
169 scalars (a 1.9 ms concatenate fusion when whole_body runs alone). Here the same recurrences go column by
column: a Cholesky step takes column j of the updated matrix, scales it and subtracts its outer product from
the rest (masked to the trailing block), a substitution step solves row i and subtracts its multiple from the
rows after it, so each is a handful of whole-matrix elementwise operations, n of them: ~10x fewer operations,
no scalar assembly, and the subtractions happen in the same order as the entry-by-entry recurrences (the same
values up to the compiler's contractions).

    python3 bench/experiments/column_linalg.py --check          # against lax.linalg and core.products, CPU
    python3 bench/experiments/column_linalg.py --count          # whole_body's jaxpr size and trace/lower time, both
    python3 bench/experiments/column_linalg.py --run SCRIPT ARGS  # SCRIPT with products' rules using these

With ``--run``, ``core.products.cholesky_elementwise`` and ``triangular_solve_elementwise`` are replaced by the
column versions before SCRIPT runs, so ``bench_wbc.py --linalg-elementwise`` / ``bench_wbc_parts.py
--linalg-elementwise`` time them (gpu_kinds.sh columns29).
"""
import os
import runpy
import sys

import numpy as np


def cholesky_columns(a):
    """``lax.linalg.cholesky(a)`` (lower, from a's lower triangle) by right-looking column steps."""
    import jax.numpy as jnp

    n = a.shape[-1]
    rows = np.arange(n)
    A = jnp.where(rows[:, None] >= rows[None, :], a, 0.0)  # only the lower triangle is read
    columns = []
    for j in range(n):
        d = jnp.sqrt(A[..., j, j])
        below = jnp.where(rows > j, A[..., :, j] / d[..., None], 0.0)
        columns.append(jnp.where(rows == j, d[..., None], below))
        A = A - below[..., :, None] * below[..., None, :]
    return jnp.stack(columns, axis=-1)


def triangular_solve_columns(a, b, left_side=False, lower=False, transpose_a=False, conjugate_a=False,
                             unit_diagonal=False):
    """``lax.linalg.triangular_solve``'s x (the same conventions as ``products.triangular_solve_elementwise``) by
    column-oriented substitution: solve row i, subtract its multiple from the rows not yet solved."""
    import jax.numpy as jnp

    if not left_side:
        swap = lambda m: jnp.swapaxes(m, -1, -2)  # noqa: E731
        return swap(triangular_solve_columns(a, swap(b), True, lower, not transpose_a, conjugate_a, unit_diagonal))
    if conjugate_a:
        a = jnp.conj(a)
    n = a.shape[-1]
    rows = np.arange(n)
    op = jnp.swapaxes(a, -1, -2) if transpose_a else a
    forward = lower != transpose_a
    x = b
    for i in (range(n) if forward else range(n - 1, -1, -1)):
        xi = x[..., i, :] if unit_diagonal else x[..., i, :] / op[..., i, i, None]
        later = (rows > i) if forward else (rows < i)
        x = jnp.where((rows == i)[:, None], xi[..., None, :],
                      x - jnp.where(later, op[..., :, i], 0.0)[..., :, None] * xi[..., None, :])
    return x


def check():
    import jax
    import jax.numpy as jnp
    from jax import lax

    jax.config.update("jax_enable_x64", True)
    from tdpa_jax.core import products

    rng = np.random.default_rng(0)
    worst = 0.0
    for n in (1, 2, 5, 13):
        m = rng.normal(size=(4, n, n))
        spd = m @ np.swapaxes(m, -1, -2) + n * np.eye(n)
        noisy = np.where(np.tri(n, dtype=bool), spd, rng.normal(size=spd.shape))  # garbage above the diagonal
        L = cholesky_columns(jnp.asarray(noisy))
        worst = max(worst, float(jnp.max(jnp.abs(L - lax.linalg.cholesky(jnp.asarray(spd))))))
        worst = max(worst, float(jnp.max(jnp.abs(L - products.cholesky_elementwise(jnp.asarray(noisy))))))
        for left_side in (True, False):
            for lower in (True, False):
                for transpose_a in (True, False):
                    for unit in (True, False):
                        b = rng.normal(size=(4, n, 3) if left_side else (4, 3, n))
                        kw = dict(left_side=left_side, lower=lower, transpose_a=transpose_a, unit_diagonal=unit)
                        ref = lax.linalg.triangular_solve(jnp.asarray(spd), jnp.asarray(b), **kw)
                        got = triangular_solve_columns(jnp.asarray(spd), jnp.asarray(b), **kw)
                        worst = max(worst, float(jnp.max(jnp.abs(got - ref)) / (1 + jnp.max(jnp.abs(ref)))))
    indefinite = cholesky_columns(jnp.asarray(-np.eye(3)))
    print(f"largest difference against lax.linalg / products: {worst:.2e}; indefinite input -> NaN: "
          f"{bool(jnp.isnan(indefinite).any())}")
    assert worst < 1e-12, worst

    from tdpa_jax.slaves.sam import plant, wbc

    model = plant.load_model()
    mx, sites = plant.put(model)
    q = jnp.asarray(model.key_qpos[0] + 0.05 * rng.normal(size=model.nv))
    qd = jnp.asarray(0.2 * rng.normal(size=model.nv))
    plain = lambda q, qd: wbc._whole_body(mx, sites, q, qd, None, wbc.MANIPULABILITY_JOINT)  # noqa: E731
    reference = jax.jit(plain)(q, qd)
    _patch(products)
    got = jax.jit(products.with_elementwise_linalg(plain))(q, qd)
    rel = max(float(jnp.max(jnp.abs(g - r)) / (1 + jnp.max(jnp.abs(r))))
              for g, r in zip(jax.tree.leaves(got), jax.tree.leaves(reference)))
    print(f"whole_body with the column versions against the CPU's program: {rel:.2e} relative")
    assert rel < 1e-10, rel


def count():
    """whole_body (vmapped over 8, every rewrite applied) with the entry-by-entry and the column versions: jaxpr
    equations, StableHLO lines, and the seconds to trace and to lower it (this machine; float32)."""
    import time

    import jax
    import jax.numpy as jnp

    from tdpa_jax.core import products
    from tdpa_jax.slaves.sam import plant, wbc

    model = plant.load_model()
    mx, sites = plant.put(model)
    Q, QD = jnp.tile(jnp.asarray(model.key_qpos[0]), (8, 1)), jnp.zeros((8, model.nv))
    plain = lambda q, qd: wbc._whole_body(mx, sites, q, qd, None, wbc.MANIPULABILITY_JOINT)  # noqa: E731
    for name in ("entry by entry", "column by column"):
        if name == "column by column":
            _patch(products)
        f = jax.vmap(products.with_elementwise_linalg(plain))
        t0 = time.perf_counter()
        equations = len(jax.make_jaxpr(f)(Q, QD).jaxpr.eqns)
        t1 = time.perf_counter()
        lines = jax.jit(f).lower(Q, QD).as_text().count("\n")
        t2 = time.perf_counter()
        print(f"{name}: {equations} jaxpr equations, {lines} StableHLO lines; trace {t1 - t0:.1f} s, lower {t2 - t1:.1f} s")


def _patch(products):
    products.cholesky_elementwise = cholesky_columns
    products.triangular_solve_elementwise = triangular_solve_columns


if __name__ == "__main__":
    if sys.argv[1:2] == ["--check"]:
        check()
    elif sys.argv[1:2] == ["--count"]:
        count()
    elif sys.argv[1:2] == ["--run"]:
        # the scripts choose x64 from --precision before importing jax; importing products imports it first
        os.environ.setdefault("JAX_ENABLE_X64", "1" if "float64" in sys.argv else "0")
        from tdpa_jax.core import products

        _patch(products)
        script = sys.argv[2]
        sys.argv = sys.argv[2:]
        sys.path.insert(0, os.path.dirname(os.path.abspath(script)))
        runpy.run_path(script, run_name="__main__")
    else:
        sys.exit(__doc__)

"""Candidates for issue 22 item 2 (the controller-model teleop step >= 1.0x raw ``mjx.step``), applied to the
library in this process only, then a bench script run as it is (session 36):

- ``chain``: every small product of ``core.products`` (the GPU branch of ``wbc.whole_body``) as a chain of
  multiply-adds over its contraction (sum_k a_k * b_k written out for a contraction of at most 16), instead of a
  broadcast multiply and a ``reduce``. Why: session 23's profile put 73 % of whole_body's time on an H100 in ~140
  fusions, most of them the products' reductions. A reduction ends an XLA:GPU fusion (its result is written
  out), while a chain of multiply-adds is elementwise work that fuses with its producers and consumers; with
  ``sim.factorisations = "unrolled"`` the controller then holds no reduction, solver or GEMM call at all.
- ``lean``: ``wbc._whole_body`` without one of its two tangents of the velocity pass: the gravity G(q) =
  -sum_b m_b Jp_b^T g directly from the bodies' Jacobians (they are there for M) instead of bias - C qd (one
  tangent of the linearised pass along qd less), and the null-space basis Z = S (I - J^T A^-1 J) for the default
  S (rows 6-12) as those rows of the projector, not as a product with S.

    python3 bench/experiments/whole_body_variants.py VARIANTS SCRIPT [ARGS...]

VARIANTS: "none", or a comma-separated subset of chain (or chainN: chains of at most N terms, default 16), lean,
slave (``SamSlave.advance``, the torques, allocation and plant step, through ``dots_as_products_off_cpu(linalg=True)``). SCRIPT runs as __main__ with ARGS (e.g.
bench/bench_wbc.py --loop teleop --plants controller-model ...). ``--check`` instead of SCRIPT: the variants'
whole_body terms (their GPU branch, evaluated on this machine) against the library's program at 64 states,
float64, each term's largest difference relative to its scale.
"""
import os
import runpy
import sys

if "float64" in sys.argv:  # before jax is imported: the bench script's own setting comes too late
    os.environ.setdefault("JAX_ENABLE_X64", "1")

import jax
import jax.numpy as jnp
import numpy as np

from tdpa_jax.core import products
from tdpa_jax.slaves.sam import plant, rigid_tree, wbc

CHAIN_MAX = 16  # contractions of at most this many terms become multiply-add chains
library_dot_as_product = products.dot_as_product
library_whole_body = wbc._whole_body


def dot_as_chain(lhs, rhs, dimension_numbers, preferred_element_type=None, **_):
    """``lax.dot_general`` as sum_k lhs_k * rhs_k written out (k over the flattened contraction), elementwise work
    only; a contraction of more than CHAIN_MAX terms as the library's multiply + sum."""
    (lhs_contract, rhs_contract), (lhs_batch, rhs_batch) = dimension_numbers
    terms = int(np.prod([lhs.shape[d] for d in lhs_contract])) if lhs_contract else 1
    if terms > CHAIN_MAX:
        return library_dot_as_product(lhs, rhs, dimension_numbers, preferred_element_type)
    lhs_free = [d for d in range(lhs.ndim) if d not in lhs_contract and d not in lhs_batch]
    rhs_free = [d for d in range(rhs.ndim) if d not in rhs_contract and d not in rhs_batch]
    lhs_t = jnp.transpose(lhs, [*lhs_batch, *lhs_contract, *lhs_free])
    rhs_t = jnp.transpose(rhs, [*rhs_batch, *rhs_contract, *rhs_free])
    nb, nl, nr, nc = len(lhs_batch), len(lhs_free), len(rhs_free), len(lhs_contract)
    batch_shape = lhs_t.shape[:nb]
    lhs_k = lhs_t.reshape(batch_shape + (terms,) + lhs_t.shape[nb + nc:] + (1,) * nr)
    rhs_k = rhs_t.reshape(batch_shape + (terms,) + (1,) * nl + rhs_t.shape[nb + nc:])
    out = None
    for k in range(terms):
        term = jax.lax.index_in_dim(lhs_k, k, nb, keepdims=False) * jax.lax.index_in_dim(rhs_k, k, nb, keepdims=False)
        out = term if out is None else out + term
    if out is None:  # an empty contraction
        out = jnp.zeros(batch_shape + lhs_t.shape[nb + nc:] + rhs_t.shape[nb + nc:], jnp.result_type(lhs, rhs))
    return out.astype(preferred_element_type) if preferred_element_type is not None else out


def lean_whole_body(mx, sites: plant.Sites, q, qd, selection, manipulability_joint: int) -> wbc.WholeBody:
    """``wbc._whole_body`` with G(q) from the bodies' Jacobians and Z as rows of the projector (module docstring)."""
    n = q.shape[-1]
    default_selection = selection is None
    S = jnp.asarray(wbc.basis_selection(n) if default_selection else selection, q.dtype)
    kin = rigid_tree.kinematics(mx, q)
    terms = rigid_tree.body_terms(mx, kin)
    M = rigid_tree.mass_matrix(mx, terms)
    J = rigid_tree.site_jacobian(mx, kin, sites.tool)
    A_factor, gram_inv_J = wbc.gram(J)
    if default_selection:  # rows N_BASE.. of I - J^T A^-1 J
        Z = jnp.eye(n, dtype=q.dtype)[wbc.N_BASE:] - J[:, wbc.N_BASE:].T @ gram_inv_J
    else:
        Z = wbc.nullspace_basis(J, S, gram_inv_J)
    N, Lambda_n = wbc.dynamic_nullspace_map(Z, M)

    bias, twice_C = jax.linearize(lambda v: rigid_tree.bias(mx, kin, terms, v), qd)
    J_dot = rigid_tree.site_jacobian_dot(mx, kin, sites.tool, qd, J)
    e_joint = jnp.zeros_like(q).at[manipulability_joint].set(1.0)
    dJ_dq10 = rigid_tree.site_jacobian_dot(mx, kin, sites.tool, e_joint, J)

    V, V_n = J @ qd, N @ qd
    w1 = Z.T @ V_n
    w2 = qd - w1
    C_w1 = 0.5 * twice_C(w1)
    (twice_Ct_w2,) = jax.linear_transpose(twice_C, qd)(w2)
    g = jnp.asarray(mx.opt.gravity, q.dtype)
    gravity = -jnp.einsum("bik,b,i->k", terms.jacp, terms.mass, g)  # G = -sum_b m_b Jp_b^T g

    Minv_Jt_C_w1 = jax.scipy.linalg.cho_solve(jax.scipy.linalg.cho_factor(M), jnp.concatenate([J.T, C_w1[:, None]], axis=1))
    Lambda_x_inv = J @ Minv_Jt_C_w1[:, :-1]
    Lambda_x = jax.scipy.linalg.cho_solve(jax.scipy.linalg.cho_factor(Lambda_x_inv), jnp.eye(6, dtype=q.dtype))
    mu_xn_Vn = Lambda_x @ (J @ Minv_Jt_C_w1[:, -1] - J_dot @ w1)
    mu_nx_V = -wbc.nullspace_basis_dot(J, J_dot, S, M @ w2, (A_factor, gram_inv_J)) - Z @ (0.5 * twice_Ct_w2)

    w = jnp.prod(jnp.diagonal(A_factor[0]))
    dw = w * jnp.sum(gram_inv_J * dJ_dq10)
    return wbc.WholeBody(
        M=M, bias=bias, gravity=gravity, R_world_tool=kin.site_rot[sites.tool], p_world_tool=kin.site_pos[sites.tool],
        J_tool=J, J_tool_dot=J_dot, J_platform=rigid_tree.site_jacobian(mx, kin, sites.platform), Z=Z, N=N,
        Lambda_x=Lambda_x, Lambda_x_inv=Lambda_x_inv, Lambda_n=Lambda_n, V=V, V_n=V_n, mu_xn_Vn=mu_xn_Vn, mu_nx_V=mu_nx_V,
        manipulability=w, manipulability_gradient=dw, damping_force=mx.dof_damping * qd,
    )


library_advance = None


def apply(variants):
    global CHAIN_MAX, library_advance
    from tdpa_jax.slaves.sam import teleop
    library_advance = library_advance or teleop.SamSlave.advance
    if "slave" in variants:  # the slave's torques and plant step (everything of a teleop step after whole_body) rewritten too
        def advance(self, params, state, sense, wrench_control, wrench_env, dt):
            leaves, tree = jax.tree.flatten((params, state, sense, wrench_control, wrench_env))
            step = lambda *flat: library_advance(self, *jax.tree.unflatten(tree, flat), dt)  # noqa: E731
            return products.dots_as_products_off_cpu(step, linalg=True)(*leaves)
        teleop.SamSlave.advance = advance
    else:
        teleop.SamSlave.advance = library_advance
    chain = [v for v in variants if v.startswith("chain")]
    CHAIN_MAX = int(chain[0][len("chain"):] or 16) if chain else 16
    products.dot_as_product = dot_as_chain if chain else library_dot_as_product
    wbc._whole_body = lean_whole_body if "lean" in variants else library_whole_body


def check():
    """Each variant's GPU-branch whole_body against the library's CPU program, float64, 64 states."""
    model = plant.load_model(plant.DEFAULT_MODEL)
    mx, sites = plant.put(model)
    rng = np.random.default_rng(0)
    q = jnp.asarray(model.key_qpos[0] + 0.3 * rng.normal(size=(64, model.nv)))
    qd = jnp.asarray(rng.normal(size=(64, model.nv)))
    apply(())
    reference = jax.vmap(lambda q, qd: library_whole_body(mx, sites, q, qd, None, wbc.MANIPULABILITY_JOINT))(q, qd)
    for variants in (("chain",), ("chain64",), ("lean",), ("chain", "lean")):
        apply(variants)
        f = lambda q, qd: wbc._whole_body(mx, sites, q, qd, None, wbc.MANIPULABILITY_JOINT)  # noqa: E731
        got = jax.vmap(products.with_elementwise_linalg(f))(q, qd)
        worst = {name: float(jnp.max(jnp.abs(a - b)) / (jnp.max(jnp.abs(b)) + 1e-300))
                 for name, a, b in zip(wbc.WholeBody._fields, got, reference)}
        name, err = max(worst.items(), key=lambda kv: kv[1])
        print(f"{'+'.join(variants):11s} largest relative difference {err:.1e} ({name}); "
              + " ".join(f"{k} {v:.0e}" for k, v in worst.items()))
    apply(())


if __name__ == "__main__":
    chosen, script = sys.argv[1], sys.argv[2]
    if script == "--check":
        jax.config.update("jax_enable_x64", True)
        check()
        sys.exit(0)
    apply(() if chosen == "none" else tuple(chosen.split(",")))
    sys.argv = [script, *sys.argv[3:]]
    runpy.run_path(script, run_name="__main__")

"""float32 error of ``wbc.whole_body``'s terms against float64, as the CPU computes them (LAPACK) and as a GPU
would (``core.products``: the products alone, and with the factorisations unrolled, session 28's candidate),
each term's largest error relative to its scale over a batch of states near the home pose (issue 22 item 2).

    python3 bench/experiments/whole_body_precision.py [BATCH]
"""
import sys

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)  # a script: float64 for the reference, float32 scoped below
from tdpa_jax.core import products  # noqa: E402
from tdpa_jax.slaves.sam import plant, wbc  # noqa: E402

batch = int(sys.argv[1]) if len(sys.argv) > 1 else 64
model = plant.load_model()
sites = plant.put(model)[1]
rng = np.random.default_rng(0)
q = np.asarray(model.key_qpos[0]) + 0.05 * rng.normal(size=(batch, model.nv))
qd = 0.2 * rng.normal(size=(batch, model.nv))


def terms(rewrite, dtype):
    with jax.enable_x64(dtype == np.float64):
        mx = plant.put(model)[0]
        f = rewrite(lambda q, qd: wbc._whole_body(mx, sites, q, qd, None, wbc.MANIPULABILITY_JOINT))
        return jax.tree.map(np.asarray, jax.jit(jax.vmap(f))(jnp.asarray(q, dtype), jnp.asarray(qd, dtype)))


reference = terms(lambda f: f, np.float64)
variants = {"cpu (LAPACK)": lambda f: f, "products": products.with_dots_as_products,
            "products + unrolled factorisations": products.with_elementwise_linalg}
errors = {name: terms(rewrite, np.float32) for name, rewrite in variants.items()}
print(f"{'term':24s} {'scale':>9s}  " + "  ".join(f"{name:>34s}" for name in variants))
for field in reference._fields:
    ref = getattr(reference, field)
    scale = np.abs(ref).max() + 1e-30
    print(f"{field:24s} {scale:9.2e}  " + "  ".join(f"{np.abs(getattr(e, field) - ref).max() / scale:34.1e}"
                                                   for e in errors.values()))

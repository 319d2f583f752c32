"""How long the vmapped ``wbc.whole_body`` takes to trace and lower, and to compile, on this machine (issue 22
item 2, session 22: what the platform switch of ``core.products`` adds to a SAM program's first compile).
Run it from each tree in turn, in fresh processes (the first run of a process warms caches):

    PYTHONPATH=OLD python3 bench/experiments/whole_body_lowering.py old; python3 bench/experiments/whole_body_lowering.py new

``--linalg``: with session 28's candidate switched on (``products.dots_as_products_off_cpu(..., linalg=True)``:
the GPU branch's factorisations unrolled too), which the CPU traces though it lowers only its own branch.
"""
import os
import sys
import time

os.environ.setdefault("JAX_ENABLE_X64", "1")
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from tdpa_jax.core import products  # noqa: E402
from tdpa_jax.slaves.sam import plant, wbc  # noqa: E402

if "--linalg" in sys.argv:  # read by wbc.whole_body while it is traced
    import functools

    products.dots_as_products_off_cpu = functools.partial(products.dots_as_products_off_cpu, linalg=True)

model = plant.load_model()
mx, sites = plant.put(model)
q = jnp.zeros((64, model.nv))
f = jax.jit(jax.vmap(lambda q, qd: wbc.whole_body(mx, sites, q, qd)))
t0 = time.perf_counter()
lowered = f.lower(q, q)
t1 = time.perf_counter()
lowered.compile()
print(" ".join(sys.argv[1:]), f"trace+lower {t1 - t0:.2f} s, compile {time.perf_counter() - t1:.2f} s")

"""Where the whole-body controller's time goes (issue 22 item 2): each part jitted and vmapped alone over
one batch of distinct states, one call, instance-calls/s, beside raw ``mjx.step`` on the same model.

Parts: ``mjx.step``; MJX's position pass (kinematics, com, crb) + full M; M, bias, gravity and the tool
Jacobian from MJX (``plant.mjx_dynamics``, before session 17 ``plant.dynamics``) and from ``rigid_tree``
(``plant.dynamics``, where the checkout has it); ``wbc.whole_body``. Before/after a change: run it from each checkout in turn on
the same quiet machine (``PYTHONPATH=<old checkout> python bench/bench_wbc_parts.py``), as bench/RESULTS.md does.

    python bench/bench_wbc_parts.py [--batch 1024] [--precision float32|float64] [--fusion on|off] [--parts a,b]
             [--dots-as-products] [--linalg-elementwise] [--json OUT]
"""
import argparse
import collections
import json
import os
import re
import time

parser = argparse.ArgumentParser()
parser.add_argument("--batch", type=int, default=1024)
parser.add_argument("--precision", choices=["float32", "float64"], default="float32")
parser.add_argument("--fusion", choices=["on", "off"], default="on",
                    help="off: the CLI's flags for MJX programs on a CPU-only machine (fusion and LLVM's expensive passes off)")
parser.add_argument("--repeats", type=int, default=5)
parser.add_argument("--parts", default=None, help="comma-separated names (or parts of names) to run; default all")
parser.add_argument("--dots-as-products", action="store_true",
                    help="also time rigid_tree's dynamics and whole_body with every dot_general as multiply + sum "
                         "(tdpa_jax.core.products), and print each part's kernels by kind")
parser.add_argument("--linalg-elementwise", action="store_true",
                    help="also time whole_body with its products as multiply + sum and its Cholesky factorisations and "
                         "triangular solves unrolled (tdpa_jax.core.products.with_elementwise_linalg; session 28's candidate)")
parser.add_argument("--profile", default=None, help="trace one call of each part into DIR/<part> (perfetto_trace.json.gz, "
                    "for bench/profile_summary.py)")
parser.add_argument("--json", default=None)
args = parser.parse_args()
os.environ.setdefault("JAX_ENABLE_X64", "1" if args.precision == "float64" else "0")
if args.fusion == "off":
    from tdpa_jax.cli import cpu_mjx_xla_flags  # imports no jax

    os.environ["XLA_FLAGS"] = cpu_mjx_xla_flags(os.environ.get("XLA_FLAGS", ""))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from mujoco import mjx  # noqa: E402

from tdpa_jax.slaves.sam import plant, wbc  # noqa: E402

model = plant.load_model()
mx, sites = plant.put(model)
n = model.nv


def raw_step(q, qd):
    d = mjx.make_data(mx).replace(qpos=q, qvel=qd)
    return mjx.step(mx, d).qpos


def position_and_m(q, qd):
    return mjx.full_m(mx, plant.position_pass(mx, q))


def mjx_dynamics(q, qd):
    return getattr(plant, "mjx_dynamics", plant.dynamics)(mx, sites, q, qd)


def tree_dynamics(q, qd):
    return plant.dynamics(mx, sites, q, qd)


def whole_body(q, qd):
    return wbc.whole_body(mx, sites, q, qd)


def whole_body_as_written(q, qd):
    """whole_body without its platform switch: what the rewrites below start from (rewriting the switched function
    would leave its branches, bound as they are, untouched and time the CPU's program)."""
    return wbc._whole_body(mx, sites, q, qd, None, wbc.MANIPULABILITY_JOINT)


def kernel_counts(compiled_text: str) -> dict:
    """Instructions of a compiled module's ENTRY computation by kind (``compiled.as_text()``; on a GPU each
    fusion or custom call is about one kernel launch; while loops' bodies are not counted)."""
    entry = compiled_text[compiled_text.index("ENTRY"):]
    entry = entry[:entry.index("\n}")]
    counts = collections.Counter()
    for line in entry.splitlines()[1:]:
        m = re.search(r"=\s*(?:\([^=]*\)|\S+)\s+([\w\-]+)\(", line)
        if not m:
            continue
        op = m.group(1)
        if op == "custom-call":
            target = re.search(r'custom_call_target="([^"]+)"', line)
            op = "custom-call " + (target.group(1) if target else "?")
        elif op == "fusion":
            kind = re.search(r"kind=(\w+)", line)
            op = "fusion " + (kind.group(1) if kind else "?")
        if op not in ("parameter", "get-tuple-element", "tuple", "constant", "bitcast"):
            counts[op] += 1
    return dict(sorted(counts.items()))


home = np.asarray(model.key_qpos[0])
rng = np.random.default_rng(0)
q = jnp.asarray(home + 0.05 * rng.normal(size=(args.batch, n)))
qd = jnp.asarray(0.2 * rng.normal(size=(args.batch, n)))

parts = {"mjx.step": raw_step, "position pass + full M": position_and_m, "dynamics (MJX)": mjx_dynamics}
if hasattr(plant, "mjx_dynamics"):  # a checkout with rigid_tree
    parts["dynamics (rigid_tree)"] = tree_dynamics
parts["wbc.whole_body"] = whole_body
REWRITES = {", dots as products": "with_dots_as_products", ", linalg elementwise": "with_elementwise_linalg"}
if args.dots_as_products:
    from tdpa_jax.core.products import with_dots_as_products

    if "dynamics (rigid_tree)" in parts:
        parts["dynamics (rigid_tree), dots as products"] = with_dots_as_products(tree_dynamics)
    parts["wbc.whole_body, dots as products"] = with_dots_as_products(whole_body_as_written)
if args.linalg_elementwise:
    from tdpa_jax.core.products import with_elementwise_linalg

    parts["wbc.whole_body, linalg elementwise"] = with_elementwise_linalg(whole_body_as_written)
if args.parts:
    parts = {name: fn for name, fn in parts.items() if name == "mjx.step" or any(key in name for key in args.parts.split(","))}

rows = []
raw_rate = None
fn_args = (q, qd)
for name, fn in parts.items():
    jitted = jax.jit(jax.vmap(fn))
    t0 = time.perf_counter()
    compiled = jitted.lower(*fn_args).compile()
    compile_s = time.perf_counter() - t0
    out = jax.block_until_ready(compiled(*fn_args))
    assert all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves(out)), f"{name}: non-finite output"
    times = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(*fn_args))
        times.append(time.perf_counter() - t0)
    rate = args.batch / float(np.median(times))
    raw_rate = raw_rate or rate
    rows.append({"part": name.strip(), "instance_calls_per_s": rate, "ratio_to_mjx_step": rate / raw_rate,
                 "compile_s": compile_s})
    rows[-1]["kernels"] = kernel_counts(compiled.as_text())
    if args.profile:
        with jax.profiler.trace(os.path.join(args.profile, re.sub(r"[^a-z0-9]+", "_", name.lower()).strip("_")),
                                create_perfetto_trace=True):
            jax.block_until_ready(compiled(*fn_args))
    suffix = next((s for s in REWRITES if name.endswith(s)), None)
    if suffix is not None:  # the same outputs as the part it rewrites
        reference = jax.block_until_ready(jax.jit(jax.vmap(parts[name[:-len(suffix)]]))(*fn_args))
        rows[-1]["max_abs_difference"] = max(float(jnp.max(jnp.abs(a - b))) for a, b in
                                             zip(jax.tree.leaves(reference), jax.tree.leaves(out)))
    print(f"{name:42s} {rate:10.3e}/s  x{rate / raw_rate:6.2f} of mjx.step  (compile {compile_s:5.1f} s)",
          {k: rows[-1][k] for k in ("kernels", "max_abs_difference") if k in rows[-1]}, flush=True)

import tdpa_jax  # noqa: E402

info = {"source": os.path.dirname(tdpa_jax.__file__), "device": str(jax.devices()[0]), "backend": jax.default_backend(), "jax": jax.__version__,
        "precision": args.precision, "fusion": args.fusion, "batch": args.batch, "rows": rows}
if args.json:
    with open(args.json, "w") as f:
        json.dump(info, f, indent=2)

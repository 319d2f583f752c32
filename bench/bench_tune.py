"""Cost of one gradient of the 1-DoF wall objective (tune.objective, the gain K) against one forward rollout of
the same batch, and the compiled peak temporary memory of the gradient, for a 20 s rollout at 1 kHz: reverse
mode with three scans under the objective (checkpointed segments, scanning.checkpointed_scan's default;
segments and every step checkpointed, remat_steps=True; a plain lax.scan; and segments with the inner scan
unrolled 4x), and forward mode (tune.gradient_fn, one tangent per gain).

    python bench/bench_tune.py [--batch 64] [--seconds 2] [--memory-batches 1,1024] [--json OUT.json]

Memory is XLA's own accounting of the compiled program (``memory_analysis().temp_size_in_bytes``), so the
20 s / batch 1024 figures need only a compilation, not a run.
"""
from __future__ import annotations

import argparse
import contextlib
import functools
import json
import os
import time

parser = argparse.ArgumentParser()
parser.add_argument("--batch", type=int, default=64)
parser.add_argument("--seconds", type=float, default=2.0)
parser.add_argument("--memory-batches", default="1,1024")
parser.add_argument("--memory-seconds", type=float, default=20.0)
parser.add_argument("--gains", default=None, help="tuned gains and start values, e.g. K=0.0025,slave_kp=50,slave_kd=2 "
                    "(default: the tune-1dof-wall config's K)")
parser.add_argument("--variants", default=None, help="comma-separated subset of the scans (default: all)")
parser.add_argument("--profile", default=None, help="trace one forward and one value+gradient (--profile-variant's scan) into DIR/forward, DIR/gradient")
parser.add_argument("--profile-variant", default="segments", help="the scan of the profiled gradient (a --variants name)")
parser.add_argument("--json", default=None)
args = parser.parse_args()
os.environ.setdefault("JAX_ENABLE_X64", "1")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from tdpa_jax.core import scanning
from tdpa_jax.engines import tune  # noqa: E402

import tomllib  # noqa: E402

raw = tomllib.loads(tune.builtin_tunes()["tune-1dof-wall"].read_text())
if args.gains:
    raw["tune"] = {k: float(v) for k, v in (item.split("=") for item in args.gains.split(","))}


def problem_for(batch, seconds, gradient="reverse"):
    r = {**raw, "train": {**raw["train"], "scenarios": batch, "sim": {**raw["train"]["sim"], "duration": seconds}},
         "holdout": {**raw["holdout"], "scenarios": 1}, "optimizer": {**raw["optimizer"], "gradient": gradient}}
    spec, train, holdout = tune.parse_tune(r, None)
    return spec, tune.Problem(spec, train, holdout)


def timed(fn, *a):
    jax.block_until_ready(fn(*a))  # compile + warm
    times = []
    for _ in range(3):
        t = time.perf_counter()
        jax.block_until_ready(fn(*a))
        times.append(time.perf_counter() - t)
    return float(np.median(times))


# (the scan under the objective, the gradient mode): reverse mode through segments checkpointed (the scan's
# default), also every step, none, or the segments' steps unrolled; and forward mode (one tangent: K)
VARIANTS = {
    "segments": (scanning.checkpointed_scan, "reverse"),
    "segments+steps": (functools.partial(scanning.checkpointed_scan, remat_steps=True), "reverse"),
    "forward-mode": (scanning.checkpointed_scan, "forward"),
}


LIBRARY_SCAN = scanning.checkpointed_scan  # bound now: scan_variant swaps the module's name


def with_segment(choose, unroll=None):
    """checkpointed_scan with the segment ``choose(steps)`` whatever the caller asks (None: the library's
    memory-optimal default, 0: no checkpoints): the segment-length questions of issue 22 item 3; and with
    ``unroll`` steps a loop iteration where given, whatever the caller's (the objectives pass their own)"""
    def scan(step, state, steps, segment=None, **options):
        return LIBRARY_SCAN(step, state, steps, choose(steps), **(options if unroll is None else {**options, "unroll": unroll}))
    return scan


def sqrt_steps(steps):
    """checkpointed_scan's default segment before session 23"""
    return max(1, round(steps ** 0.5))


for length in (200, 500, 1000):
    VARIANTS[f"segments{length}"] = (with_segment(lambda steps, length=length: length), "reverse")
VARIANTS["segments-sqrt"] = (with_segment(sqrt_steps), "reverse")
VARIANTS["no-checkpoints"] = VARIANTS["plain"] = (with_segment(lambda steps: 0), "reverse")  # two names, one scan
# the scans unrolled (XLA fuses a few steps' elementwise work into one kernel: fewer launches a step on a GPU,
# where batch 1024 is launch-bound); each of these also times its own forward (the evaluation unrolled alike)
for unroll in (4, 16):
    VARIANTS[f"segments+unroll{unroll}"] = (with_segment(lambda steps: None, unroll), "reverse")
for unroll in (2, 4, 8):
    VARIANTS[f"no-checkpoints-unroll{unroll}"] = (with_segment(lambda steps: 0, unroll), "reverse")
# forward mode through each scan structure (checkpoints do nothing to a jvp, the loop nesting may)
VARIANTS["forward-mode-sqrt"] = (with_segment(sqrt_steps), "forward")
VARIANTS["forward-mode-optimal"] = (with_segment(lambda steps: None), "forward")


@contextlib.contextmanager
def scan_variant(label):
    original = scanning.checkpointed_scan
    scanning.checkpointed_scan = VARIANTS[label][0]
    try:
        yield
    finally:
        scanning.checkpointed_scan = original


rows = {"device": str(jax.devices()[0]), "card": jax.devices()[0].device_kind, "jax": jax.__version__,
        "batch": args.batch, "seconds": args.seconds, "timing": [], "memory": []}
spec, prob = problem_for(args.batch, args.seconds)
theta = {k: jnp.asarray(v) for k, v in tune.to_unconstrained(spec.tune).items()}
t_forward = timed(prob.evaluate_train, theta)
rows["forward_s"] = t_forward
labels = list(VARIANTS) if args.variants is None else args.variants.split(",")
for label in labels:
    with scan_variant(label):
        _, prob_v = problem_for(args.batch, args.seconds, VARIANTS[label][1])
        t_grad = timed(prob_v.value_and_grad, theta)  # traced (and compiled) inside the context
        (_, _), grad = prob_v.value_and_grad(theta)
        if not all(np.all(np.isfinite(np.asarray(g))) for g in grad.values()):
            raise SystemExit(f"{label}: the gradient is not finite ({ {k: np.asarray(g).tolist() for k, g in grad.items()} }); "
                             "a time of a NaN gradient is not reported")
        t_own = timed(prob_v.evaluate_train, theta) if "unroll" in label else t_forward  # the forward through the same scan
    rows["timing"].append({"scan": label, "value_and_grad_s": t_grad, "ratio": t_grad / t_forward,
                           "forward_same_scan_s": t_own, "ratio_to_same_scan_forward": t_grad / t_own})
    print(f"batch {args.batch}, {args.seconds} s, {label}: forward {t_forward:.3f} s, value+gradient {t_grad:.3f} s, "
          f"ratio {t_grad / t_forward:.2f}" + (f"; its own scan's forward {t_own:.3f} s, ratio {t_grad / t_own:.2f}"
                                               if t_own != t_forward else ""), flush=True)

for batch in [int(b) for b in args.memory_batches.split(",") if b]:  # "" skips the memory figures
    spec_m, prob_m = problem_for(batch, args.memory_seconds)
    for label in labels:
        with scan_variant(label):
            def loss(th):
                params = tune.apply_gains(prob_m.train_params, tune.constrain(th), prob_m.dof)
                J = jnp.mean(jax.vmap(lambda p: tune.objective(prob_m.training_config, p, spec_m.objective)[0])(params))
                return J, None

            compiled = jax.jit(tune.gradient_fn(loss, VARIANTS[label][1], len(theta))).lower(theta).compile()
        temp = getattr(compiled.memory_analysis(), "temp_size_in_bytes", None)
        rows["memory"].append({"batch": batch, "seconds": args.memory_seconds, "scan": label, "temp_bytes": temp})
        print(f"gradient of a {args.memory_seconds:g} s rollout, batch {batch}, {label}: temp {temp / 2**20:.1f} MiB",
              flush=True)
if args.profile:
    with scan_variant(args.profile_variant):
        _, prob_p = problem_for(args.batch, args.seconds, VARIANTS[args.profile_variant][1])
        jax.block_until_ready(prob_p.value_and_grad(theta))
    for name, fn in (("forward", prob.evaluate_train), ("gradient", prob_p.value_and_grad)):  # one trace each
        with jax.profiler.trace(os.path.join(args.profile, name), create_perfetto_trace=True):
            jax.block_until_ready(fn(theta))
if args.json:
    with open(args.json, "w") as f:
        json.dump(rows, f, indent=2)
print(json.dumps(rows))

"""Do float32 rollouts show the PC statistics of float64 ones (issue 22, session 24)? Runs the 1-DoF/3-DoF
loop over random scenarios (the generator of tests/test_teleop.py: delays up to 1 s, jitter, loss) in float64
and in float32 (float32-cast parameters, x64 on, as the tests do) and prints, per metric, the mean of the
float64 values, the mean signed float32 - float64 difference and its spread over the scenarios (a bias shows
as a mean difference many standard errors from 0; the loop's rounding chaos as spread only).

    python3 bench/experiments/float32_pc_statistics.py [SCENARIOS] [SECONDS] [--energy-scale S] [--seeded] [--json OUT]

``--seeded``: scenario i from its own generator, as tests/test_teleop.py::test_float32_pcs_act_where_float64_ones_do
draws them (``32 5 --seeded`` is that test's set); else one generator for all, the module's.

``--energy-scale`` multiplies the operator's stiffness and amplitude, so the energies handled grow by ~S^2
(the float32 allowance of session 23 grew with the run's cumulative energies). Run it from outside the
checkout with the tree to measure on PYTHONPATH.
"""
import argparse
import json
import os
import sys

os.environ.setdefault("JAX_ENABLE_X64", "1")
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "..", "tests"))
from test_teleop import SEEDED_DRAWS, _random_case, _study  # noqa: E402  (the tests' scenario generator)

from tdpa_jax.kinds import scenario  # noqa: E402
from tdpa_jax.loops import teleop  # noqa: E402

parser = argparse.ArgumentParser()
parser.add_argument("scenarios", type=int, nargs="?", default=64)
parser.add_argument("seconds", type=float, nargs="?", default=5.0)
parser.add_argument("--energy-scale", type=float, default=1.0)
parser.add_argument("--seeded", action="store_true")
parser.add_argument("--json", default=None)
args = parser.parse_args()

cases = [_random_case(i, 1, np.random.default_rng(SEEDED_DRAWS + i) if args.seeded else None)
         for i in range(args.scenarios)]
for case in cases:
    case["operator"]["amplitude"] *= args.energy_scale
    case["operator"]["offset"] *= args.energy_scale
study = _study(cases, duration=args.seconds)
params, axes = scenario.study_params(study)
cfg = scenario.loop_config(study, record_every=0)
s64 = teleop.batched_rollout(cfg, params, axes)[0]
params32 = jax.tree_util.tree_map(lambda x: x.astype(jnp.float32) if x.dtype == jnp.float64 else x, params)
s32 = teleop.batched_rollout(cfg, params32, axes)[0]
print(teleop.__file__)
rows = {}
for name in ("pc_fraction_master", "pc_fraction_slave", "peak_master_force", "peak_slave_force", "drift_rms",
             "energy_throughput", "min_passivity_margin"):
    a, b = np.asarray(getattr(s64, name), float), np.asarray(getattr(s32, name), float)
    d = b - a
    rows[name] = {"float64_mean": a.mean(), "mean_difference": d.mean(), "standard_error": d.std() / np.sqrt(len(d)),
                  "median_abs_difference": float(np.median(np.abs(d)))}
    print(f"{name:22s} float64 mean {a.mean():10.4g}   float32 - float64: mean {d.mean():+10.3g} "
          f"(+- {d.std() / np.sqrt(len(d)):.2g})   median |.| {np.median(np.abs(d)):.3g}")
print(f"worst margin: float64 {np.asarray(s64.min_passivity_margin).min():.3g} J, "
      f"float32 {np.asarray(s32.min_passivity_margin).min():.3g} J")
if args.json:
    json.dump({"tdpa_jax": teleop.__file__, "args": vars(args), "rows": rows}, open(args.json, "w"), indent=2)

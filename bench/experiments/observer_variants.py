"""ch3-1dof-wall's nine cases under four passivity-observer variants (issue 22, item 0; CPU is enough):

  python3 bench/experiments/observer_variants.py

cumulative W = E_in^remote - E_out + E_PC or recursive (passivity.observe), each with the PCs acting on
any W < 0 or only on W < -verdicts.pc_allowance (the loops' rounding allowance), and the recursive one
with a 1e-15 J allowance (how little it takes to move the trajectories). Prints each case's PC
activity and final drift, and the first step at which the master PC's activity departs from the
cumulative, no-tolerance variant (the thesis's law read literally).
"""
import os
import tomllib
from pathlib import Path

os.environ.setdefault("JAX_ENABLE_X64", "1")

import jax  # noqa: E402
import numpy as np  # noqa: E402

from tdpa_jax.core import passivity, verdicts  # noqa: E402
from tdpa_jax.io import config  # noqa: E402
from tdpa_jax.kinds import scenario  # noqa: E402
from tdpa_jax.loops import teleop  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
RECURSIVE, ALLOWANCE = passivity.observe, verdicts.pc_allowance


def cumulative(port, energy_in_remote):
    return energy_in_remote - port.energy_out + port.energy_pc


def main():
    raw = tomllib.loads((ROOT / "tdpa_jax" / "studies" / "ch3-1dof-wall.toml").read_text())
    raw["sim"]["record_every"] = 1
    study = config.parse_study(raw)
    params, axes = scenario.study_params(study)
    cfg = scenario.loop_config(study)
    runs = {}
    none = lambda e, dtype: 0.0 * ALLOWANCE(e, dtype)  # noqa: E731
    tiny = lambda e, dtype: 1e-15 + 0.0 * ALLOWANCE(e, dtype)  # noqa: E731
    for name, observer, allowance in (("cumulative", cumulative, none), ("recursive", RECURSIVE, none),
                                      ("cumulative+tolerance", cumulative, ALLOWANCE),
                                      ("recursive+tolerance", RECURSIVE, ALLOWANCE), ("recursive+1e-15 J", RECURSIVE, tiny)):
        # the loop looks both up at trace time; clear_caches forces a new trace for each variant
        passivity.observe, verdicts.pc_allowance = observer, allowance
        jax.clear_caches()
        runs[name] = teleop.batched_rollout(cfg, params, axes)
    passivity.observe, verdicts.pc_allowance = RECURSIVE, ALLOWANCE
    names = [case.name for case in study.cases]
    reference = runs["cumulative"][1].pc_active_master
    for name, (summary, traj) in runs.items():
        print(f"{name:22s} pc_fraction_master {np.round(np.asarray(summary.pc_fraction_master), 3).tolist()}")
        print(f"{'':22s} pc_fraction_slave  {np.round(np.asarray(summary.pc_fraction_slave), 3).tolist()}")
        print(f"{'':22s} drift_final        {np.round(np.asarray(summary.drift_final), 4).tolist()}")
        for i, case in enumerate(names):
            differs = np.flatnonzero(np.asarray(reference[i]).ravel() != np.asarray(traj.pc_active_master[i]).ravel())
            if differs.size and name != "cumulative":
                print(f"{'':22s} {case}: master PC first differs at step {differs[0]}")


if __name__ == "__main__":
    main()

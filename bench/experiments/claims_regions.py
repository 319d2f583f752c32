"""Is there a *region* of ch3-1dof-wall's nominal parameters where the chapter-3 claims hold (issue 20)?

    python3 bench/experiments/claims_regions.py [--points 4096] [--box-points 1024] [--box 1.25] [--out DIR]

1. The built-in map (`claims-ch3-1dof-wall`) with Fig. 3.5's PD only (feedforward = 1: without it the
   contacts never move earlier at 500 ms), `--points` points.
2. A box of +-`--box` (a factor, log-uniform; the stroke +-6 %) around the point of step 1 that holds the
   most calibrating claims.

For each, prints how many points hold (a) every calibrating claim, (b) the claims the issue's test names
(passive; the uncompensated contacts earlier at 100, 200, 500 ms; both compensators removing the drift;
the accumulator's peak above gain-K's), (c) all but the 200/500-ms contact and force trends (the thesis
states "contacts earlier" for 100 ms only, Fig. 3.7); the share of each claim in the box; and the
correlation of the contact-trend margins with the log parameters (opposite signs at 100 and 500 ms:
the claims pull the parameters apart). About 2 min on a 2-core CPU for the defaults.
"""
import argparse
import os
import tempfile
from pathlib import Path

os.environ.setdefault("JAX_ENABLE_X64", "1")  # float64, as `tdpa-jax claims` runs by default

import numpy as np
import pandas as pd

from tdpa_jax.core import claims
from tdpa_jax.engines import sensitivity
from tdpa_jax.io.config import parse_overrides
from tdpa_jax.kinds import resolve_study

parser = argparse.ArgumentParser()
parser.add_argument("--points", type=int, default=4096)
parser.add_argument("--box-points", type=int, default=1024)
parser.add_argument("--box", type=float, default=1.25)
parser.add_argument("--out", default=None)
args = parser.parse_args()
out = Path(args.out or tempfile.mkdtemp(prefix="claims-regions-"))
RTTS = (100, 200, 500)
CALIBRATING = [c.id for c in claims.claims_for([c.name for c in resolve_study("ch3-1dof-wall").cases])[1] if c.calibrate]
LOG_PARAMS = ["master.mass", "master.damping", "operator.stiffness", "operator.damping", "slave_pd.stiffness",
              "slave_pd.damping"]


def run_map(name, overrides):
    spec = sensitivity.load("claims-ch3-1dof-wall", overrides=parse_overrides(overrides))
    sensitivity.run(spec, out / name, figures=False, progress=lambda *_: None)
    return pd.read_csv(out / name / "points.csv")


def report(name, d):
    calibrating = CALIBRATING
    holds = d[calibrating] > 0
    test = ["passive"] + [f"{k}@{r}" for r in RTTS for k in ("contacts_earlier", "compensators_remove_drift")]
    peak_above_gain = (d[[f"accumulator_spikes@{r}" for r in RTTS]] > -np.log(3.0)).all(axis=1)  # margin: log(a / 3 g)
    trends = [f"{k}@{r}" for r in (200, 500) for k in ("contacts_earlier", "operator_pushes_harder")]
    print(f"\n== {name}: {len(d)} points")
    print(f"  every calibrating claim ({len(calibrating)}): {int(holds.all(axis=1).sum())}")
    print(f"  the issue's test claims: {int((holds[test].all(axis=1) & peak_above_gain).sum())}")
    print(f"  all but the 200/500-ms trends: {int(holds[[c for c in calibrating if c not in trends]].all(axis=1).sum())}")
    count = holds.sum(axis=1)
    best = d.loc[count.idxmax()]
    print(f"  most claims at one point: {count.max()} (point {int(best.point)}), failing there: "
          f"{[c for c in calibrating if best[c] <= 0]}")
    print("  share of points where each claim holds:", holds.mean().round(2).to_dict())
    for claim in ("contacts_earlier@100", "contacts_earlier@500"):
        corr = {p: round(float(np.corrcoef(np.log(d[p]), d[claim].clip(-5, 5))[0, 1]), 2) for p in LOG_PARAMS + ["operator.amplitude"]
                if d[p].std() > 0}
        print(f"  corr({claim} margin, log parameter): {corr}")
    return best


ff1 = ['params."slave_pd.feedforward"={dist="choice",values=[1.0]}']
best = report("map, feedforward 1", run_map("map", [f"scenarios={args.points}"] + ff1))
box = [f"scenarios={args.box_points}"] + ff1 + [
    f'params."{p}"={{dist="log_uniform",low={best[p] / args.box:.6g},high={best[p] * args.box:.6g}}}' for p in LOG_PARAMS]
a = best["operator.amplitude"]
box.append(f'params."operator.amplitude"={{dist="uniform",low={a * 0.94:.6g},high={a * 1.06:.6g}}}')
report(f"box x/{args.box}..x{args.box} around point {int(best.point)}", run_map("box", box))
print(f"\npoints.csv files under {out}")

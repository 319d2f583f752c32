"""What a default-study figure and its trajectories file cost (issue 22 item 4): one case figure drawn
with the fixed margins it has now against matplotlib's tight_layout, and trajectories.npz written
compressed against uncompressed, from a run's own trajectories.npz.

    tdpa-jax run ch3-1dof-wall --out /tmp/wall && python3 bench/experiments/figure_costs.py /tmp/wall
"""
import io
import sys
import time
from pathlib import Path

import numpy as np

from tdpa_jax.io import plots

with np.load(Path(sys.argv[1]) / "trajectories.npz") as data:
    traj = {k: data[k] for k in data.files}
one = {k: v[0] for k, v in traj.items()}
plots.encode(plots.euclidean_case_figure(one, "warm-up", rotary=True))  # imports, mathtext caches


def figure_seconds(tight_layout: bool, repeats=5):
    start = time.perf_counter()
    for _ in range(repeats):
        fig = plots.euclidean_case_figure(one, "x", rotary=True)
        if tight_layout:  # the figure as drawn before: tight_layout's measured margins replace the fixed ones
            fig.tight_layout()
        plots.encode(fig)
    return (time.perf_counter() - start) / repeats


print(f"case figure: fixed margins {figure_seconds(False):.3f} s, tight_layout {figure_seconds(True):.3f} s")
for name, save in (("compressed", np.savez_compressed), ("uncompressed", np.savez)):
    buf, start = io.BytesIO(), time.perf_counter()
    save(buf, **traj)
    print(f"trajectories.npz {name}: {time.perf_counter() - start:.2f} s, {len(buf.getvalue()) / 1e6:.1f} MB")

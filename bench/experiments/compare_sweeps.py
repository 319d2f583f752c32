"""How far two sweeps' results moved, scenario by scenario (issue 22 item 1, session 28: the 10^6 command with its
scans unrolled against as it is): per numeric column the fraction of scenarios whose value differs beyond 1e-6 and
1e-3 relative, and per verdict the count of scenarios where it differs. Both directories must hold the same sweep.

    python3 bench/experiments/compare_sweeps.py DIR_A DIR_B
"""
import sys

import numpy as np
import pandas as pd

a, b = (pd.read_parquet(f"{d}/results.parquet") for d in sys.argv[1:3])
assert a["scenario"].equals(b["scenario"]), "not the same scenarios"
for c in a.columns:
    if a[c].dtype == bool:
        print(f"verdict {c}: {int((a[c] != b[c]).sum())} scenarios differ")
    elif pd.api.types.is_numeric_dtype(a[c]):
        x, y = a[c].to_numpy(float), b[c].to_numpy(float)
        rel = np.abs(x - y) / (np.abs(x) + 1e-12)
        print(f"{c:28s} scenarios differing: >1e-6 {np.mean(rel > 1e-6):.4f}  >1e-3 {np.mean(rel > 1e-3):.4f}"
              f"  (largest difference {np.nanmax(np.abs(x - y)):.3g}, median value {np.median(x):.3g})")

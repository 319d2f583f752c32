"""How far two sweeps' results moved, scenario by scenario (issue 22 item 1, session 28: the 10^6 command with its
scans unrolled against as it is): per numeric column the fraction of scenarios whose value differs beyond 1e-6 and
1e-3 relative, and per verdict the count of scenarios where it differs. Both directories must hold the same sweep,
or the same study's run (its metrics.csv, one row a case: session 33).

    python3 bench/experiments/compare_sweeps.py DIR_A DIR_B
"""
import sys
from pathlib import Path

import numpy as np
import pandas as pd

def table(folder: str) -> pd.DataFrame:
    """A sweep's results.parquet, or a run's metrics.csv (one row a case, keyed by its name)."""
    sweep = Path(folder) / "results.parquet"
    return pd.read_parquet(sweep) if sweep.exists() else pd.read_csv(Path(folder) / "metrics.csv")


a, b = (table(d) for d in sys.argv[1:3])
key = "scenario" if "scenario" in a else "name"
assert a[key].equals(b[key]), "not the same scenarios"
for c in a.columns:
    if a[c].dtype == bool:
        print(f"verdict {c}: {int((a[c] != b[c]).sum())} scenarios differ")
    elif pd.api.types.is_numeric_dtype(a[c]):
        x, y = a[c].to_numpy(float), b[c].to_numpy(float)
        rel = np.abs(x - y) / (np.abs(x) + 1e-12)
        print(f"{c:28s} scenarios differing: >1e-6 {np.mean(rel > 1e-6):.4f}  >1e-3 {np.mean(rel > 1e-3):.4f}"
              f"  (largest difference {np.nanmax(np.abs(x - y)):.3g}, median value {np.median(x):.3g})")

"""Does the float32 PC allowance explain float32's PC statistics (issue 22, session 23)? ch5-sam-teleop in
float64 with ``verdicts.pc_allowance`` computed as for float32 (a quarter of 64 float32 ulp of the energy scale
instead of 2.5e-10 J), to set beside the float64 and float32 runs with precision_audit.py:

    XDG_CACHE_HOME=$(mktemp -d) python3 bench/experiments/pc_allowance_probe.py OUT_DIR

(a fresh cache folder: the trace cache is keyed by the package's files, which this patch does not change).
"""
import sys

import jax.numpy as jnp

from tdpa_jax.core import verdicts

float64_allowance = verdicts.pc_allowance
verdicts.pc_allowance = lambda scale, dtype: float64_allowance(scale, jnp.float32).astype(dtype)

from tdpa_jax import cli  # noqa: E402

sys.exit(cli.main(["run", "ch5-sam-teleop", "--precision", "float64", "--no-figures", "--out", sys.argv[1], "-q"]))

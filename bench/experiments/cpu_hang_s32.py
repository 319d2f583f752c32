"""Session 32: the CPU stall of `mc-6dof-hug` sweeps at chunks of 1024+ (bench/RESULTS.md, session 31),
reproduced without the CLI: one ChunkRunner chunk, and the same with the chunk's verdict program compiled
before the chunk is dispatched instead of while it runs.

    python3 bench/experiments/cpu_hang_s32.py MODE SCENARIOS [DURATION]
    MODE: sweep (as ChunkRunner.submit does) | verdicts-first (both programs compiled in this thread first)

Prints one JSON line when the chunk comes back; run it under `timeout` (a stall never returns).
"""
import json
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from tdpa_jax.engines import sampling, sweep  # noqa: E402

mode, n = sys.argv[1], int(sys.argv[2])
duration = float(sys.argv[3]) if len(sys.argv) > 3 else 1.0
spec = sampling.load_sweep("mc-6dof-hug", overrides={"scenarios": n, "chunk_size": n, "sim": {"duration": duration}})
runner = sweep.ChunkRunner(spec, precision="float64")
ids = np.arange(n)
t0 = time.perf_counter()
if mode == "sweep":
    pending = runner.submit(ids)
elif mode == "verdicts-first":
    params, values = runner._placed(ids)
    runner.compiled, _ = runner._compile(params)
    summary_shape = jax.eval_shape(runner._sharded_rollout(jax.tree_util.tree_map(lambda _: 0, params)), params)
    host = jax.sharding.SingleDeviceSharding(sampling.host_device())
    runner.verdicts_compiled = runner.verdicts.lower(jax.tree_util.tree_map(
        lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=host), summary_shape)).compile()
    pending = (ids, values, [runner.compiled(params)])
else:
    raise SystemExit(f"unknown mode {mode}")
t1 = time.perf_counter()
print(f"dispatched after {t1 - t0:.1f} s", file=sys.stderr, flush=True)
table = runner.collect(pending)
print(json.dumps({"mode": mode, "scenarios": n, "duration": duration, "dispatch_s": round(t1 - t0, 1),
                  "collect_s": round(time.perf_counter() - t1, 1), "rows": len(table["scenario"])}), flush=True)

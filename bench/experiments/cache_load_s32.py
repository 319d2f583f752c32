"""Session 32 (issue 22, item 1): where a warm sweep's "cache load" goes. The chunk program of a sweep is read
back through io.trace_cache (deserialize the lowered program, lower it again, compile: the persistent cache
answers); this times each part, and beside it the compiled executable serialized and loaded directly
(jax.experimental.serialize_executable), which would skip the lowering and XLA's cache lookup.

    python3 bench/experiments/cache_load_s32.py CACHE_DIR [SWEEP] [CHUNK]   # run twice: the first fills the cache

Prints one JSON line of seconds.
"""
import json
import pickle
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_compilation_cache_dir", sys.argv[1])
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)

import hashlib  # noqa: E402

import numpy as np  # noqa: E402

from tdpa_jax.engines import sampling, sweep  # noqa: E402
from tdpa_jax.io import trace_cache  # noqa: E402

name = sys.argv[2] if len(sys.argv) > 2 else "mc-1dof-stability"
chunk = int(sys.argv[3]) if len(sys.argv) > 3 else 4096
spec = sampling.load_sweep(name, overrides={"scenarios": chunk, "chunk_size": chunk})
runner = sweep.ChunkRunner(spec, precision="float32")
times = {}
t = time.perf_counter()
params, _ = runner._placed(np.arange(chunk))
times["place_s"] = time.perf_counter() - t

t = time.perf_counter()
rollout = runner._sharded_rollout(jax.tree_util.tree_map(lambda _: 0, params))
identity = trace_cache.program_identity(
    "engines.sweep.ChunkRunner", runner.program.loop.config, sweep=runner.sweep.model_dump(mode="json"),
    study=runner.study.model_dump(mode="json"), closes_over=runner.program.identity,
    devices=[d.device_kind for d in runner.devices])
times["identity_s"] = time.perf_counter() - t
with runner.rollout_precision():
    t = time.perf_counter()
    digest = trace_cache.package_digest()
    times["package_digest_s"] = time.perf_counter() - t
    t = time.perf_counter()
    key = trace_cache.key_text(identity, params)
    times["key_text_s"] = time.perf_counter() - t
    path = trace_cache.folder() / (hashlib.sha256(key.encode()).hexdigest() + ".jaxexport")
    t = time.perf_counter()
    entry = trace_cache._read(path, key)
    times["read_s"] = time.perf_counter() - t
    times["hit"] = entry is not None
    if entry is None:
        t = time.perf_counter()
        entry = trace_cache._export(rollout, params)
        trace_cache._write(path, key, *entry)
        times["export_s"] = time.perf_counter() - t
    exported, out_tree = entry
    t = time.perf_counter()
    lowered = jax.jit(exported.call).lower(*jax.tree_util.tree_leaves(params))
    times["lower_s"] = time.perf_counter() - t
    t = time.perf_counter()
    compiled = lowered.compile()
    times["compile_s"] = time.perf_counter() - t
    from jax.experimental import serialize_executable

    exe_path = path.with_suffix(".exe")
    if exe_path.exists():
        t = time.perf_counter()
        payload, in_tree, out_tree2 = pickle.loads(exe_path.read_bytes())
        loaded = serialize_executable.deserialize_and_load(payload, in_tree, out_tree2)
        times["executable_load_s"] = time.perf_counter() - t
        a = jax.block_until_ready(compiled(*jax.tree_util.tree_leaves(params)))
        b = jax.block_until_ready(loaded(*jax.tree_util.tree_leaves(params)))
        times["executable_same"] = all(np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True)
                                       for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)))
    else:
        t = time.perf_counter()
        exe_path.write_bytes(pickle.dumps(serialize_executable.serialize(compiled)))
        times["executable_save_s"] = time.perf_counter() - t
print(json.dumps({"sweep": name, "chunk": chunk, "device": jax.devices()[0].device_kind,
                  **{k: round(v, 3) if isinstance(v, float) else v for k, v in times.items()}}), flush=True)

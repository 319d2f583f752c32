"""Bit-for-bit regression of the 1-DoF loop across code versions (how the packed-ring channel was checked):
``dump`` writes every summary field and trajectory sample of ch3-1dof-wall (as built in, 20 s, deterministic
channel) and of a lossy variant (jitter 20 ms and Gilbert-Elliott loss forward, 0 ms delay plus loss backward,
RTT 0/100/500 ms, 5 s) to an .npz; ``compare`` lists the fields that differ and the first differing sample.

    PYTHONPATH=OLD_TREE python bench/channel_regression.py dump old.npz
    python bench/channel_regression.py dump new.npz
    python bench/channel_regression.py compare old.npz new.npz
"""
import sys

import numpy as np

if sys.argv[1] == "compare":
    a, b = np.load(sys.argv[2]), np.load(sys.argv[3])
    differ = [k for k in a if not np.array_equal(a[k], b[k], equal_nan=True)]
    print(f"{len(a)} fields, {len(differ)} differ")
    for k in differ:
        d = np.abs(a[k] - b[k])
        first = np.flatnonzero(d.reshape(d.shape[0], d.shape[1], -1).max(axis=(0, 2)) > 0)[0] if d.ndim > 1 else None
        print(f"  {k}: max |difference| {d.max():.3g}" + (f", first at trajectory sample {first}" if first is not None else ""))
    sys.exit(0)

import tomllib  # noqa: E402

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
from tdpa_jax.io import config
from tdpa_jax import kinds
from tdpa_jax.kinds import scenario
from tdpa_jax.loops import teleop  # noqa: E402

text = kinds.builtin_studies()["ch3-1dof-wall"].read_text()
lossy = tomllib.loads(text)
d = {"jitter_ms": 20.0, "loss": 0.1, "loss_model": "gilbert_elliott", "p_good_to_bad": 0.01, "p_bad_to_good": 0.2,
     "loss_bad": 0.8}
lossy["defaults"]["channel"] = {"forward": d, "backward": {**d, "delay_ms": 0.0}}
lossy["grid"]["rtt_ms"] = [0, 100, 500]
lossy["sim"].update(max_delay_ms=300, duration=5.0)
out = {}
for name, raw in (("lossy", lossy), ("plain", tomllib.loads(text))):
    study = config.parse_study(raw)
    params, in_axes = scenario.study_params(study)
    summary, trajectory = teleop.batched_rollout(scenario.loop_config(study, record_every=7), params, in_axes)
    for k, v in {**summary._asdict(), **{"tr_" + k: v for k, v in trajectory._asdict().items()}}.items():
        out[f"{name}.{k}"] = np.asarray(v)
np.savez(sys.argv[2], **out)
print(f"wrote {len(out)} fields to {sys.argv[2]}")

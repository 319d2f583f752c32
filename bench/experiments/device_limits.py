"""SE(3) device limits on ch3-6dof-hug (issue 20 item 4): the study's first 5 s in float64, recorded every
step, with the low limits of tests/test_device_teleop.py's ``every_step`` fixture (master 0.3 N / 0.05 N m
without and with the master filter, the slave device 0.4 N / 0.08 N m); per case the saturation fractions,
the largest applied force norms, the network audit from the applied port variables and the POs' margin.

    python3 bench/experiments/device_limits.py
"""
import copy
import os
import tomllib
from pathlib import Path

os.environ.setdefault("JAX_ENABLE_X64", "1")  # the CLI's default precision

import numpy as np

from tdpa_jax import kinds
from tdpa_jax.kinds import device_study

ROOT = Path(__file__).resolve().parents[2]
LIMITED = {"coupled-no-compensator": ("master", 0.3, 0.05), "coupled-se3-compensator-master-filter": ("master", 0.3, 0.05),
           "concatenated-se3-compensator": ("slave", 0.4, 0.08)}

raw = tomllib.loads((ROOT / "tdpa_jax" / "studies" / "ch3-6dof-hug.toml").read_text())
raw["sim"].update(duration=5.0, record_every=1)
for case in raw["cases"]:
    if case["name"] in LIMITED:
        device, force, torque = LIMITED[case["name"]]
        case[device] = {**raw["defaults"].get(device, {}), **case.get(device, {}), "force_limit": force, "torque_limit": torque}
study = kinds.parse_any_study(raw)
result, summary, rec = device_study.run_device_study(study, None, progress=lambda *_: None, return_arrays=True)
dt = study.sim.dt
power = -(rec.wrench_port * rec.v_port_master).sum(-1) - (rec.wrench_port_slave * rec.v_ref).sum(-1)
network = np.cumsum(dt * np.asarray(power), axis=1).min(axis=1)
print(f"{'case':40s} passive  clipped master / slave  max |F_m| / |F_s| [N]  network audit [J]  PO margin [J]")
for i, row in enumerate(result["cases"]):
    f_m = np.linalg.norm(np.asarray(rec.wrench_master[i])[:, 3:], axis=-1).max()
    f_s = np.linalg.norm(np.asarray(rec.wrench_slave[i])[:, 3:], axis=-1).max()
    print(f"{row['name']:40s} {str(row['passive']):7s}  {row['saturation_fraction_master']:6.1%} / "
          f"{row['saturation_fraction_slave']:6.1%}       {f_m:7.3f} / {f_s:7.3f}         {network[i]:10.2e}     "
          f"{row['min_passivity_margin']:10.2e}")

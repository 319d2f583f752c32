"""The slave PC's activity at RTT 500 ms without compensation under the human-like operator, 32 seeds on the
ch3-1dof-wall defaults (issue 20: does it reproduce "the PC acts at almost all time steps"?).

    python3 bench/experiments/human_pc.py
"""
import numpy as np, jax
jax.config.update("jax_enable_x64", True)
from tdpa_jax.kinds import registry, scenario
from tdpa_jax.loops import teleop
from tdpa_jax.io.config import parse_overrides
study = registry.resolve_study("ch3-1dof-wall", parse_overrides(["defaults.operator.human.enabled=true", 'grid.compensator=["none"]', "grid.rtt_ms=[500]"]))
case = study.cases[0]
cases = [case.model_copy(update={"seed": s, "name": f"s{s}"}) for s in range(32)]
study = study.model_copy(update={"cases": cases})
params, axes = scenario.study_params(study)
s, _ = teleop.batched_rollout(scenario.loop_config(study, record_every=0), params, axes)
f = np.asarray(s.pc_fraction_slave)
print("rtt500 none, human, 32 seeds: pc_fraction_slave min %.2f median %.2f max %.2f" % (f.min(), np.median(f), f.max()))

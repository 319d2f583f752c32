"""SE(3) runs at zero delay, where the slave reference integrates the master's own twists: drift, PC activity and
the smallest margin per case (issue 22, session 25; before ``drift.se3_drift`` took the poses' difference, a
float32 run drifted by its rounding and its PCs acted).

    python3 bench/experiments/zero_delay_se3.py [--study hug|ch5] [--duration S] [--precision float32|float64]

``hug``: ch3-6dof-hug's header with four zero-delay cases (coupled / concatenated PO, SE(3) compensator / none),
the study's 42 s unless ``--duration``; ``ch5``: ch5-sam-teleop's no-delay case (10 s). Each is run by the CLI
(``python3 -m tdpa_jax run ... --no-figures``) in a fresh process; run it from outside the checkout with an older
``tdpa_jax/`` first on PYTHONPATH for a before/after pair (session 25: a worktree of d62c70e).
"""
import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

STUDIES = Path(__file__).resolve().parents[2] / "tdpa_jax" / "studies"
CASES = {
    "hug": ("ch3-6dof-hug.toml", [("coupled-se3", ""), ("coupled-none", 'compensator = "none"\n'),
                                  ("concatenated-se3", 'pc = "concatenated"\n'),
                                  ("concatenated-none", 'pc = "concatenated"\ncompensator = "none"\n')]),
    "ch5": ("ch5-sam-teleop.toml", [("no-delay", 'compensator = "se3"\n')]),
}
METRICS = ("pos_drift_max", "rot_drift_max", "pc_fraction_master", "pc_fraction_slave", "energy_pc_master",
           "energy_pc_slave", "min_passivity_margin", "master_wrench_rate_rms")

parser = argparse.ArgumentParser()
parser.add_argument("--study", choices=sorted(CASES), default="hug")
parser.add_argument("--duration", type=float, default=None)
parser.add_argument("--precision", choices=["float32", "float64"], default="float32")
args = parser.parse_args()

file, cases = CASES[args.study]
header = (STUDIES / file).read_text().split("[[cases]]")[0]
if args.duration is not None:
    lines = header.splitlines()
    at = next(i for i, line in enumerate(lines) if line.startswith("duration ="))
    lines[at] = f"duration = {args.duration}"
    header = "\n".join(lines) + "\n"
with tempfile.TemporaryDirectory() as tmp:
    study = Path(tmp) / "zero-delay.toml"
    study.write_text(header + "".join(f'[[cases]]\nname = "{name}"\nrtt_ms = 0.0\n{extra}\n' for name, extra in cases))
    subprocess.run([sys.executable, "-m", "tdpa_jax", "run", str(study), "--precision", args.precision,
                    "--no-figures", "-q", "--out", str(Path(tmp) / "out")], check=True, cwd=tmp)
    rows = json.loads((Path(tmp) / "out" / "summary.json").read_text())["cases"]
for row in rows:
    print(row["name"], {k: float(f"{row[k]:.4g}") for k in METRICS if k in row})

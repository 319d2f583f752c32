"""How far a float32 run is from float64, case by case and metric by metric (issue 22, noticed in session 22):
on a GPU XLA computes float32 matrix-matrix products in TF32 at its default precision, so a float32 study
there may differ from float64 by more than float32 rounding. Compares the summary.json of runs of one study.

    python3 bench/experiments/precision_audit.py REFERENCE_SUMMARY OTHER_SUMMARY [OTHER_SUMMARY ...]

Prints, for each other run, the largest relative difference of every numeric case metric against the
reference (e.g. the float64 run), and the case where it occurs.
"""
import json
import sys


def numeric_metrics(case: dict) -> dict:
    return {k: float(v) for k, v in case.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}


def largest_differences(reference: dict, other: dict) -> dict:
    """metric -> (largest |other - reference| / max(|reference|, 1e-12), case name)."""
    worst = {}
    for ref_case, case in zip(reference["cases"], other["cases"]):
        ref, got = numeric_metrics(ref_case), numeric_metrics(case)
        for name in ref.keys() & got.keys():
            rel = abs(got[name] - ref[name]) / max(abs(ref[name]), 1e-12)
            if name not in worst or rel > worst[name][0]:
                worst[name] = (rel, ref_case.get("name", "?"))
    return dict(sorted(worst.items(), key=lambda item: -item[1][0]))


if __name__ == "__main__":
    reference = json.load(open(sys.argv[1]))
    for path in sys.argv[2:]:
        print(path)
        for name, (rel, case) in largest_differences(reference, json.load(open(path))).items():
            print(f"  {name:40s} {rel:9.2e}  ({case})")

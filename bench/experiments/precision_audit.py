"""How far a float32 run is from float64, case by case and metric by metric (issue 22, noticed in session 22):
on a GPU XLA computes float32 matrix-matrix products in TF32 at its default precision, so a float32 study
there may differ from float64 by more than float32 rounding. Compares the summary.json of runs of one study.

    python3 bench/experiments/precision_audit.py REFERENCE_SUMMARY OTHER_SUMMARY [OTHER_SUMMARY ...]

Prints, for each other run, the largest difference of every numeric case metric against the reference
(e.g. the float64 run), the case where it occurs and both values. A difference is relative to the metric's
scale in the study, the largest |reference value| over its cases: a metric that is 0 in one case (the
no-delay case's PC activity) would otherwise show a relative difference of 1e9 for a rounding-sized value.
"""
import json
import sys


def numeric_metrics(case: dict) -> dict:
    return {k: float(v) for k, v in case.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}


def largest_differences(reference: dict, other: dict) -> dict:
    """metric -> (largest |other - reference| / the metric's scale, case name, reference value, other value)."""
    pairs = [(numeric_metrics(r), numeric_metrics(o), r.get("name", "?")) for r, o in zip(reference["cases"], other["cases"])]
    scale = {}
    for ref, _, _ in pairs:
        for name, value in ref.items():
            scale[name] = max(scale.get(name, 0.0), abs(value))
    worst = {}
    for ref, got, case in pairs:
        for name in ref.keys() & got.keys():
            difference = abs(got[name] - ref[name]) / max(scale[name], 1e-12)
            if name not in worst or difference > worst[name][0]:
                worst[name] = (difference, case, ref[name], got[name])
    return dict(sorted(worst.items(), key=lambda item: -item[1][0]))


if __name__ == "__main__":
    reference = json.load(open(sys.argv[1]))
    for path in sys.argv[2:]:
        print(path)
        for name, (difference, case, ref, got) in largest_differences(reference, json.load(open(path))).items():
            print(f"  {name:34s} {difference:9.2e}  ({case}: {ref:.6g} -> {got:.6g})")

"""Aggregate a JAX profiler trace (``perfetto_trace.json.gz`` or ``*.trace.json.gz``): total time, call count
and mean per event name on each track, largest first; the table a profile-guided change starts from.

    python bench/profile_summary.py TRACE.json.gz [--top 30] [--match SUBSTRING] [--by-kind --steps N]

``--by-kind`` folds the kernels into kinds (a fusion's name without its numeric suffix, then the first of
KINDS it contains) and, with ``--steps``, prints kernels per simulated step: in a launch-bound scan the
kernel count per step, not any one kernel, is what sets the time.
"""
import argparse
import collections
import gzip
import json
import re

# the kinds a scan body's kernels fall into, most specific first
KINDS = ("dynamic_update_slice", "dynamic_slice", "memcpy", "scatter", "concatenate", "select", "reduce", "add",
         "maximum", "multiply", "broadcast", "convert")

parser = argparse.ArgumentParser()
parser.add_argument("trace")
parser.add_argument("--top", type=int, default=30)
parser.add_argument("--match", default="", help="only tracks whose name contains this (e.g. 'Stream')")
parser.add_argument("--by-kind", action="store_true", help="fold kernels into kinds (dynamic_update_slice, memcpy, ...)")
parser.add_argument("--steps", type=int, default=0, help="simulated steps in the trace, for kernels per step")
args = parser.parse_args()

with gzip.open(args.trace) as f:
    trace = json.load(f)
events = trace["traceEvents"] if isinstance(trace, dict) else trace
names = {}
for e in events:
    if e.get("ph") == "M" and e.get("name") in ("process_name", "thread_name"):
        names[(e["pid"], e.get("tid") if e["name"] == "thread_name" else None)] = e["args"]["name"]
totals = collections.defaultdict(lambda: [0.0, 0])
for e in events:
    if e.get("ph") != "X":
        continue
    track = f"{names.get((e['pid'], None), e['pid'])} / {names.get((e['pid'], e.get('tid')), e.get('tid'))}"
    if args.match not in track:
        continue
    t = totals[(track, e["name"])]
    t[0] += float(e.get("dur", 0.0))
    t[1] += 1
by_track = collections.defaultdict(float)
for (track, _), (dur, _) in totals.items():
    by_track[track] += dur
for track, dur in sorted(by_track.items(), key=lambda kv: -kv[1])[:8]:
    print(f"track {track}: {dur / 1e3:.2f} ms in all")
print(f"\n{'total [ms]':>11} {'calls':>7} {'mean [us]':>10}  track / name")
for (track, name), (dur, n) in sorted(totals.items(), key=lambda kv: -kv[1][0])[: args.top]:
    print(f"{dur / 1e3:11.3f} {n:7d} {dur / n:10.2f}  {track[-30:]} / {name[:90]}")

if args.by_kind:
    kinds = collections.defaultdict(lambda: [0.0, 0])
    for (track, name), (dur, n) in totals.items():
        stem = re.sub(r"_\d+$", "", name)
        kind = next((k for k in KINDS if k in stem.lower()), stem)
        kinds[kind][0] += dur
        kinds[kind][1] += n
    all_calls = sum(n for _, n in kinds.values())
    per_step = f" ({all_calls / args.steps:.1f} a step)" if args.steps else ""
    print(f"\nby kind: {sum(d for d, _ in kinds.values()) / 1e3:.2f} ms, {all_calls} kernels{per_step}")
    print(f"{'total [ms]':>11} {'calls':>7} {'a step':>7}  kind")
    for kind, (dur, n) in sorted(kinds.items(), key=lambda kv: -kv[1][0])[: args.top]:
        step_calls = f"{n / args.steps:7.1f}" if args.steps else f"{'':>7}"
        print(f"{dur / 1e3:11.3f} {n:7d} {step_calls}  {kind}")

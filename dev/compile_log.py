"""Where the test suite's compile time goes (session 34): summarise the log the tests write when
``TDPA_JAX_TEST_COMPILE_LOG=FILE`` is set (tests/conftest.py: every in-process XLA compilation, persistent-cache
hit and miss, with the worker's pid). Pair it with pytest's ``--durations=0`` for the tests' own times:

    TDPA_JAX_TEST_COMPILE_LOG=/tmp/compiles.txt python3 -m pytest -q -n 2 --dist loadfile --durations=0
    python3 dev/compile_log.py /tmp/compiles.txt
"""
import collections
import re
import sys

compiles, hits = [], []
miss_key, compile_s = {}, {}  # pid -> the key it last missed; key -> its compile seconds
for line in open(sys.argv[1], errors="replace"):
    parts = line.split(" ", 3)
    if len(parts) < 4:
        continue
    pid, message = parts[1], parts[3]
    if m := re.search(r"CACHE MISS for '[^']+' with key '([^']+)'", message):
        miss_key[pid] = m.group(1)
    elif m := re.search(r"cache hit for '([^']+)' with key '([^']+)'", message):
        hits.append((m.group(1), m.group(2)))
    elif m := re.search(r"Finished XLA compilation of (.*) in ([0-9.]+) sec", message):
        compiles.append((m.group(1), float(m.group(2))))
        if pid in miss_key:
            compile_s[miss_key.pop(pid)] = float(m.group(2))
small = [s for _, s in compiles if s < 1.0]
print(f"{len(compiles)} compilations, {sum(s for _, s in compiles):.0f} s; {len(small)} under a second "
      f"(eager operations), {sum(small):.0f} s")
print(f"{len(hits)} persistent-cache hits, saving {sum(compile_s.get(k, 0.0) for _, k in hits):.0f} s of compiles")
largest = collections.Counter()
for name, s in compiles:
    largest[name] += s
print("compile seconds by program name:", [(n, round(s)) for n, s in largest.most_common(10)])

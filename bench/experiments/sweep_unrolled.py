"""``tdpa-jax sweep ...`` with every ``lax.scan`` unrolled N steps while the chunk program is traced (issue 22
item 1, session 28): since session 27's in-place ring write an unrolled 1-DoF loop no longer copies its rings
every iteration, so this measures what unrolling would buy the 10^6-scenario command itself, before anyone adds
an option for it. N = 0 is the command as it is (N = 1 was, before session 30). Give each N its own compilation cache (``XDG_CACHE_HOME``):
the trace cache does not know N and would hand back the other program.

    XDG_CACHE_HOME=$(mktemp -d) python3 bench/experiments/sweep_unrolled.py N sweep mc-1dof-stability --out DIR \\
        --precision float32 --no-progress --set scenarios=1000000 --set chunk_size=131072 --set sim.duration=10
"""
import os
import sys

unroll = int(sys.argv[1])
os.environ.setdefault("JAX_ENABLE_X64", "1")  # as the CLI sets it for a sweep, before jax is imported
import jax  # noqa: E402

# the library's scans call jax.lax.scan by attribute, so this reaches every one (bench_1dof.py's way), over their
# own unroll (since session 30 the rollout's is loops.teleop.UNROLL_OFF_CPU off the CPU); N = 0: the library's
if unroll > 0:
    plain_scan = jax.lax.scan
    jax.lax.scan = lambda *a, **k: plain_scan(*a, **{**k, "unroll": unroll})

from tdpa_jax.cli import main  # noqa: E402

if __name__ == "__main__":  # a spawned figure worker re-imports this file
    sys.exit(main(sys.argv[2:]))

"""Two parts of a SAM study's first compile (issue 22 item 4, session 18), on the CPU:

    python3 bench/experiments/sam_compile_parts.py trace [STUDY]   # default ch5-sam-teleop
    python3 bench/experiments/sam_compile_parts.py init

``trace``: traces the study's compiled program (``jax.jit(fn).trace``, nothing compiled) and lists every vmap
batching pass over a jaxpr that took > 50 ms (``batching.batch_jaxpr`` wrapped: how many of its inputs were
batched, and the seconds). Before ``scanning.batched_from_start`` the SAM step's inner scan was batched four
times; run it from an older checkout with ``PYTHONPATH=<tree>`` for the pair.
``init``: the MuJoCo plant's initial state alone (the whole ``PhysicsState``, as the rollout carries it
into its scan: returning only the suspension force would let XLA drop the unused stages) on the
cable-suspended model with the wall, compiled with ``mjx.forward`` and with ``physics.INIT_STAGES`` under
the CLI's CPU flags for MJX programs, and whether both give the same suspension force.
"""
import os
import sys
import time

os.environ.setdefault("JAX_ENABLE_X64", "1")
part = sys.argv[1] if len(sys.argv) > 1 else "trace"


def trace(study_name):
    """(Works from older checkouts too: the study's runner sets its own flags.)"""
    from tdpa_jax import cli, kinds

    study = kinds.resolve_study(study_name)
    run = cli.study_runner(study)  # before jax is imported
    import jax
    from jax._src.interpreters import batching
    from jax._src.lax.control_flow import loops

    from tdpa_jax.io import trace_cache

    passes = []
    original = batching.batch_jaxpr

    def counted(closed_jaxpr, axis_data, in_batched, instantiate):
        t0 = time.perf_counter()
        out = original(closed_jaxpr, axis_data, in_batched, instantiate)
        passes.append((sum(in_batched), len(in_batched), time.perf_counter() - t0))
        return out

    batching.batch_jaxpr = loops.batching.batch_jaxpr = counted

    def trace_only(fn, params, key):
        t0 = time.perf_counter()
        jax.jit(fn).trace(params)
        print(f"{study_name}: traced in {time.perf_counter() - t0:.2f} s")
        for batched, inputs, seconds in passes:
            if seconds > 0.05:
                print(f"  batching pass: {batched:4d} of {inputs:4d} inputs batched, {seconds:.2f} s")
        sys.exit(0)

    trace_cache.compile_program = trace_only  # the study's runner hands its program here
    run(study, None, figures=False, progress=lambda *_: None)


def init():
    from tdpa_jax.cli import cpu_mjx_xla_flags  # imports no jax

    os.environ["XLA_FLAGS"] = cpu_mjx_xla_flags(os.environ.get("XLA_FLAGS", ""))
    import jax
    import jax.numpy as jnp
    from mujoco import mjx

    from tdpa_jax.slaves.sam import physics, plant

    q0 = plant.load_model().key_qpos[0]
    model = physics.build_model(plant.DEFAULT_MODEL, physics.PlantOptions(wall=True, suspension="cables"), q0, 0.001)
    mx = mjx.put_model(model)

    def full(q, qd):  # the initial state before session 18
        d = mjx.forward(mx, mjx.make_data(mx).replace(qpos=q, qvel=qd))
        return physics.PhysicsState(d, d.qfrc_passive + mx.dof_damping * qd)

    def staged(q, qd):
        return physics.init_state(mx, q, qd)

    q, qd = jnp.asarray(q0), jnp.full(model.nv, 0.1)
    out = {}
    for name, fn in (("mjx.forward", full), ("INIT_STAGES", staged)):
        t0 = time.perf_counter()
        lowered = jax.jit(fn).lower(q, qd)
        t1 = time.perf_counter()
        compiled = lowered.compile()
        t2 = time.perf_counter()
        out[name] = compiled(q, qd)
        print(f"{name:12s} trace + lower {t1 - t0:5.2f} s, compile {t2 - t1:5.2f} s")
    same = bool(jnp.all(out["mjx.forward"].suspension_force == out["INIT_STAGES"].suspension_force))
    print("same suspension force:", same)


trace(sys.argv[2] if len(sys.argv) > 2 else "ch5-sam-teleop") if part == "trace" else init()

"""Compile time of the JaxMARL adapter's jitted, vmapped step: MJX model closed over
(``jax.jit(jax.vmap(env.step))``, what JaxMARL's interface allows) vs passed as a
jit argument (``jax.jit(jax.vmap(env.step_sim, in_axes=(None, 0, 0, 0)))``).

Each (preset, mode) runs in a fresh process with JAX's compilation cache off, in
the order given by ``--rounds`` alternations, and reports the seconds to trace +
lower and to compile the step and the reset, the lowered module's size and the
run time of a step after compiling::

    python benchmarks/jaxmarl_compile.py coverage-4ag picking-4ag --num-envs 4 \\
        --rounds 2 --out benchmarks/results/jaxmarl-compile.json

Needs the ``jaxmarl`` extra.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

MODES = ("closure", "argument")


def measure(preset: str, mode: str, num_envs: int, steps: int) -> dict:
    """One measurement in this process (call it in a fresh one)."""
    import jax
    import jax.numpy as jnp

    from mjmarl.integrations.jaxmarl import JaxMarlEnv

    env = JaxMarlEnv(preset)
    keys = jax.random.split(jax.random.PRNGKey(0), num_envs)
    if mode == "closure":
        reset = jax.jit(jax.vmap(env.reset))
        step = jax.jit(jax.vmap(env.step))
        reset_args, pre = (keys,), ()
    else:
        reset = jax.jit(jax.vmap(env.reset_sim, in_axes=(None, 0)))
        step = jax.jit(jax.vmap(env.step_sim, in_axes=(None, 0, 0, 0)))
        reset_args, pre = (env.sim, keys), (env.sim,)
    out = {"preset": preset, "mode": mode, "num_envs": num_envs}
    t0 = time.perf_counter()
    lowered = reset.lower(*reset_args)
    t1 = time.perf_counter()
    reset_c = lowered.compile()
    t2 = time.perf_counter()
    out.update(reset_lower_s=t1 - t0, reset_compile_s=t2 - t1)
    obs, state = reset_c(*reset_args)
    space = env.action_space(env.agents[0])
    acts = {a: jnp.zeros((num_envs, *space.shape), space.dtype) for a in env.agents}
    t0 = time.perf_counter()
    lowered = step.lower(*pre, keys, state, acts)
    t1 = time.perf_counter()
    step_c = lowered.compile()
    t2 = time.perf_counter()
    out.update(
        step_lower_s=t1 - t0,
        step_compile_s=t2 - t1,
        step_module_chars=len(lowered.as_text()),
    )
    jax.block_until_ready(step_c(*pre, keys, state, acts))
    t0 = time.perf_counter()
    for _ in range(steps):
        obs, state, *_ = step_c(*pre, keys, state, acts)
    jax.block_until_ready(state)
    out["step_run_ms"] = 1e3 * (time.perf_counter() - t0) / steps
    return out


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("presets", nargs="*", default=["coverage-4ag"])
    p.add_argument("--num-envs", type=int, default=4)
    p.add_argument("--rounds", type=int, default=1)
    p.add_argument("--steps", type=int, default=20, help="steps timed after compiling")
    p.add_argument("--out", default=None, help="JSON file to write")
    p.add_argument("--one", nargs=2, metavar=("PRESET", "MODE"), help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.one:
        print(json.dumps(measure(args.one[0], args.one[1], args.num_envs, args.steps)))
        return
    env = {**os.environ, "JAX_ENABLE_COMPILATION_CACHE": "false"}
    rows = []
    for r in range(args.rounds):
        for preset in args.presets:
            for mode in MODES if r % 2 == 0 else MODES[::-1]:
                cmd = [sys.executable, __file__, "--one", preset, mode]
                cmd += ["--num-envs", str(args.num_envs), "--steps", str(args.steps)]
                res = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
                row = {"round": r, **json.loads(res.stdout.strip().splitlines()[-1])}
                rows.append(row)
                print(json.dumps(row), flush=True)
    if args.out:
        import jax

        doc = {
            "command": "python benchmarks/jaxmarl_compile.py " + " ".join(argv or sys.argv[1:]),
            "jax": jax.__version__,
            "xla_flags": os.environ.get("XLA_FLAGS", ""),
            "cpus": os.cpu_count(),
            "device": str(jax.devices()[0].device_kind),
            "rows": rows,
        }
        with open(args.out, "w") as f:
            json.dump(doc, f, indent=1)


if __name__ == "__main__":
    main()

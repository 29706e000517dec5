"""Run-to-run determinism of the device backends: the same seed, the same random
policy, twice in one process, then the two trajectories compared.

    python benchmarks/gpu_determinism.py --out det.json --num-envs 4096 --steps 200 \\
        --cases picking-4ag:warp picking-4ag:warp:nondet picking-4ag:mjx \\
                coverage-16ag-hazards:warp

A case is ``PRESET:BACKEND`` (``:nondet``: ``warp_deterministic=false``).  Each
row records whether every final qpos and every per-step reward and done flag of
the two runs were bit-identical, the largest qpos difference, and how many envs
differ; also the run's env-steps/s (second run, compile excluded), so the cost of
Warp's determinism option is measured beside its effect.
"""

from __future__ import annotations

import argparse
import json
import sys
import time


def run_case(preset: str, backend: str, nondet: bool, num_envs: int, steps: int) -> dict:
    import jax
    import numpy as np

    from mjmarl.engine import make_batch
    from mjmarl.tools.bench import jax_random_policy

    overrides = {"warp_deterministic": False} if nondet else {}
    env = make_batch(preset, num_envs, backend=backend, **overrides)
    policy = jax_random_policy(env)

    def once():
        state, obs = env.reset(jax.random.PRNGKey(7))
        t0 = time.perf_counter()
        state, obs, traj = env.rollout(state, obs, policy, steps, jax.random.PRNGKey(8))
        jax.block_until_ready(state)
        dt = time.perf_counter() - t0
        return env.qpos(state), np.asarray(traj["reward"]), np.asarray(traj["done"]), dt

    q1, r1, d1, _ = once()
    q2, r2, d2, dt = once()
    diff = np.abs(q1 - q2).max(axis=-1)
    return {
        "preset": preset,
        "backend": backend,
        "warp_deterministic": not nondet if backend == "warp" else None,
        "num_envs": num_envs,
        "steps": steps,
        "identical": bool((q1 == q2).all() and (r1 == r2).all() and (d1 == d2).all()),
        "rewards_identical": bool((r1 == r2).all()),
        "dones_identical": bool((d1 == d2).all()),
        "max_qpos_diff": float(diff.max()),
        "envs_differing": int((diff > 0).sum()),
        "env_steps_per_s": num_envs * steps / dt,
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--cases", nargs="+", required=True, help="PRESET:BACKEND[:nondet]")
    p.add_argument("--num-envs", type=int, default=4096)
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)

    from mjmarl.tools.bench import run_meta
    from mjmarl.util.atomic import write_json

    doc = {"meta": run_meta(), "rows": [], "errors": []}
    for case in args.cases:
        preset, backend, *rest = case.split(":")
        try:
            row = run_case(preset, backend, rest == ["nondet"], args.num_envs, args.steps)
        except Exception as e:
            doc["errors"].append(f"{case}: {type(e).__name__}: {str(e)[:400]}")
            print("#", doc["errors"][-1], flush=True)
            continue
        doc["rows"].append(row)
        print(json.dumps(row), flush=True)
        write_json(args.out, doc)
    write_json(args.out, doc)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""What a lidar costs per step on the CPU: picking-4ag with and without one, measured in turns.

Three variants of picking-4ag, each as PettingZoo (B = 1) and batched (``--num-envs``):
``state`` (the preset), ``state+lidar`` (the same observation plus ``--rays`` lidar rays
with hit classes, ``obs="state+sensors"``: the lidar's cost alone) and ``sensors``
(``picking-4ag-lidar``: own state and lidar, no item/teammate slots).  The variants of
one path take turns (``mjmarl bench``'s ``timed_turns``), so a machine whose speed
drifts slows them alike::

    python benchmarks/lidar.py --out benchmarks/results/lidar-cpu.json
"""

from __future__ import annotations

import argparse
import time

import mjmarl
from mjmarl.tools.bench import (
    batched_stepper,
    finish_doc,
    pettingzoo_stepper,
    run_meta,
    timed_turns,
)


def variants(rays: int) -> dict[str, tuple[str, dict]]:
    lidar = dict(lidar_rays=rays, lidar_classes=True, obs="state+sensors")
    return {
        "state": ("picking-4ag", {}),
        "state+lidar": ("picking-4ag", lidar),
        "sensors": ("picking-4ag-lidar", {}),
    }


def pz_step(preset: str, overrides: dict):
    env = mjmarl.parallel_env(preset, **overrides)
    env.core.warmup()
    env.reset(seed=0)
    step = pettingzoo_stepper(env)
    for _ in range(10):
        step()
    return step


def batch_step(preset: str, overrides: dict, num_envs: int):
    step = batched_stepper(mjmarl.make_batch(preset, num_envs, **overrides).warmup())
    for _ in range(3):
        step()
    return step


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rays", type=int, default=16, help="lidar rays of the state+lidar variant")
    p.add_argument("--num-envs", type=int, default=64, help="B of the batched path")
    p.add_argument("--seconds", type=float, default=6.0, help="measured seconds per variant")
    p.add_argument("--out", default=None, help="write the results as JSON here")
    args = p.parse_args()
    t0 = time.perf_counter()
    rows = []
    for path in ("pettingzoo", "batched"):
        steps = {}
        for name, (preset, over) in variants(args.rays).items():
            if path == "pettingzoo":
                steps[name] = pz_step(preset, over)
            else:
                steps[name] = batch_step(preset, over, args.num_envs)
        rate = timed_turns(steps, 50, args.seconds)
        base = rate["state"]
        for name, r in rate.items():
            b = 1 if path == "pettingzoo" else args.num_envs
            rows.append(
                dict(path=path, num_envs=b, variant=name, agent_steps_per_s=r, vs_state=r / base)
            )
            print(f"{path:10s} B={b:<4d} {name:12s} {r:10.0f} agent-steps/s  x{r / base:.3f}")
    doc = {"meta": run_meta(rays=args.rays), "rows": rows, "skipped": []}
    return finish_doc(doc, args.out, t0) if args.out else 0


if __name__ == "__main__":
    raise SystemExit(main())

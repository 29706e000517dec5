"""Where a camera step's time goes on the CPU: picking-4ag-camera's ``BatchEnv.step``
(physics, task logic and the images), the same backend step without rendering, and
the render of the images alone (:class:`mjmarl.sensors.camera.CpuCameraRenderer`),
at B = 1 and 16 (64x64) and B = 1 (128x128); best of two rounds::

    python benchmarks/camera_cpu.py --out benchmarks/results/camera-cpu-split.json
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

import mjmarl
from mjmarl.engine import seed_key
from mjmarl.tools.bench import run_meta


def split(num_envs: int, size: int, steps: int) -> dict:
    env = mjmarl.make_batch(
        "picking-4ag-camera", num_envs, camera_width=size, camera_height=size
    ).warmup()
    rng = np.random.default_rng(0)
    acts = [rng.uniform(-1, 1, env.action_shape).astype(np.float32) for _ in range(8)]
    holder = {"s": env.reset(seed_key(0))[0]}

    def full(i):
        holder["s"] = env.step(holder["s"], acts[i % 8])[0]

    def bare(i):
        holder["s"] = env.backend.step(holder["s"], acts[i % 8])[0]

    def images(i):
        env.backend.images(holder["s"].phys)

    fns = {"step_with_images": full, "step_without_images": bare, "images_only": images}
    best = dict.fromkeys(fns, float("inf"))
    for _ in range(3):
        full(0)
    for _ in range(2):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            for i in range(steps):
                fn(i)
            best[name] = min(best[name], (time.perf_counter() - t0) / steps)
    row = {"preset": "picking-4ag-camera", "num_envs": num_envs, "size": f"{size}x{size}"}
    row.update({f"{k}_ms": round(1e3 * v, 2) for k, v in best.items()})
    row["render_share"] = round(best["images_only"] / best["step_with_images"], 3)
    row["frames_per_s_render_only"] = round(num_envs * env.n_agents / best["images_only"])
    return row


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default=None, help="write the rows as JSON here")
    args = p.parse_args()
    rows = []
    for num_envs, size, steps in ((1, 64, 30), (16, 64, 6), (1, 128, 30)):
        rows.append(split(num_envs, size, steps))
        print(json.dumps(rows[-1]), flush=True)
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"meta": run_meta(), "rows": rows}, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

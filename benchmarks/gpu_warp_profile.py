"""Where MuJoCo Warp's step time goes on a preset's scene: MuJoCo Warp's own event
trace (CUDA events around each of its functions: collision, constraint, solver,
...) over control steps of :func:`mjmarl.tools.bench.native_warp`'s loop (same
buffers, first state and controls as ``gpu.py --native``).

    python benchmarks/gpu_warp_profile.py --out prof.json --plan picking-4ag:16384 \\
        coverage-64ag:4096 --steps 20

Per item: the milliseconds per physics step of every traced function (nested names
joined by ``/``) and their share of ``step``.  Needs a CUDA GPU (Warp records no
events on the CPU: the trace is empty there).
"""

from __future__ import annotations

import argparse
import sys


def flatten(trace: dict, prefix: str = "") -> dict[str, float]:
    """``{path: total ms}`` of a ``warp_util.EventTracer`` trace tree."""
    out: dict[str, float] = {}
    for name, (events, sub) in trace.items():
        path = f"{prefix}{name}"
        out[path] = out.get(path, 0.0) + float(sum(events))
        for k, v in flatten(sub, path + "/").items():
            out[k] = out.get(k, 0.0) + v
    return out


def profile(preset: str, num_envs: int, steps: int) -> dict:
    import warp as wp
    from mujoco_warp._src import warp_util

    from mjmarl.engine import make_batch
    from mjmarl.tools.bench import native_warp

    env = make_batch(preset, num_envs, backend="warp")
    run = native_warp(env, 1)
    total: dict[str, float] = {}
    with wp.ScopedDevice(run.device):
        for _ in range(steps):
            with warp_util.EventTracer(enabled=True) as tracer:
                run()
                wp.synchronize()
                for k, v in flatten(tracer.trace()).items():
                    total[k] = total.get(k, 0.0) + v
    n_phys = steps * env.task.substeps
    per_step = {k: v / n_phys for k, v in sorted(total.items(), key=lambda kv: -kv[1])}
    step_ms = per_step.get("step") or max(per_step.values(), default=0.0)
    return {
        "preset": preset,
        "num_envs": num_envs,
        "physics_steps": n_phys,
        "ms_per_physics_step": per_step,
        "share_of_step": {k: v / step_ms for k, v in per_step.items()} if step_ms else {},
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--plan", nargs="+", required=True, help="PRESET:B items")
    p.add_argument("--steps", type=int, default=20, help="control steps traced per item")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)

    import warp

    from mjmarl.tools.bench import run_meta
    from mjmarl.util.atomic import write_json

    warp.config.quiet = True
    doc = {"meta": run_meta(), "rows": [], "errors": []}
    for item in args.plan:
        preset, _, b = item.partition(":")
        try:
            row = profile(preset, int(b), args.steps)
        except Exception as e:
            doc["errors"].append(f"{item}: {type(e).__name__}: {str(e)[:400]}")
            print("#", doc["errors"][-1], flush=True)
            continue
        doc["rows"].append(row)
        print(f"{preset} B={b}:")
        for k, ms in list(row["ms_per_physics_step"].items())[:25]:
            share = row["share_of_step"].get(k, 0.0)
            print(f"  {k:<60} {ms:8.3f} ms  {100 * share:5.1f} %", flush=True)
        write_json(args.out, doc)
    write_json(args.out, doc)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Camera frames/s and lidar agent-steps/s on the warp backend, with peak memory.

    XLA_PYTHON_CLIENT_PREALLOCATE=false python benchmarks/camera_gpu.py \
        --out benchmarks/results/camera-gpu.json --num-envs 1024,4096,16384 \
        --sizes 64,128 --budget-s 540

Rows (picking-4ag by default: 4 agents), for each B of ``--num-envs``:

- ``camera SxS``: ``--camera`` (default ``rgb``) images of S x S pixels for each
  size of ``--sizes``, one camera per agent, rendered by MuJoCo Warp inside the
  jitted step; ``camera_frames_per_s`` = B x N x steps/s;
- ``camera SxS-nofinal``: the same env with ``final_images=False`` (no second render
  of the batch for ``info["final_obs"]``: what a MAPPO run asks for);
- ``state``: the preset as it is, the baseline step;
- ``lidar``: the same with ``--lidar-rays`` rays and hit classes beside the state
  (``obs="state+sensors"``, as ``benchmarks/lidar.py``'s ``state+lidar``).

``vs_state`` (camera and lidar rows) = rate / the state row's rate at the same B;
``step_cost`` = state / rate - 1, what the sensor adds to the step (the issue's
target for the lidar: <= 0.25).  They run in the order of ``--variants``
(default: the smallest camera and its -nofinal, state, lidar, the other cameras),
each over every
B, so that a run cut by ``--budget-s`` keeps the most wanted rows.

Every row is the fused step with the task logic and auto-reset (``BatchEnv.pure_step``
in a jitted ``lax.scan`` of ``--steps`` steps that keeps only the last
observation: :func:`mjmarl.tools.bench.timed_steps`), uniformly random actions
drawn on the device.  Each row runs in a process of its own (its peak memory is
its own; an out-of-memory crash ends that row only), or all in this one with
``--in-process`` (faster: no imports and Warp start per row; the peak is then the
process's so far).  ``peak_gpu_mem_mb`` is JAX's peak (XLA buffers);
``device_used_mb`` the card's memory in use at the end of the row (XLA's pool and
Warp's own buffers: the render context and its BVH, which JAX does not see; run
with ``XLA_PYTHON_CLIENT_PREALLOCATE=false`` so that the pool is what XLA grew
to).  Results are written after each row; rows that would start after
``--budget-s`` are skipped and listed.  On a CPU (Warp runs there, slowly) a
smoke run (~5 min on 2 cores)::

    python benchmarks/camera_gpu.py --out /tmp/cam.json --num-envs 2 --sizes 8 \
        --steps 2 --min-seconds 0.1

``--table FILE.json`` prints a result as a Markdown table.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

from gpu import device_used  # benchmarks/gpu.py, beside this script


def variants(args) -> dict[str, dict]:
    """``{name: config overrides}`` of every variant a row can be."""
    out = {"state": {}, "lidar": lidar_overrides(args.lidar_rays)}
    for size in args.sizes:
        cam = dict(camera=args.camera, camera_width=size, camera_height=size)
        out[f"camera{size}"] = out[f"camera{size}-nofinal"] = cam
    return out


def default_order(sizes: list[int]) -> list[str]:
    """The smallest camera (with and without final images), state, lidar, then the
    other cameras."""
    cams = [[f"camera{s}", f"camera{s}-nofinal"] for s in sorted(sizes)]
    return cams[0] + ["state", "lidar"] + [c for pair in cams[1:] for c in pair]


def annotate(rows: list[dict]) -> None:
    """``vs_state`` and ``step_cost`` of each row that has a state row at its B."""
    state = {r["num_envs"]: r["agent_steps_per_s"] for r in rows if r["variant"] == "state"}
    for r in rows:
        base = state.get(r["num_envs"])
        if r["variant"] != "state" and base:
            r["vs_state"] = r["agent_steps_per_s"] / base
            r["step_cost"] = base / r["agent_steps_per_s"] - 1


def lidar_overrides(rays: int) -> dict:
    """The lidar of ``benchmarks/lidar.py``'s ``state+lidar`` variant."""
    return dict(lidar_rays=rays, lidar_classes=True, obs="state+sensors")


def measure(spec: dict) -> dict:
    """One row: ``spec`` = preset, B, overrides, steps, min_seconds, variant."""
    import jax
    import warp

    from mjmarl.engine import make_batch
    from mjmarl.engine.multidevice import device_kind
    from mjmarl.tools import bench

    warp.config.quiet = True  # no line per kernel module loaded
    overrides = {**spec["base"], **spec["overrides"]}
    final = spec.get("final_images", True)
    env = make_batch(
        spec["preset"], spec["num_envs"], backend="warp", final_images=final, **overrides
    )
    policy = bench.jax_random_policy(env)
    rate, compile_s, compiles = bench.timed_steps(env, policy, spec["steps"], spec["min_seconds"])
    b, n = env.num_envs, env.n_agents
    agent_rate = rate * spec["steps"] * b * n
    row = dict(
        preset=spec["preset"],
        variant=spec["variant"],
        num_envs=b,
        n_agents=n,
        env_steps_per_s=agent_rate / n,
        agent_steps_per_s=agent_rate,
        compile_s=compile_s,
        compiles=compiles,
        final_images=final,
        peak_gpu_mem_mb=bench.peak_mb(),
        device=f"{jax.devices()[0].platform}:{device_kind(jax.devices()[0])}",
        overrides=overrides,
    )
    camera = env.task.camera
    if camera is not None:
        row.update(
            camera_frames_per_s=agent_rate,
            camera=camera.mode,
            width=camera.width,
            height=camera.height,
        )
    return {**row, **device_used()}


def table(path: str) -> str:
    """Markdown table of a result file."""
    doc = json.loads(open(path).read())
    lines = [
        "| scene | variant | B | agent-steps/s | frames/s | vs state | first compile s "
        "| peak JAX MiB | device used MiB | card |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |",
    ]

    def num(r, k, fmt):
        v = r.get(k)
        return "-" if v is None else format(v, fmt)

    for r in doc["rows"]:
        lines.append(
            f"| {r['preset']} | {r['variant']} | {r['num_envs']:,} "
            f"| {r['agent_steps_per_s']:,.0f} | {num(r, 'camera_frames_per_s', ',.0f')} "
            f"| {num(r, 'vs_state', '.2f')} | {num(r, 'compile_s', '.1f')} "
            f"| {num(r, 'peak_gpu_mem_mb', ',.0f')} | {num(r, 'device_used_mb', ',.0f')} "
            f"| {r.get('device', '-')} |"
        )
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", help="JSON file to write")
    p.add_argument("--table", metavar="JSON", help="print this result as Markdown")
    p.add_argument("--preset", default="picking-4ag")
    p.add_argument("--agents", type=int, default=None, help="n_agents (default: the preset's)")
    p.add_argument("--num-envs", default="1024,4096,16384", help="B values, comma separated")
    p.add_argument("--sizes", default="64,128", help="square image sizes, comma separated")
    p.add_argument("--camera", default="rgb", choices=("rgb", "depth", "rgb+depth"))
    p.add_argument("--lidar-rays", type=int, default=16)
    p.add_argument(
        "--variants", default=None, help="comma separated, in order (default: see the docs)"
    )
    p.add_argument("--steps", type=int, default=20, help="control steps per jitted call")
    p.add_argument("--min-seconds", type=float, default=2.0, help="timing window per row")
    p.add_argument("--budget-s", type=float, default=540.0, help="start no row after this")
    p.add_argument("--row-timeout-s", type=float, default=300.0, help="kill a row after this")
    p.add_argument("--in-process", action="store_true", help="every row in this process")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--row", help=argparse.SUPPRESS)  # internal: measure one row, print JSON
    args = p.parse_args(argv)
    if args.table:
        print(table(args.table), end="")
        return 0
    if args.row:
        print("ROW " + json.dumps(measure(json.loads(args.row))), flush=True)
        return 0
    if not args.out:
        p.error("a benchmark run needs --out (or --table)")
    from mjmarl.config import parse_overrides
    from mjmarl.tools.bench import finish_doc, run_meta
    from mjmarl.util.atomic import write_json

    args.sizes = [int(s) for s in args.sizes.split(",") if s]
    bs = sorted(int(b) for b in args.num_envs.split(",") if b)
    known = variants(args)
    order = args.variants.split(",") if args.variants else default_order(args.sizes)
    for name in order:
        if name not in known:
            p.error(f"unknown variant {name!r}; choose from {sorted(known)}")
    base = parse_overrides(args.set)
    if args.agents is not None:
        base["n_agents"] = args.agents
    t0 = time.perf_counter()
    doc = {"meta": run_meta(script="camera_gpu.py"), "base": base, "rows": [], "skipped": []}
    doc["errors"] = []
    print(json.dumps(doc["meta"]), flush=True)
    for name in order:
        for b in bs:
            what = f"{args.preset} {name} B={b}"
            left = args.budget_s - (time.perf_counter() - t0)
            if left <= 0:
                doc["skipped"].append(what)
                continue
            spec = dict(
                preset=args.preset,
                num_envs=b,
                base=base,
                overrides=known[name],
                steps=args.steps,
                min_seconds=args.min_seconds,
                variant=name,
                final_images=not name.endswith("-nofinal"),
            )
            print(f"# {what}: building, compiling, measuring ({left:.0f} s of budget left)")
            if args.in_process:
                row, err = in_process(spec)
            else:
                row, err = run_row(spec, min(left + 60, args.row_timeout_s))
            if row is None:
                print(f"# {what}: {err}", flush=True)
                doc["errors"].append(f"{what}: {err}")
                continue
            doc["rows"].append(row)
            annotate(doc["rows"])
            frames = row.get("camera_frames_per_s")
            print(
                f"{what:<34} {row['agent_steps_per_s']:>14,.0f} agent-steps/s"
                + (f" {frames:>14,.0f} frames/s" if frames else "")
                + (f"  x{row['vs_state']:.3f} of state" if "vs_state" in row else "")
                + f"  compile {row['compile_s']:.1f} s"
                + f"  peak {row['peak_gpu_mem_mb'] or 0:,.0f} MiB",
                flush=True,
            )
            write_json(args.out, doc)
    return finish_doc(doc, args.out, t0)


def in_process(spec: dict) -> tuple[dict | None, str]:
    """``(row, "")`` of :func:`measure` in this process, or ``(None, why)``."""
    import gc

    try:
        return measure(spec), ""
    except Exception as e:  # e.g. out of memory: record it, go on
        return None, f"{type(e).__name__}: {str(e)[:400]}"
    finally:
        gc.collect()  # the env's render context and buffers


def run_row(spec: dict, timeout: float) -> tuple[dict | None, str]:
    """``(row, "")`` of :func:`measure` run in a fresh process, or ``(None, why)``."""
    cmd = [sys.executable, os.path.abspath(__file__), "--row", json.dumps(spec)]
    try:
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return None, f"timed out after {timeout:.0f} s"
    for line in res.stdout.splitlines()[::-1]:
        if line.startswith("ROW "):
            return json.loads(line[4:]), ""
    tail = (res.stderr or res.stdout).strip().splitlines()[-3:]
    return None, f"exit {res.returncode}: " + " | ".join(tail)[-600:]


if __name__ == "__main__":
    sys.exit(main())

"""Soak test: resident memory of a long batched run with PettingZoo envs coming and going.

Run ``python benchmarks/soak.py`` (10 minutes by default; not a CI test).  In one
process it

* steps a batched env (default ``picking-4ag``, B = 256, CPU backend) with uniform
  random actions, auto-resetting episodes, for ``--minutes`` minutes, and
* every ``--pz-every`` batched steps creates a PettingZoo ``parallel_env`` with
  ``render_mode="rgb_array"``, resets it, steps it a few times, renders, resets and
  renders again, and closes it (a fresh env each time: a new MuJoCo model, new jitted
  functions, a new offscreen GL context).

Every ``--sample-seconds`` seconds (after a ``gc.collect()``) it samples the resident
set size (psutil if installed, else ``VmRSS`` of ``/proc/self/status``), the open file
descriptors and threads, the live Python objects, and how many of the PettingZoo envs
and renderers it created are still alive (weak references: a closed env that is never
freed shows up here).  At the end it prints a table and a verdict: the growth from the
median RSS of the first minute to the median of the last minute, in MiB and %, and
the slope of a least-squares line through the samples after the first minute.  Growth
above ``max(--noise-mib, 2 %)`` is reported as growth beyond noise.

``--tracemalloc`` also traces Python allocations from the end of the first minute and
prints the top entries of the snapshot difference at the end (slower: use it to find
*where* Python-level memory grows).  Native memory (XLA executables, MuJoCo, GL) is
not seen by tracemalloc; compare RSS growth with the traced growth to tell them apart.

Results go to ``benchmarks/results/soak.json`` and ``soak.md`` (written to a temporary
file, then renamed), with the date, the machine and the command line.
"""

from __future__ import annotations

import argparse
import datetime as dt
import gc
import os
import platform
import shlex
import sys
import threading
import time
import tracemalloc
import weakref
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax  # noqa: E402

import mjmarl  # noqa: E402
from mjmarl.util.atomic import write_json, write_text  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
MIB = 1024.0 * 1024.0

try:  # optional
    import psutil
except ImportError:  # pragma: no cover - depends on the machine
    psutil = None


def rss_mib() -> float:
    """Resident set size of this process in MiB."""
    if psutil is not None:
        return psutil.Process().memory_info().rss / MIB
    kb = proc_field("/proc/self/status", "VmRSS")
    if kb is None:
        raise RuntimeError("no psutil and no VmRSS in /proc/self/status")
    return int(kb.split()[0]) / 1024.0


def open_fds() -> int:
    try:
        return len(os.listdir("/proc/self/fd"))
    except OSError:  # pragma: no cover - not Linux
        return -1


def proc_field(path: str, key: str) -> str | None:
    """The value of the first ``key: value`` line of a /proc file; None if there is none."""
    try:
        with open(path) as f:
            for line in f:
                if line.startswith(key):
                    return line.split(":", 1)[1].strip()
    except OSError:  # pragma: no cover - not Linux
        pass
    return None


def os_threads() -> int:
    """Threads of this process (Python's and native ones: XLA, MuJoCo, GL)."""
    n = proc_field("/proc/self/status", "Threads")
    return -1 if n is None else int(n)


def cpu_model() -> str:
    return proc_field("/proc/cpuinfo", "model name") or platform.processor() or "unknown"


class PettingZooChurn:
    """Creates, uses and closes PettingZoo envs; keeps weak references to see them freed."""

    def __init__(self, presets: list[str], steps: int, size: int, seed: int):
        self.presets = presets
        self.steps = steps
        self.size = size
        self.rng = np.random.default_rng(seed)
        self.cycles = 0
        self.frames = 0
        self.envs: weakref.WeakSet = weakref.WeakSet()
        self.renderers: weakref.WeakSet = weakref.WeakSet()
        self.seconds = 0.0

    def cycle(self) -> None:
        t0 = time.perf_counter()
        name = self.presets[self.cycles % len(self.presets)]
        env = mjmarl.parallel_env(name, render_mode="rgb_array", render_size=(self.size,) * 2)
        self.envs.add(env)
        try:
            for r in range(2):  # reset twice: repeated resets of one env
                env.reset(seed=int(self.rng.integers(2**31)))
                for _ in range(self.steps):
                    if not env.agents:
                        break
                    acts = {}
                    for a in env.agents:
                        sp = env.action_space(a)
                        acts[a] = self.rng.uniform(sp.low, sp.high).astype(np.float32)
                    env.step(acts)
                frame = env.render()
                assert frame.shape == (self.size, self.size, 3), frame.shape
                self.frames += 1
                if r == 0 and env._renderer is not None:
                    self.renderers.add(env._renderer)
        finally:
            env.close()
        del env
        self.cycles += 1
        self.seconds += time.perf_counter() - t0


def summarize(samples: list[dict], noise_mib: float) -> dict:
    t = np.array([s["t_s"] for s in samples])
    rss = np.array([s["rss_mib"] for s in samples])
    end = t[-1]
    first = rss[t <= 60.0]
    last = rss[t >= end - 60.0]
    m0, m1 = float(np.median(first)), float(np.median(last))
    growth = m1 - m0
    pct = 100.0 * growth / m0
    after = t > 60.0
    slope = float("nan")
    if after.sum() >= 3:
        slope = float(np.polyfit(t[after] / 60.0, rss[after], 1)[0])  # MiB per minute
    threshold = max(noise_mib, 0.02 * m0)
    return {
        "first_minute_median_mib": m0,
        "last_minute_median_mib": m1,
        "growth_mib": growth,
        "growth_pct": pct,
        "slope_mib_per_min_after_first_minute": slope,
        "peak_mib": float(rss.max()),
        "noise_threshold_mib": threshold,
        "grows_beyond_noise": bool(growth > threshold),
        "first_minute_samples": int(first.size),
        "last_minute_samples": int(last.size),
        # shorter than 2 minutes: the two windows overlap and the growth means little
        "windows_overlap": bool(end < 120.0),
    }


def tracemalloc_top(start, end, limit: int = 15) -> list[dict]:
    stats = end.compare_to(start, "lineno")
    out = []
    for s in stats[:limit]:
        frame = s.traceback[0]
        out.append(
            {
                "where": f"{frame.filename}:{frame.lineno}",
                "size_diff_kib": s.size_diff / 1024.0,
                "count_diff": s.count_diff,
                "size_kib": s.size / 1024.0,
            }
        )
    return out


def markdown(result: dict) -> str:
    v = result["verdict"]
    a = result["args"]
    lines = [
        "# Soak test: resident memory over a long run",
        "",
        f"- date: {result['date']}",
        f"- machine: {result['machine']}",
        f"- command: `{result['command']}`",
        f"- versions: {', '.join(f'{k} {x}' for k, x in result['versions'].items())}",
        f"- batched env: `{a['preset']}`, B = {a['num_envs']}, CPU backend, "
        f"{result['batched_steps']} steps ({result['batched_steps_per_s']:.1f} steps/s, "
        f"{result['episodes_done']} episodes finished)",
        f"- PettingZoo churn: {result['pz_cycles']} cycles of `{', '.join(a['pz_presets'])}` "
        f"(create, 2 x (reset, {a['pz_steps']} steps, render {a['render_size']}^2), close) "
        f"every {a['pz_every']} batched steps; {result['pz_seconds']:.0f} s of the run",
        f"- RSS from {result['rss_source']}, sampled every {a['sample_seconds']} s after "
        "`gc.collect()`",
    ]
    if result.get("note"):
        lines.append(f"- note: {result['note']}")
    lines += [
        "",
        "| t (s) | RSS (MiB) | fds | threads | Python objects | batched steps | PZ cycles "
        "| PZ envs alive | renderers alive |",
        "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for s in result["samples"]:
        lines.append(
            f"| {s['t_s']:.0f} | {s['rss_mib']:.1f} | {s['fds']} | {s['threads']} "
            f"| {s['gc_objects']} | {s['batched_steps']} | {s['pz_cycles']} "
            f"| {s['pz_envs_alive']} | {s['renderers_alive']} |"
        )
    lines += [
        "",
        "## Verdict",
        "",
        f"- first-minute median RSS: {v['first_minute_median_mib']:.1f} MiB "
        f"({v['first_minute_samples']} samples)",
        f"- last-minute median RSS: {v['last_minute_median_mib']:.1f} MiB "
        f"({v['last_minute_samples']} samples)",
        f"- growth: {v['growth_mib']:+.1f} MiB ({v['growth_pct']:+.2f} %); "
        f"slope after the first minute {v['slope_mib_per_min_after_first_minute']:+.2f} MiB/min; "
        f"peak {v['peak_mib']:.1f} MiB",
        f"- noise threshold max({a['noise_mib']} MiB, 2 %) = {v['noise_threshold_mib']:.1f} MiB: "
        + (
            "**RSS grows beyond noise**"
            if v["grows_beyond_noise"]
            else "**no growth beyond noise**"
        ),
    ]
    if v.get("windows_overlap"):
        lines.append("- the run is shorter than 2 minutes: the first and last minute overlap")
    if result.get("tracemalloc"):
        tm = result["tracemalloc"]
        lines += [
            "",
            f"## tracemalloc (Python allocations, t = {tm['start_s']:.0f} s to the end)",
            "",
            f"memory allocated after tracemalloc started and still held at the end: "
            f"{tm['end_kib'] - tm['start_kib']:.0f} KiB (Python allocations only; native "
            "memory of XLA, MuJoCo and GL is not traced)",
            "",
            "| where | size diff (KiB) | count diff |",
            "| --- | ---: | ---: |",
        ]
        for row in tm["top"]:
            lines.append(
                f"| `{row['where']}` | {row['size_diff_kib']:+.1f} | {row['count_diff']:+d} |"
            )
    return "\n".join(lines) + "\n"


def write_results(result: dict, out_dir: Path, stem: str) -> tuple[Path, Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    jpath, mpath = out_dir / f"{stem}.json", out_dir / f"{stem}.md"
    write_json(jpath, result, indent=2)
    write_text(mpath, markdown(result))
    return jpath, mpath


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--preset", default="picking-4ag", help="batched env preset")
    p.add_argument("--num-envs", type=int, default=256)
    p.add_argument("--minutes", type=float, default=10.0)
    p.add_argument("--sample-seconds", type=float, default=10.0)
    p.add_argument("--pz-every", type=int, default=1000, help="batched steps per PZ cycle")
    p.add_argument(
        "--pz-presets", nargs="+", default=None, help="PZ presets, cycled (default: --preset)"
    )
    p.add_argument("--pz-steps", type=int, default=5, help="PZ steps per reset")
    p.add_argument("--render-size", type=int, default=64)
    p.add_argument("--noise-mib", type=float, default=16.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--tracemalloc", action="store_true", help="diff Python allocations")
    p.add_argument("--note", default="", help="free text stored with the results")
    p.add_argument("--out-dir", type=Path, default=RESULTS)
    p.add_argument("--stem", default="soak", help="output file names: <stem>.json / .md")
    args = p.parse_args(argv)
    if args.minutes <= 0 or args.sample_seconds <= 0 or args.num_envs < 1:
        p.error("--minutes, --sample-seconds and --num-envs must be positive")
    pz_presets = args.pz_presets or [args.preset]
    command = "python " + " ".join(
        shlex.quote(x) for x in [os.path.relpath(__file__), *(argv or sys.argv[1:])]
    )

    env = mjmarl.make_batch(args.preset, args.num_envs)
    env.warmup()
    state, _ = env.reset(jax.random.PRNGKey(args.seed))
    rng = np.random.default_rng(args.seed)
    lo = np.broadcast_to(env.action_space.low, env.action_shape)
    hi = np.broadcast_to(env.action_space.high, env.action_shape)
    churn = PettingZooChurn(pz_presets, args.pz_steps, args.render_size, args.seed + 1)

    samples: list[dict] = []
    steps = episodes = 0
    tm: dict[str, Any] | None = None
    tm_start = None
    t0 = time.perf_counter()
    next_sample = 0.0
    duration = 60.0 * args.minutes

    def sample(now: float) -> None:
        gc.collect()
        s = {
            "t_s": now,
            "rss_mib": rss_mib(),
            "fds": open_fds(),
            "threads": os_threads(),
            "py_threads": threading.active_count(),
            "gc_objects": len(gc.get_objects()),
            "batched_steps": steps,
            "pz_cycles": churn.cycles,
            "pz_envs_alive": len(churn.envs),
            "renderers_alive": len(churn.renderers),
        }
        samples.append(s)
        print(
            f"t={now:6.0f}s rss={s['rss_mib']:8.1f} MiB fds={s['fds']:4d} "
            f"threads={s['threads']:3d} objs={s['gc_objects']:8d} steps={steps:7d} "
            f"pz={churn.cycles:4d} alive(env/renderer)={s['pz_envs_alive']}/"
            f"{s['renderers_alive']}",
            flush=True,
        )

    while True:
        now = time.perf_counter() - t0
        if now >= next_sample:
            sample(now)
            next_sample += args.sample_seconds
            if args.tracemalloc and tm_start is None and now >= 60.0:
                tracemalloc.start(8)
                tm_start = (now, tracemalloc.take_snapshot())
        if now >= duration:
            break
        actions = rng.uniform(lo, hi).astype(np.float32)
        state, _, _, _, _, info = env.step(state, actions)
        episodes += int(np.sum(info["done"]))
        steps += 1
        if args.pz_every > 0 and steps % args.pz_every == 0:
            churn.cycle()
    if samples[-1]["t_s"] < now:
        sample(time.perf_counter() - t0)
    if tm_start is not None:
        gc.collect()
        end = tracemalloc.take_snapshot()
        tm = {
            "start_s": tm_start[0],
            "start_kib": sum(s.size for s in tm_start[1].statistics("filename")) / 1024.0,
            "end_kib": sum(s.size for s in end.statistics("filename")) / 1024.0,
            "top": tracemalloc_top(tm_start[1], end),
        }
        tracemalloc.stop()

    elapsed = samples[-1]["t_s"]
    verdict = summarize(samples, args.noise_mib)
    import mujoco

    result = {
        "date": dt.datetime.now().astimezone().isoformat(timespec="seconds"),
        "machine": f"{os.cpu_count()}-core CPU ({cpu_model()}), {platform.platform()}",
        "command": command,
        "versions": {
            "python": platform.python_version(),
            "mjmarl": mjmarl.__version__,
            "mujoco": mujoco.__version__,
            "jax": jax.__version__,
            "numpy": np.__version__,
        },
        "rss_source": "psutil" if psutil else "/proc/self/status VmRSS",
        "args": {
            "preset": args.preset,
            "num_envs": args.num_envs,
            "minutes": args.minutes,
            "sample_seconds": args.sample_seconds,
            "pz_every": args.pz_every,
            "pz_presets": pz_presets,
            "pz_steps": args.pz_steps,
            "render_size": args.render_size,
            "noise_mib": args.noise_mib,
            "seed": args.seed,
            "tracemalloc": args.tracemalloc,
        },
        "note": args.note,
        "elapsed_s": elapsed,
        "batched_steps": steps,
        "batched_steps_per_s": steps / max(elapsed - churn.seconds, 1e-9),
        "episodes_done": episodes,
        "pz_cycles": churn.cycles,
        "pz_frames": churn.frames,
        "pz_seconds": churn.seconds,
        "samples": samples,
        "verdict": verdict,
        "tracemalloc": tm,
    }
    jpath, mpath = write_results(result, args.out_dir, args.stem)
    print()
    print(markdown(result))
    print(f"wrote {jpath} and {mpath}")
    return result


if __name__ == "__main__":
    main()

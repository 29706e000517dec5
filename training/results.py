"""Training results table and learning curves from run directories.

    python training/results.py RUN_DIR [RUN_DIR ...] \
        --baselines benchmarks/results/baselines.json \
        --out docs/results.md --plots docs/results

A run directory is what ``mjmarl train`` writes (``summary.json``,
``metrics.jsonl``; MAPPO/IPPO: one or several vmapped seeds, SB3 PPO: one seed,
its metrics counted in agent-steps), or an older SB3 run of ``run.json`` and
``metrics.jsonl``.  Runs of the same preset and method are pooled across directories, so
three single-seed SB3 runs make one row; runs of one method on different
devices (``backend`` of ``summary.json``, or ``--device``) stay apart, so a CPU
MAPPO run and an MJX one are two rows.  A run trained with reward shaping
(``shaping_terms`` in ``summary.json``) is the method ``ALGO+shaping``; its curve
is the task return without the shaping terms, as its final evaluation.  A run
with ``--critic-input agent-specific`` is ``ALGO+as``, with ``--recurrent``
``ALGO+gru``, with ``--curriculum`` ``ALGO+curriculum`` (its curve: the task
return of each stage).

Columns of the table:

- **team return**: mean ± std over seeds of each seed's final evaluation
  (the mean team return of its evaluation episodes; the sum over agents of the
  episode return).  Random and scripted rows come from ``mjmarl eval --json``
  (``--baselines``): mean ± std over their episodes.
- **env-steps/s**: env steps per second of all the seeds trained at once
  (vmapped MAPPO/IPPO; ``env_steps_per_s`` of ``summary.json``, after the
  compiling first update), the throughput of the whole run.
- **env steps**, **wall s**: training length per seed and wall time of the run.

``--out`` replaces only the block between ``<!-- results:begin -->`` and
``<!-- results:end -->`` (appending it when missing), so the prose around the
table stays.  One PNG per preset (``--plots``; needs matplotlib) shows each method's team
return against env steps per seed: the mean over seeds with a min-max band, and
the random and scripted returns as horizontal lines.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

from mjmarl.viz.metrics import read_lines


@dataclass
class Run:
    """One method on one preset: the pooled seeds of one or more run directories."""

    preset: str
    method: str
    device: str
    finals: list[float] = field(default_factory=list)  # one per seed
    curves: list[list[tuple[int, float]]] = field(default_factory=list)  # (env step, return)
    env_steps: list[int] = field(default_factory=list)
    env_steps_per_s: list[float] = field(default_factory=list)  # whole run
    wall_s: list[float] = field(default_factory=list)

    @property
    def key(self) -> Key:
        return (self.preset, self.method, self.device)


Key = tuple[str, str, str]  # (preset, method, device)


def read_run(d: Path, device: str = "") -> Run:
    """The seeds of run directory ``d`` (keyed by ``Run.key``); ValueError if it is none."""
    summary, meta = d / "summary.json", d / "run.json"
    lines = read_lines(d / "metrics.jsonl")
    if summary.exists():  # JAX MAPPO / IPPO
        s = json.loads(summary.read_text())
        if "eval_team_return_per_seed" not in s:
            raise ValueError(f"{d}: summary.json has no final evaluation (--eval-episodes 0?)")
        k = len(s["seeds"])
        # a run trained on a shaped reward is its own method; its curve is the task
        # return (without the shaping terms), which its final evaluation also reports
        shaped = bool(s.get("shaping_terms"))
        curve = "task_return" if shaped else "episode_return"
        # the agent-specific critic input, GRUs and a curriculum make methods of their own;
        # a curriculum's shaped stages log the task return, the others the episode return
        args = s.get("args", {})
        staged = bool(args.get("curriculum"))
        algo = s["algo"]
        algo += "+as" if args.get("critic_input", "global") != "global" else ""
        algo += "+gru" if args.get("recurrent") else ""
        algo += "+curriculum" if staged else "+shaping" if shaped else ""
        run = Run(s["preset"], algo, device or s["backend"])
        run.finals = [float(x) for x in s["eval_team_return_per_seed"]]
        if s.get("step_unit") == "agent_steps":  # SB3 PPO: its evaluations are the curve
            n = int(s["n_agents"])
            evals = [x for x in lines if "eval/team_return" in x]
            run.curves = [[(x["step"] // n, x["eval/team_return"]) for x in evals]]
        else:
            names = [f"seed{i}/{curve}" for i in range(k)] if k > 1 else []
            names = names or [f"charts/{curve}"]  # one seed logs no per-seed curve
            if staged:
                names = [(n.replace("episode_return", "task_return"), n) for n in names]
                run.curves = [
                    [(x["step"], x[t] if t in x else x[e]) for x in lines if t in x or e in x]
                    for t, e in names
                ]
            else:
                run.curves = [[(x["step"], x[n]) for x in lines if n in x] for n in names]
        run.env_steps = [int(s["env_steps_per_seed"])]
        run.env_steps_per_s = [float(s["env_steps_per_s"])]  # already of all k seeds
        run.wall_s = [float(s["wall_time_s"])]
        return run
    if meta.exists():  # an SB3 PPO run written before summary.json: steps are agent-steps
        m = json.loads(meta.read_text())
        n = int(m["slots"]) // int(m["config"]["num_envs"])  # agents per env
        evals = [x for x in lines if "eval/team_return" in x]
        if not evals:
            raise ValueError(f"{d}: metrics.jsonl has no evaluation")
        run = Run(m["preset"], m["algo"], device or "cpu")
        run.finals = [float(evals[-1]["eval/team_return"])]
        run.curves = [[(x["step"] // n, x["eval/team_return"]) for x in evals]]
        run.env_steps = [int(evals[-1]["step"]) // n]
        run.wall_s = [float(evals[-1]["time"])]
        run.env_steps_per_s = [run.env_steps[0] / max(run.wall_s[0], 1e-9)]
        return run
    raise ValueError(f"{d}: neither summary.json (train_mappo) nor run.json (train_sb3_ppo)")


def pool(dirs, device: str = "") -> dict[Key, Run]:
    runs: dict[Key, Run] = {}
    for d in dirs:
        r = read_run(Path(d), device)
        key = r.key
        if key not in runs:
            runs[key] = r
            continue
        acc = runs[key]
        for name in ("finals", "curves", "env_steps", "env_steps_per_s", "wall_s"):
            getattr(acc, name).extend(getattr(r, name))
    return runs


def mean_std(xs) -> tuple[float, float]:
    xs = [float(x) for x in xs]
    m = sum(xs) / len(xs)
    return m, math.sqrt(sum((x - m) ** 2 for x in xs) / len(xs))


def baseline_rows(path: Path | None) -> dict[tuple[str, str], dict]:
    if path is None:
        return {}
    doc = json.loads(Path(path).read_text())
    rows = {}
    for r in doc["rows"]:
        if r.get("allocator") in (None, "greedy"):  # scripted: the default allocator
            rows[(r["preset"], r["policy"])] = r
    return rows


METHOD_ORDER = ("random", "scripted", "sb3-ppo", "ippo", "mappo", "ippo+shaping", "mappo+shaping")
METHOD_ORDER += ("mappo+as", "cppo-cfb", "mappo+gru", "ippo+gru", "mappo+curriculum")


def _expected(expect) -> list[tuple[str, str]]:
    """``["mappo", "ippo@mjx"]`` -> ``[("mappo", ""), ("ippo", "mjx")]`` (``""``: any device)."""
    return [tuple(e.split("@", 1)) if "@" in e else (e, "") for e in expect]


def _needs(preset: str) -> frozenset[str]:
    """The backend capabilities a preset's config needs (``{"camera"}`` for a camera
    preset); empty for a name that is not a registered preset (an old results folder)."""
    from mjmarl.engine.registry import get_preset

    try:
        cfg = get_preset(preset).config
    except ValueError:
        return frozenset()
    return frozenset({"camera"}) if cfg.get("camera", "none") != "none" else frozenset()


def _device_for(preset: str, dev: str) -> str:
    """The device an expected ``METHOD@dev`` run of ``preset`` is asked on: ``dev``, or,
    when ``dev`` is a backend without a capability the preset needs (cameras on
    ``mjx``), the first GPU backend that has them (``warp``): the table asks for a run
    that can exist, never one the backend refuses."""
    from mjmarl.backends import BACKENDS

    cls = BACKENDS.get(dev)
    missing = _needs(preset) - cls.capabilities if cls is not None else frozenset()
    if not missing:
        return dev
    able = [
        n for n, c in BACKENDS.items() if missing <= c.capabilities and "pure" in c.capabilities
    ]
    return able[0] if able else dev


def table(runs: dict[Key, Run], baselines: dict, expect=()) -> str:
    """The Markdown table; an expected method (``"mappo"``, or ``"mappo@mjx"`` for one
    device) that has no run of a preset gets a "not run yet" row.  A preset that the
    expected device's backend cannot run (a camera preset on ``mjx``) is expected on
    one that can (:func:`_device_for`)."""
    wanted = _expected(expect)
    presets = {p for p, _, _ in runs} | {p for p, _ in baselines}
    presets = sorted(presets, key=lambda p: (p.split("-")[0], p))
    head = (
        "| preset | method | team return (mean ± std) | max | seeds / episodes | "
        "env steps / seed | env-steps/s | wall s | device |\n"
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | --- |\n"
    )
    lines = []
    for p in presets:
        mx = next((b.get("max_return") for (bp, _), b in baselines.items() if bp == p), None)
        mx_s = "-" if mx is None else f"{mx:g}"
        methods = {m for q, m, _ in runs if q == p} | {m for m, _ in wanted}
        for method in METHOD_ORDER + tuple(sorted(methods - set(METHOD_ORDER))):
            if (p, method) in baselines:
                b = baselines[(p, method)]
                lines.append(
                    f"| {p} | {method} | {b['mean_return']:.3f} ± {b['std_return']:.3f} | {mx_s} "
                    f"| {b['episodes']} ep | - | - | - | cpu |"
                )
                continue
            mine = sorted(((d, r) for (q, m, d), r in runs.items() if (q, m) == (p, method)))
            for _, r in mine:
                m, s = mean_std(r.finals)
                lines.append(
                    f"| {p} | {method} | {m:.3f} ± {s:.3f} | {mx_s} | {len(r.finals)} seeds "
                    f"| {int(mean_std(r.env_steps)[0]):,} | {mean_std(r.env_steps_per_s)[0]:,.0f} "
                    f"| {mean_std(r.wall_s)[0]:.0f} | {r.device} |"
                )
            for dev in sorted({_device_for(p, d) for m, d in wanted if m == method}):
                ran = any(d == dev for d, _ in mine) if dev else bool(mine)
                if not ran:
                    lines.append(
                        f"| {p} | {method} | not run yet | {mx_s} | - | - | - | - | {dev or '-'} |"
                    )
    return head + "\n".join(lines) + "\n"


def plot(runs: dict[Key, Run], baselines: dict, out_dir: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mjmarl.util.atomic import atomic_path

    out_dir.mkdir(parents=True, exist_ok=True)
    by_preset = defaultdict(list)
    for (p, _, _), r in sorted(runs.items()):
        by_preset[p].append(r)
    written = []
    for p, rs in by_preset.items():
        fig, ax = plt.subplots(figsize=(6, 3.6), dpi=110)
        for r in rs:
            grid = sorted({s for c in r.curves for s, _ in c})
            if not grid:
                continue
            ys = [[_at(c, s) for c in r.curves if c] for s in grid]
            mean = [sum(y) / len(y) for y in ys]
            line = ax.plot(grid, mean, label=f"{r.method} ({r.device}, {len(r.curves)} seeds)")[0]
            ax.fill_between(
                grid, [min(y) for y in ys], [max(y) for y in ys], alpha=0.2, color=line.get_color()
            )
        for method, style in (("random", ":"), ("scripted", "--")):
            if (p, method) in baselines:
                ax.axhline(baselines[(p, method)]["mean_return"], ls=style, c="k", label=method)
        ax.set_title(p)
        ax.set_xlabel("env steps per seed")
        ax.set_ylabel("team return")
        ax.legend(fontsize=7)
        fig.tight_layout()
        path = out_dir / f"{p}.png"
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format="png")
        plt.close(fig)
        written.append(path)
    return written


def _at(curve, step):
    """The curve's last value at or before ``step`` (its first value before it starts)."""
    val = curve[0][1]
    for s, y in curve:
        if s > step:
            break
        val = y
    return val


BEGIN, END = "<!-- results:begin -->", "<!-- results:end -->"


def splice(doc: str, block: str) -> str:
    """``doc`` with the text between the BEGIN and END markers replaced by ``block``
    (appended with the markers when they are missing), so prose around stays."""
    block = f"{BEGIN}\n{block}{END}"
    if BEGIN in doc and END in doc and doc.index(BEGIN) < doc.index(END):
        return doc[: doc.index(BEGIN)] + block + doc[doc.index(END) + len(END) :]
    return (doc.rstrip("\n") + "\n\n" if doc.strip() else "") + block + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("runs", nargs="*", help="run directories")
    p.add_argument("--baselines", type=Path, help="mjmarl eval --json rows (random, scripted)")
    p.add_argument("--device", default="", help="device label for the runs (default: backend)")
    p.add_argument(
        "--out", type=Path, help="Markdown file whose results block to replace (default: print)"
    )
    p.add_argument("--plots", type=Path, help="write one learning-curve PNG per preset here")
    p.add_argument(
        "--expect",
        default="",
        help="comma-separated methods to list as 'not run yet' when a preset has no run of "
        "them; METHOD@DEVICE (e.g. mappo@mjx) asks for a run on that device",
    )
    args = p.parse_args(argv)
    runs = pool(args.runs, args.device)
    base = baseline_rows(args.baselines)
    text = table(runs, base, [m for m in args.expect.split(",") if m])
    if args.plots:
        pngs = plot(runs, base, args.plots)
        rel = args.out.parent if args.out is not None else Path(".")
        text += "\n"
        for q in pngs:
            text += f"![{q.stem}]({Path(os.path.relpath(q, rel)).as_posix()})\n"
    if args.out is None:
        print(text, end="")
        return 0
    from mjmarl.util.atomic import atomic_path

    doc = args.out.read_text() if args.out.exists() else ""
    with atomic_path(args.out) as tmp:
        tmp.write_text(splice(doc, text))
    return 0


if __name__ == "__main__":
    sys.exit(main())

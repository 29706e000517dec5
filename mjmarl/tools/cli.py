"""The ``mjmarl`` command line: ``list``, ``demo``, ``bench``, ``record``, ``eval``, ``train``,
``view``."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys


def _cmd_list(args) -> int:
    from mjmarl.engine.registry import presets

    table = presets()
    width = max(len(n) for n in table)
    for name, p in table.items():
        print(f"{name:<{width}}  {p.task:<9} {p.description}")
    return 0


def _cmd_demo(args) -> int:
    import numpy as np

    from mjmarl import parallel_env

    env = parallel_env(args.preset)
    obs, _ = env.reset(seed=args.seed)
    rng = np.random.default_rng(args.seed)
    returns = dict.fromkeys(env.possible_agents, 0.0)
    steps = 0
    while env.agents and steps < args.steps:
        actions = {
            a: rng.uniform(env.action_space(a).low, env.action_space(a).high).astype(np.float32)
            for a in env.agents
        }
        obs, rew, term, trunc, info = env.step(actions)
        for a, r in rew.items():
            returns[a] += r
        steps += 1
    env.close()
    print(f"{args.preset}: random policy, seed {args.seed}, {steps} steps")
    for a, r in returns.items():
        print(f"  {a}: return {r:.4f}")
    print(f"  team return (sum): {sum(returns.values()):.4f}")
    return 0


def run_bench(args, peers=None) -> int:
    """``mjmarl bench`` of parsed ``args``; ``peers`` as :func:`mjmarl.tools.bench.run`
    takes them (``benchmarks/peers.py`` passes LBF / RWARE / MPE2 / VMAS)."""
    from mjmarl.engine.registry import get_preset, make_task
    from mjmarl.tools import bench

    presets = args.presets or ["picking-4ag"]
    for p in presets:
        get_preset(p)  # clear error on a typo before any measuring
    log = (lambda s: print(s, file=sys.stderr)) if args.json else print
    if not args.json:
        print(bench.HEADER)
    overrides = _parse_overrides(args.set)
    for p in presets:
        make_task(p, **overrides)  # a bad override fails before any measuring
    rows = bench.run(
        presets,
        args.num_envs,
        args.steps,
        threads=args.threads,
        peers=peers,
        min_seconds=args.min_seconds,
        log=log,
        backend=args.backend,
        **overrides,
    )
    if args.json:
        print(json.dumps([r.as_dict() for r in rows], indent=1))
    return 0


def _cmd_record(args) -> int:
    from mjmarl.engine import make_batch
    from mjmarl.engine.registry import make_task
    from mjmarl.policies import make_policy
    from mjmarl.viz.record import record

    if args.video is None and args.rerun is None:
        raise ValueError("record needs --video FILE.mp4 and/or --rerun FILE.rrd")
    overrides = _parse_overrides(args.set)
    make_task(args.preset, **overrides)  # clear errors before anything is written
    env = make_batch(args.preset, 1, threads=1, **overrides)
    res = record(
        env,
        make_policy(args.policy, env, seed=args.seed),
        args.episodes,
        video=args.video,
        rerun=args.rerun,
        seed=args.seed,
        width=args.width,
        height=args.height,
        camera=args.camera,
        track_agent=args.track_agent,
        rerun_video=args.rerun_video,
        progress=not args.quiet,
    )
    team = res.episode_returns.sum(-1)
    print(
        f"{args.preset}: {len(team)} episode(s), {res.steps} steps, policy {args.policy}, "
        f"team return {team.mean():.3f} +- {team.std():.3f}"
    )
    for kind, path in (("video", res.video), ("rerun", res.rerun)):
        if path:
            print(f"  {kind}: {path}")
    return 0


def _cmd_eval(args) -> int:
    """Evaluate and print a table (or one JSON object with ``--json``)."""
    from mjmarl.engine import make_batch
    from mjmarl.evaluate import evaluate
    from mjmarl.policies import make_policy

    overrides = _parse_overrides(args.set)
    episodes = _positive(args.episodes, "episodes")
    b = episodes if args.num_envs is None else min(_positive(args.num_envs, "num_envs"), episodes)
    env = make_batch(args.preset, b, **overrides)
    policy = make_policy(args.policy, env, seed=args.seed, allocator=args.allocator)
    res = evaluate(env, policy, episodes, seed=args.seed, name=args.policy)
    res = dataclasses.replace(res, preset=args.preset)
    summary = res.summary()
    if args.json:
        print(json.dumps(summary))
        return 0
    print(
        f"{res.preset}: policy {res.policy}"
        + (f" (allocator {res.allocator})" if res.allocator else "")
        + f", {res.episodes} episodes on {res.num_envs} envs, seed {res.seed}, "
        f"{res.wall_s:.1f} s"
    )
    width = max(len(k) for k in summary)
    for k, v in summary.items():
        if k in ("preset", "policy", "allocator", "seed", "num_envs", "wall_s"):
            continue
        print(f"  {k:<{width}}  {_fmt(v)}")
    return 0


def _positive(x: int, name: str) -> int:
    if x < 1:
        raise ValueError(f"{name} must be a positive int, got {x!r}")
    return x


def _fmt(x) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    if isinstance(x, float):
        return f"{x:.4g}"
    return str(x)


def _cmd_train(args) -> int:
    from mjmarl.tools import runs

    if args.help or args.preset is None:
        args.train_parser.print_help()
        return 0 if args.help else 2
    return runs.main(args.algo, args.preset, args.rest)


def _cmd_view(args) -> int:
    import os
    import shutil
    import subprocess

    if not os.path.isfile(args.file):
        raise ValueError(f"no such recording: {args.file!r}")
    exe = shutil.which("rerun")
    if exe is None:
        raise ValueError("the Rerun viewer is not installed: pip install rerun-sdk")
    return subprocess.call([exe, args.file])


def _parse_overrides(items) -> dict:
    from mjmarl.config import parse_overrides

    return parse_overrides(items)


def _add_preset_and_policy(s: argparse.ArgumentParser) -> None:
    s.add_argument("preset", help="preset name (see `mjmarl list`)")
    s.add_argument(
        "--policy",
        default="random",
        help="'random', 'scripted', or a run folder (or its checkpoint file) of `mjmarl train`",
    )


def build_parser() -> argparse.ArgumentParser:
    from mjmarl.backends import BACKENDS

    p = argparse.ArgumentParser(prog="mjmarl", description="Multi-robot MARL in MuJoCo.")
    sub = p.add_subparsers(dest="cmd", required=True)

    s = sub.add_parser("list", help="list the task presets with one-line descriptions")
    s.set_defaults(func=_cmd_list)

    s = sub.add_parser("demo", help="run one random-policy episode and print the returns")
    s.add_argument("preset", help="preset name (see `mjmarl list`)")
    s.add_argument("--steps", type=int, default=10_000, help="stop after this many steps")
    s.add_argument("--seed", type=int, default=0, help="episode seed")
    s.set_defaults(func=_cmd_demo)

    s = sub.add_parser(
        "bench",
        help="agent-steps/s of presets and of raw physics "
        "(peer simulators: python benchmarks/peers.py)",
    )
    s.add_argument("presets", nargs="*", help="preset names (default: picking-4ag)")
    s.add_argument(
        "--backend", choices=list(BACKENDS), default="cpu", help="physics backend (mjx: GPU)"
    )
    s.add_argument(
        "--num-envs",
        type=int,
        nargs="+",
        default=[1, 64, 1024],
        help="batch sizes B of the batched path",
    )
    s.add_argument("--steps", type=int, default=200, help="control steps per measurement (min)")
    s.add_argument(
        "--min-seconds", type=float, default=1.0, help="minimum wall time per measurement"
    )
    s.add_argument("--threads", type=int, default=None, help="CPU threads (default: all)")
    s.add_argument(
        "--set",
        metavar="KEY=VALUE",
        action="append",
        default=[],
        help="config override for every preset, e.g. --set robot=wheeled "
        "(values parsed as JSON when possible)",
    )
    s.add_argument("--json", action="store_true", help="print one JSON list of rows")
    s.set_defaults(func=run_bench)

    s = sub.add_parser("record", help="record episodes as an MP4 video and/or a Rerun file")
    _add_preset_and_policy(s)
    s.add_argument("--episodes", type=int, default=1, help="number of episodes")
    s.add_argument("--video", metavar="FILE.mp4", help="write an MP4 video here")
    s.add_argument("--rerun", metavar="FILE.rrd", help="write a Rerun recording here")
    s.add_argument("--rerun-video", action="store_true", help="also store frames in the .rrd")
    s.add_argument("--seed", type=int, default=0, help="seed of the episodes and the policy")
    s.add_argument("--width", type=int, default=480, help="video width in pixels")
    s.add_argument("--height", type=int, default=480, help="video height in pixels")
    s.add_argument(
        "--camera", choices=["overview", "track"], default="overview", help="video camera"
    )
    s.add_argument("--track-agent", type=int, default=0, help="agent the track camera follows")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.add_argument(
        "--set", metavar="KEY=VALUE", action="append", default=[], help="config override"
    )
    s.set_defaults(func=_cmd_record)

    s = sub.add_parser("eval", help="team return of a policy over N episodes (mean +- std)")
    _add_preset_and_policy(s)
    s.add_argument(
        "--allocator",
        choices=["greedy", "hungarian", "lp", "milp"],
        default="greedy",
        help="task allocation solver of the scripted policy",
    )
    s.add_argument("--episodes", type=int, default=10, help="number of episodes")
    s.add_argument("--num-envs", type=int, default=None, help="envs run at once (default: all)")
    s.add_argument("--seed", type=int, default=0, help="seed of the episodes and the policy")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.add_argument(
        "--set", metavar="KEY=VALUE", action="append", default=[], help="config override"
    )
    s.set_defaults(func=_cmd_eval)

    from mjmarl.tools.runs import ALGORITHMS, algorithms_help

    s = sub.add_parser(
        "train",
        help=f"train a policy: --algo {' | '.join(ALGORITHMS)} (see `mjmarl train --help`)",
        description="Train a policy on a preset and write its run folder (checkpoint, "
        "summary.json, metrics.jsonl/.rrd, policy.mp4, eval.rrd).",
        epilog=algorithms_help(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
        add_help=False,  # -h after the preset is the algorithm's
    )
    s.add_argument("-h", "--help", action="store_true", help="show this help and exit")
    s.add_argument("preset", nargs="?", help="preset name (see `mjmarl list`)")
    s.add_argument("--algo", choices=list(ALGORITHMS), default="mappo")
    s.add_argument("rest", nargs=argparse.REMAINDER, help="options of the algorithm")
    s.set_defaults(func=_cmd_train, train_parser=s)

    s = sub.add_parser("view", help="open a .rrd recording in the Rerun viewer (needs a display)")
    s.add_argument("file", help="the .rrd file")
    s.set_defaults(func=_cmd_view)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, OSError) as e:
        print(f"mjmarl: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

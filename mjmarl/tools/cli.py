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

    env = parallel_env(args.preset, **_parse_overrides(args.set))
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

    def log(line):  # rows of the table (stdout), or beside the JSON (stderr)
        print(line, file=sys.stderr if args.json else sys.stdout, flush=True)

    def progress(line):  # where a long run is; stdout stays the table / pure JSON
        print(line, file=sys.stderr, flush=True)

    if not args.json:
        log(bench.HEADER)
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
        progress=None if getattr(args, "quiet", False) else progress,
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

    if args.video is None and args.rerun is None and args.camera_video is None:
        raise ValueError(
            "record needs --video FILE.mp4, --rerun FILE.rrd and/or --camera-video FILE.mp4"
        )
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
        overlay=args.overlay,
        camera_video=args.camera_video,
        camera_video_scale=args.camera_video_scale,
    )
    team = res.episode_returns.sum(-1)
    print(
        f"{args.preset}: {len(team)} episode(s), {res.steps} steps, policy {args.policy}, "
        f"team return {team.mean():.3f} +- {team.std():.3f}"
    )
    if res.video:
        print(f"  video: {res.video} ({res.frames} frames: the reset, then one per step)")
    if res.rerun:
        print(f"  rerun: {res.rerun}")
    if res.camera_video:
        print(f"  camera video: {res.camera_video} ({res.steps + 1} frames of the agents' views)")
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
    """Open a recording in Rerun's native viewer, or (``--web``) serve its web viewer."""
    import os
    import subprocess

    if not os.path.isfile(args.file):
        raise ValueError(f"no such recording: {args.file!r}")
    exe = _rerun_executable()
    if args.web:
        return _serve_web(exe, args)
    if sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    ):
        raise ValueError(
            "no display (neither DISPLAY nor WAYLAND_DISPLAY is set) for the native Rerun "
            f"viewer; serve the web viewer instead: mjmarl view {args.file} --web "
            "(it prints the URL and how to forward it over ssh)"
        )
    return subprocess.call([exe, args.file])


def _rerun_executable() -> str:
    """The ``rerun`` viewer binary of the installed rerun-sdk (or the one on PATH)."""
    import importlib.util
    import os
    import shutil

    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.origin:
        exe = os.path.join(os.path.dirname(spec.origin), "rerun")
        if sys.platform.startswith("win"):
            exe += ".exe"
        if os.path.isfile(exe):
            return exe
    exe = shutil.which("rerun")
    if exe is None:
        raise ValueError("the Rerun viewer is not installed: pip install rerun-sdk")
    return exe


def web_viewer_url(port: int, grpc_port: int, host: str = "localhost") -> str:
    """The web viewer's address at ``port`` showing what the relay at ``grpc_port`` holds."""
    from urllib.parse import quote

    relay = f"rerun+http://{host}:{grpc_port}/relay"
    return f"http://{host}:{port}?url={quote(relay, safe='')}"  # as `rerun` logs it


def _serve_web(exe: str, args) -> int:
    """``rerun --serve-web``: an HTTP server of the web viewer at ``--port`` and a gRPC
    relay at ``--grpc-port`` holding the file; the browser talks to both."""
    import os
    import socket
    import subprocess

    for name, port in (("--port", args.port), ("--grpc-port", args.grpc_port)):
        if not 1 <= port <= 65535:
            raise ValueError(f"{name} must be a TCP port in 1..65535, got {port}")
        with socket.socket() as sock:  # a clear error before Rerun's own
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                sock.bind((args.bind, port))
            except OSError as e:
                msg = f"{name} {port} on {args.bind} is not free: {e.strerror}"
                raise ValueError(msg) from None
    if args.port == args.grpc_port:
        raise ValueError("--port and --grpc-port must differ")
    url = web_viewer_url(args.port, args.grpc_port)
    print(f"Rerun web viewer of {args.file}:\n  {url}", flush=True)
    print(
        "On a remote machine, forward both ports first, then open the URL locally:\n"
        f"  ssh -L {args.port}:localhost:{args.port} -L {args.grpc_port}:localhost:"
        f"{args.grpc_port} USER@HOST\nCtrl-C stops it.",
        flush=True,
    )
    cmd = [
        exe,
        "--serve-web",
        "--bind",
        args.bind,
        "--web-viewer-port",
        str(args.port),
        "--port",
        str(args.grpc_port),
        args.file,
    ]
    if os.name == "posix":  # become the server: a signal to this process reaches it
        os.execv(exe, cmd)
    try:  # pragma: no cover - Windows
        return subprocess.call(cmd)
    except KeyboardInterrupt:  # pragma: no cover
        return 130


def _parse_overrides(items) -> dict:
    from mjmarl.config import parse_overrides

    return parse_overrides(items)


def _add_set(s: argparse.ArgumentParser, help: str = "config override, e.g. --set n_items=6"):
    s.add_argument(
        "--set",
        metavar="KEY=VALUE",
        action="append",
        default=[],
        help=help + " (repeatable; values parsed as JSON when possible)",
    )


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
    _add_set(s)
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
    _add_set(s, "config override for every preset, e.g. --set robot=wheeled")
    s.add_argument("--json", action="store_true", help="print one JSON list of rows")
    s.add_argument(
        "--quiet", action="store_true", help="no progress lines on stderr (which run is measured)"
    )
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
    s.add_argument(
        "--overlay", action="store_true", help="draw the step and the agent ids on the video"
    )
    s.add_argument(
        "--camera-video",
        metavar="FILE.mp4",
        help="write the agents' own camera views, tiled, here (a preset with a camera, "
        "e.g. --set camera=rgb)",
    )
    s.add_argument(
        "--camera-video-scale",
        type=int,
        default=None,
        metavar="K",
        help="enlarge each camera image K times in --camera-video (default: >= 128 px high)",
    )
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_set(s)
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
    _add_set(s)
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

    s = sub.add_parser(
        "view",
        help="open a .rrd recording in the Rerun viewer (needs a display), or --web: "
        "serve the web viewer (headless machines, over ssh)",
    )
    s.add_argument("file", help="the .rrd file")
    s.add_argument(
        "--web",
        action="store_true",
        help="serve Rerun's web viewer over HTTP instead; prints the URL and the ssh forward",
    )
    s.add_argument("--port", type=int, default=9090, help="--web: HTTP port of the web viewer")
    s.add_argument(
        "--grpc-port", type=int, default=9876, help="--web: port of the relay the viewer reads"
    )
    s.add_argument(
        "--bind", default="127.0.0.1", help="--web: address to listen on (0.0.0.0: every host)"
    )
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

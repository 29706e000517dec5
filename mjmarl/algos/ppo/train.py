"""The training loop of the PPO family: ``train(preset, args, ...)``.

The loop knows nothing of metrics files, evaluation or recording: it reports
each update to ``progress_fn(step, metrics)`` and writes its own checkpoint
(``<out_dir>/checkpoint.msgpack``, atomically) every ``checkpoint_every``
updates and at the end.  :mod:`mjmarl.tools.runs` builds the run folder around it.
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from mjmarl.algos.ppo import checkpoint as ckpt
from mjmarl.algos.ppo import curriculum
from mjmarl.algos.ppo.args import SESSION_FIELDS, Args, args_from_dict
from mjmarl.algos.ppo.rollout import EnvCarry, Runner
from mjmarl.algos.ppo.state import GreedyPolicy, TrainState
from mjmarl.backends import supporting
from mjmarl.config import parse_overrides
from mjmarl.engine import multidevice as md

ProgressFn = Callable[[int, dict], None]


@dataclasses.dataclass(frozen=True)
class TrainResult:
    """What :func:`train` did."""

    out_dir: Path
    checkpoint: Path
    updates: int  # updates done in total (all invocations)
    finished: bool  # reached total_timesteps (else stopped by --stop-after / --time-limit)
    out_of_time: bool  # stopped by --time-limit
    wall_time: float  # seconds of this invocation
    env_steps_per_s: float  # env steps of all seeds per second, after the first (compiling) update
    train_state: TrainState  # the final (K-seed) train state
    runner: Runner
    #: with --curriculum: the curriculum and where the run ended in it
    curriculum: curriculum.Curriculum | None = None
    progress: curriculum.Progress | None = None

    @property
    def at_target(self) -> bool:
        """Whether the run ended on the target preset (always, without a curriculum)."""
        return self.curriculum is None or self.progress.stage == self.curriculum.target

    @property
    def env_steps_per_seed(self) -> int:
        a = self.runner.args
        return self.updates * a.num_envs * a.num_steps

    def policy(self, seed_slot: int) -> GreedyPolicy:
        """The deterministic policy of seed slot ``seed_slot``."""
        return self.runner.greedy(self.train_state, seed_slot)


def default_out_dir(preset: str, args: Args) -> Path:
    name = Path(preset).stem if preset.endswith(".toml") else preset
    return Path("runs") / f"{args.algo}-{name}-seed{args.seed}"


def resolve_resume(preset: str, args: Args, given: set[str] | None) -> Args:
    """The Args of a resumed run: the checkpoint's, with this call's session options.

    ``given`` names the options set explicitly (None: those that differ from the
    defaults); an explicit option outside :data:`SESSION_FIELDS` that differs from
    the checkpoint's is an error."""
    if given is None:
        given = {f.name for f in dataclasses.fields(Args) if getattr(args, f.name) != f.default}
    meta = ckpt.read_meta(ckpt.checkpoint_file(args.resume))
    if meta["preset"] != preset:
        raise ValueError(
            f"--resume {args.resume}: the checkpoint is of preset {meta['preset']!r}, "
            f"not {preset!r}"
        )
    saved = args_from_dict(meta["args"])
    changes = {}
    for name in given:
        mine, theirs = getattr(args, name), getattr(saved, name)
        if name in SESSION_FIELDS:
            changes[name] = mine
        elif mine != theirs:
            raise ValueError(
                f"--resume continues a run with its saved options: --{name.replace('_', '-')} "
                f"is {theirs!r} in the checkpoint, not {mine!r} (start a new run to change it)"
            )
    changes["resume"] = args.resume
    if "out_dir" not in given:
        changes["out_dir"] = os.fspath(ckpt.checkpoint_file(args.resume).parent)
    return dataclasses.replace(saved, **changes)


def out_dir(preset: str, args: Args) -> Path:
    """Where a run of ``args`` writes (``--out-dir`` or the default)."""
    return Path(args.out_dir) if args.out_dir is not None else default_out_dir(preset, args)


def prepare(preset: str, args: Args, given: set[str] | None = None):
    """``(args, overrides, out_dir)`` of a run, checked before anything is built or
    written: ``jax.distributed`` initialised on a device backend under a
    multi-process launcher, a resumed run's options taken from its checkpoint
    (:func:`resolve_resume`), the preset and overrides validated, and a fresh run
    refused where a checkpoint already exists."""
    from mjmarl.engine.registry import make_task

    if args.backend in supporting("pure"):  # a device backend: maybe several hosts
        md.maybe_init_distributed()
    if args.resume is not None:
        args = resolve_resume(preset, args, given)
    overrides = parse_overrides(args.set)
    make_task(preset, **overrides)  # clear errors before anything is built or written
    if args.curriculum is not None:
        cur = curriculum.load(args.curriculum)
        curriculum.check(cur, preset, overrides, centralised=args.algo != "ippo")
    out = out_dir(preset, args)
    ckpt_path = out / ckpt.CHECKPOINT_NAME
    if args.resume is None and ckpt_path.exists():
        raise ValueError(
            f"{ckpt_path} exists: continue that run with --resume {out}, or choose "
            "another --out-dir"
        )
    return args, overrides, out


def train(
    preset: str,
    args: Args,
    given: set[str] | None = None,
    *,
    progress_fn: ProgressFn | None = None,
) -> TrainResult:
    """Train (or, with ``args.resume``, continue) a run of ``args`` on ``preset``.

    ``progress_fn(step, metrics)`` gets every update's metrics (mean over seeds;
    ``seedK/...`` per seed when K > 1) at ``step`` env steps per seed.  A resumed
    run takes its options from the checkpoint (:func:`resolve_resume`).  With
    ``backend="mjx"`` under a multi-process launcher ``jax.distributed`` is
    initialised first; every process runs the same updates, process 0 writes.
    """
    args, overrides, out = prepare(preset, args, given)
    primary = md.is_primary()
    ckpt_path = out / ckpt.CHECKPOINT_NAME
    if primary:
        out.mkdir(parents=True, exist_ok=True)
    report = progress_fn if (progress_fn is not None and primary) else (lambda step, m: None)

    t0 = time.monotonic()
    cur = curriculum.load(args.curriculum) if args.curriculum is not None else None
    progress = curriculum.Progress()
    if args.resume is not None and cur is not None:
        progress = _saved_progress(ckpt.read_meta(ckpt.checkpoint_file(args.resume)), cur)
    runner = _runner(preset, args, overrides, cur, progress.stage)
    ts, carry = runner.init()
    previous_wall = 0.0
    if args.resume is not None:
        ts, carry, meta = ckpt.restore(ckpt.checkpoint_file(args.resume), runner, ts, carry)
        previous_wall = float(meta.get("wall_time", 0.0))
    start = int(md.to_host(ts.update)[0])
    num_updates = args.num_updates
    steps_per_update = args.num_envs * args.num_steps  # per seed

    def extra():  # what a checkpoint saves of the curriculum
        if cur is None:
            return None
        return {"curriculum": {**cur.as_dict(), "progress": progress.as_dict()}}

    from tqdm.auto import tqdm

    t_first = t_last = 0.0  # end of the first and of the last update of this invocation
    sps = 0.0
    out_of_time = False
    done_here = 0
    bar = tqdm(
        total=num_updates, initial=start, disable=not (args.progress and primary),
        unit="update", desc=f"{args.algo} {preset}",
    )  # fmt: skip
    u = start
    while u < num_updates:
        t_u = time.monotonic()
        ts, carry, m = runner.update(ts, carry)
        m = md.to_host(m)
        u += 1
        done_here += 1
        now = t_last = time.monotonic()
        if done_here == 1:
            t_first = now
        sps = runner.k * steps_per_update / max(now - t_u, 1e-9)
        step = u * steps_per_update
        values = update_metrics(m, sps, previous_wall + now - t0, runner.k)
        promoted = False
        if cur is not None:
            values["curriculum/stage"] = float(progress.stage)
            values["curriculum/stage_steps"] = float(step - progress.stage_start)
            ret = values.get("charts/task_return", values.get("charts/episode_return"))
            new = curriculum.advance(cur, progress, step, ret)
            promoted, progress = new.stage != progress.stage, new
        report(step, values)
        if promoted and u < num_updates:  # the next stage's envs; the train state carries on
            runner = _runner(preset, args, overrides, cur, progress.stage)
            _, carry = runner.init()
            ts, carry = runner.commit(ts, carry)
            bar.set_description(f"{args.algo} {preset} [{cur.name(progress.stage)}]")
        bar.update(1)
        bar.set_postfix(ret=f"{m['charts/episode_return'].mean():.3f}", sps=f"{sps:.0f}")
        out_of_time = bool(args.time_limit and now - t0 >= args.time_limit)
        out_of_time = md.broadcast_flag(out_of_time)  # multi-host: process 0's clock decides
        stop = out_of_time or bool(args.stop_after and done_here >= args.stop_after)
        if u < num_updates and args.checkpoint_every and u % args.checkpoint_every == 0:
            ckpt.save(ckpt_path, runner, ts, carry, previous_wall + now - t0, extra())
        if stop:
            break
    bar.close()
    wall = time.monotonic() - t0
    ckpt.save(ckpt_path, runner, ts, carry, previous_wall + wall, extra())
    if done_here > 1:  # the first update compiles: leave it out
        sps = runner.k * steps_per_update * (done_here - 1) / (t_last - t_first)
    finished = u >= num_updates
    return TrainResult(
        out, ckpt_path, u, finished, out_of_time, wall, sps, ts, runner, cur,
        progress if cur is not None else None,
    )  # fmt: skip


def _runner(preset: str, args: Args, overrides: dict, cur, stage: int) -> Runner:
    """The runner of curriculum stage ``stage`` (without a curriculum: of the preset).

    Every stage's agent-specific critic columns are the target's, so that the
    critic's input means the same in every stage."""
    if cur is None:
        return Runner(preset, args, overrides)
    from mjmarl.engine.registry import make_task

    target = make_task(preset, **overrides) if args.critic_input == "agent-specific" else None
    return Runner(preset, args, cur.overrides(stage, overrides), critic_task=target)


def _saved_progress(meta: dict, cur) -> curriculum.Progress:
    """The curriculum progress of a checkpoint, checking that it used the same stages."""
    import json

    saved = meta.get("curriculum")
    if saved is None:
        raise ValueError("--resume: the checkpoint was trained without --curriculum")
    now = json.loads(json.dumps(cur.as_dict()["stages"]))
    if saved["stages"] != now:
        raise ValueError(
            f"--resume: the stages of {cur.path} differ from those the checkpoint was "
            "trained with (the curriculum file changed)"
        )
    return curriculum.Progress.from_dict(saved["progress"])


def update_metrics(m: dict, sps: float, wall: float, k: int) -> dict[str, float]:
    """The logged values of one update's (K,) metrics: means over seeds, and per seed."""
    values = {}
    for name, v in m.items():
        per_group = name.startswith(("return/", "task_return/"))  # agent groups' returns
        if per_group or name in ("charts/episode_return", "charts/task_return"):
            has = m["charts/episodes"] > 0
            if has.any():
                values[name] = float(v[has].mean())
            if k > 1:
                short = name if per_group else name.split("/")[1]
                values.update({f"seed{i}/{short}": float(v[i]) for i in range(k) if has[i]})
        else:
            values[name] = float(np.mean(v))
    values["perf/env_steps_per_s"] = sps
    values["perf/wall_time"] = wall
    return values


__all__ = ["EnvCarry", "TrainResult", "default_out_dir", "prepare", "resolve_resume", "train"]

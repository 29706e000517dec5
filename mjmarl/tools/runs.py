"""Training runs: one run folder for every algorithm (``mjmarl train PRESET --algo ALGO``).

:func:`train` runs an algorithm of :data:`ALGORITHMS` (its trainer in
:mod:`mjmarl.algos` knows nothing of files other than its checkpoint) and
builds the folder around it: ``metrics.jsonl`` / ``metrics.rrd`` (the
trainer's progress callback), ``checkpoint.*`` (the trainer's own format), the
final deterministic evaluation (:func:`mjmarl.evaluate.evaluate` on the
episodes of seed ``seed + EVAL_SEED_OFFSET``), ``summary.json``, and
``policy.mp4`` + ``eval.rrd`` (:func:`mjmarl.viz.record.record`).  Any such folder
drives ``mjmarl eval|record --policy RUN_DIR`` (:mod:`mjmarl.policies`).
"""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from mjmarl.algos import options
from mjmarl.algos.common import eval_seed
from mjmarl.engine import multidevice as md
from mjmarl.evaluate import RandomPolicy, evaluate

METRICS_NAME = "metrics.jsonl"
SUMMARY_NAME = "summary.json"
VIDEO_NAME = "policy.mp4"
RECORDING_NAME = "eval.rrd"


@dataclasses.dataclass(frozen=True)
class Session:
    """What the orchestrator reads of an algorithm's options."""

    out: Path
    seed: int
    overrides: dict
    eval_episodes: int
    record_episodes: int
    video: bool  # policy.mp4 and eval.rrd
    rerun: bool  # metrics.rrd
    progress: bool
    threads: int | None
    resume_step: int | None = None  # a resumed run: the checkpoint's step


@dataclasses.dataclass
class Outcome:
    """What an algorithm's adapter hands back after training."""

    checkpoint: Path
    finished: bool
    evaluate: bool  # run the final evaluation (and the recording)
    policies: list  # one deterministic policy per trained seed
    step: int  # metrics step of the end of training
    summary: dict  # the algorithm's part of summary.json
    result: Any  # the trainer's own result
    final_returns: np.ndarray | None = None  # (K, E), when the trainer evaluated at the end
    eval_env: Any = None  # an env the final evaluation may run on (else a fresh CPU env)


@dataclasses.dataclass(frozen=True)
class Algorithm:
    """An entry of :data:`ALGORITHMS`."""

    name: str
    help: str
    table: str  # the preset TOML's [train.<table>] holds its defaults
    options: Callable[[], type]  # its options dataclass (imports the trainer)
    description: str
    prepare: Callable  # (preset, args, given) -> (args, Session): checks before any file
    run: Callable  # (preset, args, given, progress_fn, eval_fn, log) -> Outcome
    random_baseline: bool = False  # log a random policy's return at step 0


@dataclasses.dataclass(frozen=True)
class RunResult:
    """What :func:`train` wrote."""

    out_dir: Path
    checkpoint: Path
    finished: bool
    eval_returns: np.ndarray | None  # (K, E) team returns of the final evaluation
    summary: dict
    result: Any  # the trainer's own result (e.g. the final train state)


# ------------------------------------------------------------------ PPO family (JAX)
def _ppo_options():
    from mjmarl.algos.ppo.args import Args

    return Args


def _ppo_prepare(preset, args, given):
    from mjmarl.algos.ppo import checkpoint as ckpt
    from mjmarl.algos.ppo.train import prepare

    args, overrides, out = prepare(preset, args, given)
    resume_step = None
    if args.resume is not None:
        resume_step = int(ckpt.read_meta(ckpt.checkpoint_file(args.resume))["env_steps"])
    session = Session(
        out, args.seed, overrides, args.eval_episodes, 1, args.video, args.rerun,
        args.progress, args.threads, resume_step,
    )  # fmt: skip
    return args, session


def _ppo_run(preset, args, given, progress_fn, eval_fn, log) -> Outcome:
    import jax

    from mjmarl.algos.ppo import checkpoint as ckpt
    from mjmarl.algos.ppo.train import train
    from mjmarl.config import parse_overrides

    r = train(preset, args, given, progress_fn=progress_fn)
    runner = r.runner
    a = runner.args
    summary = {
        "backend": a.backend,
        "seeds": list(range(a.seed, a.seed + a.num_seeds)),
        "updates": r.updates,
        "env_steps_per_seed": r.env_steps_per_seed,
        "wall_time_s": r.wall_time,
        "env_steps_per_s": r.env_steps_per_s,
        # reward-shaping terms trained on; the evaluation ran without them
        "shaping_terms": list(runner.setup.shaping_terms),
        "device": md.device_kind(jax.devices()[0]),
        **ckpt.provenance(runner),
    }
    evaluate_now = (r.finished or r.out_of_time) and md.is_primary()
    policies = [r.policy(i) for i in range(runner.k)] if evaluate_now else []
    # the training env serves when it has the episodes, runs on one device and is unshaped
    from mjmarl.engine.registry import evaluation_overrides

    same = evaluation_overrides(preset, runner.overrides) == runner.overrides
    same = same and runner.overrides == parse_overrides(a.set)  # a curriculum ends on its target
    env = runner.env if same and runner.mesh is None else None
    if r.curriculum is not None:
        cur, p = r.curriculum, r.progress
        summary["curriculum"] = {
            "file": cur.path,
            "stages": [s.name for s in cur.stages] + ["target"],
            "stage_reached": cur.name(p.stage),
            "promotion_steps": list(p.promotions),
        }
    return Outcome(
        r.checkpoint, r.finished, evaluate_now, policies, r.env_steps_per_seed, summary, r,
        eval_env=env,
    )  # fmt: skip


# ------------------------------------------------------------------ SB3 PPO
def _sb3_options():
    from mjmarl.algos.sb3_ppo import SB3PPOConfig

    return SB3PPOConfig


def _sb3_prepare(preset, cfg, given):
    from mjmarl.config import parse_overrides
    from mjmarl.engine.registry import make_task
    from mjmarl.wrappers.sb3 import require_sb3

    require_sb3("mjmarl train --algo sb3-ppo")
    overrides = parse_overrides(cfg.set)
    make_task(preset, **overrides)
    if cfg.out_dir is None:
        name = Path(preset).stem if preset.endswith(".toml") else preset
        cfg = dataclasses.replace(cfg, out_dir=f"runs/sb3-ppo-{name}-seed{cfg.seed}")
    session = Session(
        Path(cfg.out_dir), cfg.seed, overrides, cfg.eval_episodes, cfg.record_episodes,
        cfg.video, cfg.rerun, cfg.progress, cfg.threads,
    )  # fmt: skip
    return cfg, session


def _sb3_run(preset, cfg, given, progress_fn, eval_fn, log) -> Outcome:
    from mjmarl.algos import sb3_ppo
    from mjmarl.engine.registry import make_task

    r = sb3_ppo.train(preset, cfg, eval_fn=eval_fn, progress_fn=progress_fn, log=log)
    task = make_task(preset, **_overrides(cfg))
    env_steps = r.timesteps // r.n_agents
    summary = {
        "backend": "cpu",
        "seeds": [cfg.seed],
        "step_unit": "agent_steps",  # metrics steps count agent-steps (SB3 timesteps)
        "n_agents": r.n_agents,
        "agent_steps": r.timesteps,
        "env_steps_per_seed": env_steps,
        "wall_time_s": r.wall_time,
        "env_steps_per_s": env_steps / max(r.wall_time, 1e-9),
        "shaping_terms": list(task.shaping_terms),
        "best_team_return": r.best_team_return,
        "best_checkpoint": None if r.best is None else r.best.name,
        **r.info,
        "overrides": _overrides(cfg),
        "args": options_dict(r.config),
        "versions": sb3_ppo.versions(),
    }
    final = None if r.final_returns is None else r.final_returns[None]
    return Outcome(r.checkpoint, True, True, [r.policy], r.timesteps, summary, r, final)


def _overrides(args) -> dict:
    from mjmarl.config import parse_overrides

    return parse_overrides(args.set)


def options_dict(args) -> dict:
    """An options dataclass as JSON-ready values."""
    import json

    return json.loads(json.dumps(dataclasses.asdict(args), default=list))


#: the algorithms of ``mjmarl train --algo``; a new one adds an entry here
ALGORITHMS: dict[str, Algorithm] = {
    "mappo": Algorithm(
        "mappo", "JAX PPO, shared actor, centralised critic (global state + agent id)",
        "mappo", _ppo_options, "Train JAX MAPPO (shared actor) on an mjmarl preset.",
        _ppo_prepare, _ppo_run,
    ),
    "ippo": Algorithm(
        "ippo", "JAX PPO, shared actor, critic on each agent's own observation",
        "ippo", _ppo_options, "Train JAX IPPO (shared actor) on an mjmarl preset.",
        _ppo_prepare, _ppo_run,
    ),
    "cppo-cfb": Algorithm(
        "cppo-cfb", "JAX PPO, shared actor, centralised Q(s, u) critic, counterfactual baseline",
        "cppo-cfb", _ppo_options,
        "Train JAX CPPO-CFB (shared actor; each agent's advantage against the expectation "
        "over its own actions, the others' fixed) on an mjmarl preset.",
        _ppo_prepare, _ppo_run,
    ),
    "sb3-ppo": Algorithm(
        "sb3-ppo", "Stable-Baselines3 PPO, one policy shared by every agent (torch)",
        "sb3", _sb3_options,
        "Shared-parameter PPO (Stable-Baselines3): one policy for all agents.",
        _sb3_prepare, _sb3_run, random_baseline=True,
    ),
}  # fmt: skip


def algorithm(name: str) -> Algorithm:
    """The :data:`ALGORITHMS` entry ``name``, or ValueError naming the choices."""
    if name not in ALGORITHMS:
        from mjmarl.config import suggest

        raise ValueError(
            f"unknown algorithm {name!r}; choose one of {tuple(ALGORITHMS)}."
            f"{suggest(name, ALGORITHMS)}"
        )
    return ALGORITHMS[name]


def algorithms_help() -> str:
    """The algorithms and how to list their flags (``mjmarl train --help``)."""
    lines = ["algorithms (--algo):"]
    w = max(len(name) for name in ALGORITHMS)
    lines += [f"  {a.name:<{w}}  {a.help}" for a in ALGORITHMS.values()]
    lines.append("flags of one: mjmarl train PRESET --algo ALGO -h")
    return "\n".join(lines)


# ------------------------------------------------------------------ arguments
def algo_from_argv(algo: str, argv: list[str]) -> tuple[str, list[str]]:
    """``--algo X`` / ``--algo=X`` inside ``argv`` wins over ``algo``; returns the rest."""
    rest, i = [], 0
    while i < len(argv):
        a = argv[i]
        if a == "--algo" and i + 1 < len(argv):
            algo = argv[i + 1]
            i += 2
            continue
        if a.startswith("--algo="):
            algo = a.split("=", 1)[1]
        else:
            rest.append(a)
        i += 1
    return algo, rest


def parse_args(algo: str, preset: str, argv: list[str], prog: str | None = None):
    """``(options, names given)`` of ``algo`` on ``preset`` from ``argv``.

    Defaults come from the dataclass, then the preset's ``[train.<table>]``;
    flags override both.  ``-h`` prints the help and raises ``SystemExit(0)``."""
    spec = algorithm(algo)
    cls = spec.options()
    defaults = options.preset_defaults(cls, preset, spec.table)
    fields = {f.name for f in dataclasses.fields(cls)}
    if "algo" in fields:
        defaults.setdefault("algo", algo)
    prog = prog or f"mjmarl train {preset} --algo {algo}"
    name = Path(preset).stem if preset.endswith(".toml") else preset
    args, given = options.parse(
        cls, argv, prog, spec.description, defaults, help_vars={"algo": algo, "preset": name}
    )
    if "algo" in fields:
        given = given | {"algo"}
    return args, given


# ------------------------------------------------------------------ the run
class _NullLogger:
    """The metrics logger of a multi-host run's non-zero processes: writes nothing."""

    def log(self, step: int, values: dict) -> None:
        pass

    def close(self, ok: bool = True) -> None:
        pass


def train(
    algo: str,
    preset: str,
    args,
    given: set[str] | None = None,
    log: Callable[[str], None] | None = None,
) -> RunResult:
    """Train ``algo`` with options ``args`` on ``preset`` and write its run folder."""
    from mjmarl.engine import make_batch
    from mjmarl.engine.registry import evaluation_overrides
    from mjmarl.util.atomic import write_json
    from mjmarl.viz.metrics import MetricsLogger, read_lines

    spec = algorithm(algo)
    say = log or (lambda s: None)
    args, s = spec.prepare(preset, args, given)
    primary = md.is_primary()
    old_lines = read_lines(s.out / METRICS_NAME, s.resume_step) if s.resume_step else []
    logger = _NullLogger()
    if primary:
        s.out.mkdir(parents=True, exist_ok=True)
        logger = MetricsLogger(s.out / METRICS_NAME, rerun=s.rerun)
    extra = evaluation_overrides(preset, s.overrides)  # evaluations run without shaping
    seed = eval_seed(s.seed)
    envs: dict[str, Any] = {}
    baseline: dict[str, float] = {}

    def eval_env():
        if "eval" not in envs:
            envs["eval"] = make_batch(preset, s.eval_episodes, threads=s.threads, **extra)
        return envs["eval"]

    def eval_fn(policy, step: int) -> np.ndarray:
        return evaluate(eval_env(), policy, s.eval_episodes, seed=seed).returns

    try:
        for line in old_lines:  # a resumed run keeps the lines up to its checkpoint
            step = line.pop("step")
            line.pop("time", None)
            if line:
                logger.log(step, line)
        if spec.random_baseline:
            rand = eval_fn(RandomPolicy(eval_env(), s.seed), 0)
            logger.log(0, {
                "baseline/random_team_return": float(rand.mean()),
                "baseline/random_team_return_std": float(rand.std()),
            })  # fmt: skip
            baseline["random_team_return"] = float(rand.mean())
            say(f"random policy: team return {rand.mean():.3f}")
        out = spec.run(preset, args, given, logger.log, eval_fn, say)
        returns = out.final_returns
        group_eval: dict[str, float] = {}
        if returns is None and out.evaluate:
            env = out.eval_env
            if env is None or env.num_envs < s.eval_episodes:
                env = eval_env()
            results = [evaluate(env, p, s.eval_episodes, seed=seed) for p in out.policies]
            returns = np.stack([e.returns for e in results])
            # tasks of several agent groups: each group's part, mean over seeds and episodes
            group_eval = {
                g: float(np.mean([e.group_returns[g] for e in results]))
                for g in results[0].group_returns
            }
            logger.log(out.step, {
                "eval/team_return": float(returns.mean()),
                **{f"eval/return/{g}": v for g, v in group_eval.items()},
            })  # fmt: skip
        if out.evaluate and out.policies and s.video and s.record_episodes:
            env1 = make_batch(preset, 1, threads=1, **extra)
            _record(env1, out.policies[0], s, seed, say)
        logger.close()
    except BaseException:
        logger.close(ok=False)
        raise
    summary = {
        "preset": preset,
        "algo": algo,
        "checkpoint": out.checkpoint.name,
        "finished": out.finished,
        **out.summary,
        **baseline,
    }
    if returns is not None:
        summary["eval_team_return_mean"] = float(returns.mean())
        summary["eval_team_return_per_seed"] = returns.mean(-1).tolist()
        for g, v in group_eval.items():
            summary[f"eval_return_mean/{g}"] = v
    if primary:
        write_json(s.out / SUMMARY_NAME, summary)
    return RunResult(s.out, out.checkpoint, out.finished, returns, summary, out.result)


def _record(env, policy, s: Session, seed: int, say) -> None:
    """``policy.mp4`` and ``eval.rrd`` of the first evaluation episodes; without a GL
    context, the Rerun recording only."""
    from mjmarl.viz.record import record

    kw = dict(seed=seed, progress=s.progress)
    rrd = s.out / RECORDING_NAME
    try:
        record(env, policy, s.record_episodes, video=s.out / VIDEO_NAME, rerun=rrd, **kw)
    except RuntimeError as e:  # offscreen rendering unavailable
        say(f"warning: no video recorded ({e}); writing the Rerun recording only")
        record(env, policy, s.record_episodes, rerun=rrd, **kw)


# ------------------------------------------------------------------ command line
def report(r: RunResult) -> None:
    """Print what a run did (process 0 of a multi-host run only)."""
    if not md.is_primary():
        return
    s = r.summary
    status = "finished" if r.finished else "stopped; continue with --resume"
    if "updates" in s and not r.finished:
        status = f"stopped at update {s['updates']}; continue with --resume"
    print(f"{status}: {r.out_dir}")
    print(f"  wall time {s['wall_time_s']:.1f} s, {s['env_steps_per_s']:.0f} env-steps/s")
    if r.eval_returns is not None:
        per_seed = ", ".join(f"{x:.3f}" for x in r.eval_returns.mean(-1))
        print(f"  eval team return {r.eval_returns.mean():.3f} (per seed: {per_seed})")
    groups = {k.split("/", 1)[1]: v for k, v in s.items() if k.startswith("eval_return_mean/")}
    if groups:  # a task of several agent groups
        print("  eval return per group: " + ", ".join(f"{g} {v:.3f}" for g, v in groups.items()))
    print(f"  checkpoint {r.checkpoint}")


def main(algo: str, preset: str, argv: list[str], prog: str | None = None) -> int:
    """``mjmarl train PRESET --algo ALGO [options]``: parse, train, report.

    Returns 0, or 2 after printing the error (unknown algorithm, option, preset,
    a bad value, a missing optional dependency)."""
    try:
        algo, argv = algo_from_argv(algo, list(argv))
        try:
            args, given = parse_args(algo, preset, argv, prog)
        except SystemExit as e:  # -h
            return int(e.code or 0)
        report(train(algo, preset, args, given, log=print))
    except (ValueError, OSError, ImportError) as e:
        print(f"mjmarl train: error: {e}", file=sys.stderr)
        return 2
    return 0


def script_main(algo: str, argv: list[str], script: str) -> int:
    """``python training/SCRIPT PRESET [options]`` (the options of ``mjmarl train``)."""
    if not argv or argv[0].startswith("-"):
        print(f"usage: {script} PRESET [options]   (PRESET -h lists the options)")
        return 0 if argv[:1] in (["-h"], ["--help"]) else 2
    return main(algo, argv[0], argv[1:], prog=f"{script} {argv[0]}")

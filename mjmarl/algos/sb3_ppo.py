"""Shared-parameter PPO with Stable-Baselines3 on the batched CPU core.

``mjmarl train PRESET --algo sb3-ppo [options]`` and
``python training/train_sb3_ppo.py PRESET [options]`` call :func:`main`, which
calls :func:`train`:

- the training env is :class:`mjmarl.wrappers.sb3.MjMarlVecEnv` (one SB3 slot
  per agent of ``num_envs`` batched envs, so one policy is shared by all
  agents) under ``VecMonitor`` and, by default, ``VecNormalize`` (observations
  and rewards);
- every ``eval_every`` agent-steps (SB3 timesteps: one per slot and step) the
  deterministic policy plays one episode in each of ``eval_episodes`` envs
  with fixed seeds (``seed + 10_000``); their mean team return (sum over
  agents) and its std, the mean per-agent training return of VecMonitor, the
  throughput and SB3's last training losses are logged through
  :class:`mjmarl.metrics.MetricsLogger` to ``<out>/metrics.jsonl`` and
  ``<out>/metrics.rrd``; a random policy's team return on the same episodes is
  logged once at step 0 (``baseline/random_team_return``);
- checkpoints ``<out>/checkpoint.zip`` (every ``checkpoint_every`` agent-steps,
  replaced), ``<out>/best.zip`` (best evaluation so far) and
  ``<out>/final.zip`` (end of training) are SB3 ``.zip`` files written
  atomically (temporary name, then ``os.replace``);
- at the end, ``record_episodes`` episodes of the trained policy are recorded
  with :func:`mjmarl.record.record` to ``<out>/policy.mp4`` and
  ``<out>/policy.rrd``.

**Checkpoints.**  Besides SB3's own entries, each checkpoint zip holds
``mjmarl.json``: the format tag, algorithm, preset, config overrides, the full
task config, observation shape, action space, observation-normalization
statistics (the ``VecNormalize`` mean/var/epsilon/clip at save time), the
number of timesteps and the versions of mjmarl, MuJoCo, JAX, NumPy,
Stable-Baselines3, torch and Python.  A copy is written next to it as a JSON
sidecar (``final.json`` for ``final.zip``, informational: loading reads the
copy inside the zip, so the two can never disagree).
:func:`load_sb3_policy` turns a checkpoint into a policy callable
``(state, obs) -> actions`` for :mod:`mjmarl.record` / ``mjmarl eval`` and
refuses a checkpoint of another task, observation shape, action space or task
config (``strict``) with a ``ValueError``.

**Hyperparameters** (:class:`SB3PPOConfig`) default per task
(the ``[train.sb3]`` table of the preset's TOML); every field is a command-line option.  The picking
defaults are measured (``picking-2ag-easy``, seeds 0-5, 32 fixed eval episodes:
a team return of 0.72-0.98 out of 1.0 after 300k agent-steps, about a minute on
2 CPU cores; random 0.09-0.19); the delivery and
coverage defaults are untuned starting points sized for their sparser rewards
and larger teams.

Small MLPs on a few CPU cores train fastest with one torch thread (MuJoCo and
JAX use the others: on 2 cores, 2 torch threads made PPO 16x slower), so
:func:`train` sets ``torch.set_num_threads(torch_threads)`` (default 1) for the
process.

Stable-Baselines3 and torch are imported inside the functions that need them,
not when this module is imported.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time
import warnings
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ..wrappers.sb3 import require_sb3

FORMAT = "mjmarl-sb3-checkpoint/1"
META_NAME = "mjmarl.json"
EVAL_SEED_OFFSET = 10_000
#: config fields that may differ between a checkpoint and the env it drives (and
#: every reward-shaping field, see :func:`mjmarl.config.shaping_fields`)
TOLERATED_CONFIG_FIELDS = ("max_steps", "impl", "mjx_max_geom_pairs", "mjx_max_contacts")
_ALGOS = ("PPO", "A2C")


# ------------------------------------------------------------------ config
@dataclasses.dataclass(frozen=True)
class SB3PPOConfig:
    """Hyperparameters of :func:`train` (SB3 PPO names where they exist)."""

    num_envs: int = 16  # batched envs; SB3 sees num_envs * n_agents slots
    total_timesteps: int = 300_000  # agent-steps (one per slot per env step)
    n_steps: int = 128  # env steps per slot per rollout
    n_minibatches: int = 4  # batch_size = n_steps * slots / n_minibatches
    n_epochs: int = 10
    learning_rate: float = 3e-4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    net_arch: tuple[int, ...] = (64, 64)  # hidden layers of the policy and value MLPs
    normalize_obs: bool = True
    normalize_reward: bool = True
    eval_every: int = 0  # agent-steps between evaluations; 0 = total_timesteps / 10
    eval_episodes: int = 8
    checkpoint_every: int = 0  # agent-steps between checkpoint.zip saves; 0 = eval_every

    def validate(self) -> SB3PPOConfig:
        """``self`` with 0-defaults resolved, or ValueError naming the bad field."""
        ints_pos = ("num_envs", "total_timesteps", "n_steps", "n_minibatches", "n_epochs")
        for name in ints_pos + ("eval_episodes",):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"{name} must be a positive int, got {v!r}")
        for name in ("eval_every", "checkpoint_every"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 0:
                raise ValueError(f"{name} must be an int >= 0 (0 = default), got {v!r}")
        checks = {
            "learning_rate": lambda x: x > 0,
            "gamma": lambda x: 0 < x <= 1,
            "gae_lambda": lambda x: 0 <= x <= 1,
            "clip_range": lambda x: x > 0,
            "ent_coef": lambda x: x >= 0,
            "vf_coef": lambda x: x >= 0,
            "max_grad_norm": lambda x: x > 0,
        }
        for name, ok in checks.items():
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"{name} must be a finite number, got {v!r}")
            if not ok(v):
                raise ValueError(f"{name}={v!r} is out of range")
        arch = tuple(self.net_arch)
        if not arch or any(not isinstance(h, int) or isinstance(h, bool) or h < 1 for h in arch):
            raise ValueError(f"net_arch must be positive layer sizes, got {self.net_arch!r}")
        eval_every = self.eval_every or max(self.total_timesteps // 10, 1)
        return dataclasses.replace(
            self,
            net_arch=arch,
            eval_every=eval_every,
            checkpoint_every=self.checkpoint_every or eval_every,
        )


def default_config(preset: str) -> SB3PPOConfig:
    """:class:`SB3PPOConfig` with the preset's ``[train.sb3]`` table applied.

    An unknown key in that table raises ValueError naming the preset file."""
    from ..registry import get_preset

    p = get_preset(preset)
    table = dict(p.train.get("sb3", {}))
    fields = {f.name for f in dataclasses.fields(SB3PPOConfig)}
    for k in table:
        if k not in fields:
            from ..config import suggest

            raise ValueError(
                f"preset file {p.path}: unknown key {k!r} in [train.sb3].{suggest(k, fields)} "
                f"Valid keys: {', '.join(sorted(fields))}."
            )
    if "net_arch" in table:
        table["net_arch"] = tuple(table["net_arch"])
    return SB3PPOConfig(**table)


# ----------------------------------------------------------------- policies
@dataclasses.dataclass(frozen=True)
class ObsNorm:
    """VecNormalize's observation transform with frozen statistics."""

    mean: np.ndarray
    var: np.ndarray
    epsilon: float
    clip_obs: float

    def normalize_obs(self, obs: np.ndarray) -> np.ndarray:
        return np.clip(
            (obs - self.mean) / np.sqrt(self.var + self.epsilon), -self.clip_obs, self.clip_obs
        ).astype(np.float32)

    def as_dict(self) -> dict:
        return {
            "mean": self.mean.tolist(),
            "var": self.var.tolist(),
            "epsilon": float(self.epsilon),
            "clip_obs": float(self.clip_obs),
        }

    @staticmethod
    def from_dict(d: dict) -> ObsNorm:
        return ObsNorm(
            np.asarray(d["mean"], np.float64),
            np.asarray(d["var"], np.float64),
            float(d["epsilon"]),
            float(d["clip_obs"]),
        )

    @staticmethod
    def from_vecnormalize(vn) -> ObsNorm:
        return ObsNorm(
            np.array(vn.obs_rms.mean, np.float64),
            np.array(vn.obs_rms.var, np.float64),
            float(vn.epsilon),
            float(vn.clip_obs),
        )


class SB3Policy:
    """A policy ``(state, obs) -> actions`` over a BatchEnv from one SB3 model.

    ``obs`` (B, N, D) is flattened to the model's B * N slots (env-major, as in
    :mod:`mjmarl.wrappers.sb3`), normalized by ``obs_norm`` (an :class:`ObsNorm`
    or a live ``VecNormalize``; None: raw) and mapped to actions (B, N, A)
    float32, or (B, N) int32 for discrete presets.  ``deterministic`` takes the
    distribution's mode.
    """

    def __init__(self, model, obs_norm=None, deterministic: bool = True):
        from gymnasium import spaces

        self.model = model
        self.obs_norm = obs_norm
        self.deterministic = deterministic
        self.discrete = isinstance(model.action_space, spaces.Discrete)
        self.obs_dim = int(model.observation_space.shape[0])

    def __call__(self, state, obs) -> np.ndarray:
        o = np.asarray(obs, np.float32)
        if o.ndim != 3 or o.shape[-1] != self.obs_dim:
            raise ValueError(f"obs must have shape (B, N, {self.obs_dim}), got {o.shape}")
        b, n, d = o.shape
        flat = o.reshape(b * n, d)
        if self.obs_norm is not None:
            flat = self.obs_norm.normalize_obs(flat)
        actions, _ = self.model.predict(flat, deterministic=self.deterministic)
        if self.discrete:
            return np.asarray(actions).reshape(b, n).astype(np.int32)
        return np.asarray(actions).reshape(b, n, -1).astype(np.float32)


# --------------------------------------------------------------- checkpoints
def versions() -> dict[str, str]:
    """Versions of the packages a checkpoint depends on."""
    import platform

    import jax
    import mujoco
    import stable_baselines3
    import torch

    from .. import __version__

    return {
        "mjmarl": __version__,
        "mujoco": mujoco.__version__,
        "jax": jax.__version__,
        "numpy": np.__version__,
        "stable_baselines3": stable_baselines3.__version__,
        "torch": torch.__version__,
        "python": platform.python_version(),
    }


def _jsonable(x):
    return json.loads(json.dumps(x, default=list))


def task_signature(env) -> dict[str, Any]:
    """What a checkpoint records of its BatchEnv: task, config, spaces."""
    task = env.task
    if env.discrete:
        action = {"type": "discrete", "n": int(env.action_space.n)}
    else:
        action = {
            "type": "box",
            "low": env.action_space.low.tolist(),
            "high": env.action_space.high.tolist(),
        }
    return {
        "task": task.name,
        "n_agents": int(env.n_agents),
        "obs_shape": list(env.observation_space.shape),
        "action_space": action,
        "config": _jsonable(dataclasses.asdict(task.cfg)),
    }


def checkpoint_meta(
    model, env, preset: str | None, overrides: dict | None, obs_norm: ObsNorm | None
) -> dict[str, Any]:
    """The ``mjmarl.json`` of a checkpoint of ``model`` trained on BatchEnv ``env``."""
    algo = type(model).__name__
    if algo not in _ALGOS:
        raise ValueError(f"checkpoints support SB3 {_ALGOS}, got {algo}")
    return {
        "format": FORMAT,
        "algo": algo,
        "preset": preset,
        "overrides": _jsonable(dict(overrides or {})),
        **task_signature(env),
        "obs_norm": None if obs_norm is None else obs_norm.as_dict(),
        "num_timesteps": int(model.num_timesteps),
        "versions": versions(),
        "saved_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }


def save_checkpoint(model, path, meta: dict[str, Any]) -> Path:
    """Save ``model`` with ``meta`` inside as ``path`` (atomic) plus a JSON sidecar.

    The zip is complete before it replaces ``path``; an error leaves an older
    file at ``path`` untouched.  Returns the sidecar's path.
    """
    from ..atomic import atomic_path, write_text

    path = Path(path)
    if path.suffix != ".zip":
        raise ValueError(f"checkpoint paths must end in .zip, got {str(path)!r}")
    text = json.dumps(meta, indent=1, allow_nan=False)
    with atomic_path(path) as tmp:
        model.save(tmp)
        with zipfile.ZipFile(tmp, "a") as zf:
            zf.writestr(META_NAME, text)
    sidecar = path.with_suffix(".json")
    write_text(sidecar, text + "\n")
    return sidecar


def read_checkpoint_meta(path) -> dict[str, Any]:
    """The ``mjmarl.json`` inside checkpoint ``path``, or ValueError saying what is wrong."""
    p = os.fspath(path)
    if not os.path.isfile(p):
        raise ValueError(f"no such checkpoint file: {p!r}")
    try:
        with zipfile.ZipFile(p) as zf:
            names = zf.namelist()
            if META_NAME not in names and "data" not in names:
                raise ValueError(
                    f"{p!r} is not an SB3 checkpoint: a truncated file, or a zip of something "
                    "else (it has neither SB3's 'data' entry nor mjmarl's " + META_NAME + ")"
                )
            if META_NAME not in names:
                raise ValueError(
                    f"{p!r} is an SB3 model zip without {META_NAME}: not a checkpoint written "
                    "by mjmarl's sb3-ppo trainer (train with `mjmarl train PRESET --algo sb3-ppo`)"
                )
            missing = [n for n in ("data", "policy.pth") if n not in names]
            if missing:
                raise ValueError(f"{p!r} lacks the SB3 entries {missing}: not an SB3 checkpoint")
            meta = json.loads(zf.read(META_NAME).decode("utf-8"))
    except zipfile.BadZipFile as e:
        raise ValueError(
            f"{p!r} is not a readable checkpoint (truncated or not a zip file: {e})"
        ) from None
    except (OSError, EOFError, zipfile.LargeZipFile, UnicodeDecodeError) as e:
        raise ValueError(f"{p!r} could not be read as a checkpoint: {e}") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"{p!r}: its {META_NAME} is not valid JSON ({e})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        fmt = meta.get("format") if isinstance(meta, dict) else None
        raise ValueError(f"{p!r}: unknown checkpoint format {fmt!r} (this mjmarl reads {FORMAT})")
    return meta


def check_compatible(
    meta: dict[str, Any], env, *, preset: str | None = None, strict: bool = True, path=""
) -> None:
    """ValueError unless a checkpoint with ``meta`` can drive BatchEnv ``env``.

    The task, observation shape, agent count and action space must match;
    with ``strict`` the task config must too, except
    :data:`TOLERATED_CONFIG_FIELDS`.  ``preset``, when given, must be the
    checkpoint's preset.
    """
    src = meta.get("preset") or "?"
    what = f"checkpoint {os.fspath(path)!r} (preset {src!r}, overrides {meta.get('overrides')})"
    if preset is not None and meta.get("preset") not in (None, preset):
        raise ValueError(f"{what} was trained on preset {src!r}, not {preset!r}")
    sig = task_signature(env)
    if meta["task"] != sig["task"]:
        raise ValueError(f"{what} is for task {meta['task']!r}, but the env runs {sig['task']!r}")
    if list(meta["obs_shape"]) != sig["obs_shape"]:
        raise ValueError(
            f"{what} expects observations of shape {tuple(meta['obs_shape'])}, but the env's "
            f"are {tuple(sig['obs_shape'])}: a different preset or config"
        )
    if meta["n_agents"] != sig["n_agents"]:
        raise ValueError(f"{what} has {meta['n_agents']} agents, the env {sig['n_agents']}")
    if meta["action_space"] != sig["action_space"]:
        raise ValueError(
            f"{what} acts in {meta['action_space']}, the env in {sig['action_space']} "
            "(action_mode or speed limits differ)"
        )
    if strict:
        from ..config import shaping_fields
        from ..tasks import TASKS

        cfg, mine = meta["config"], sig["config"]
        tolerated = set(TOLERATED_CONFIG_FIELDS) | set(shaping_fields(TASKS[sig["task"]].Config))
        diff = [
            f"{k} (checkpoint {cfg.get(k)!r}, env {mine.get(k)!r})"
            for k in sorted(set(cfg) | set(mine))
            if k not in tolerated and cfg.get(k) != mine.get(k)
        ]
        if diff:
            raise ValueError(
                f"{what} was trained on a different task config: {'; '.join(diff)}. Use the "
                "same preset and overrides (or strict=False to load it anyway)"
            )


def load_sb3_policy(
    path, env, *, preset: str | None = None, strict: bool = True, deterministic: bool = True
) -> SB3Policy:
    """A deterministic policy callable ``(state, obs) -> actions`` from an SB3 checkpoint.

    ``env`` is the :class:`~mjmarl.engine.BatchEnv` the policy will drive (any
    ``num_envs``); see :func:`check_compatible` for what must match (a
    ``ValueError`` otherwise, as for a truncated or foreign file).  Version
    differences of mjmarl or MuJoCo only warn.
    """
    meta = read_checkpoint_meta(path)
    check_compatible(meta, env, preset=preset, strict=strict, path=path)
    now = versions()
    for k in ("mjmarl", "mujoco"):
        old = meta.get("versions", {}).get(k)
        if old != now[k]:
            warnings.warn(
                f"checkpoint {os.fspath(path)!r} was written with {k} {old}, this is {now[k]}",
                stacklevel=2,
            )
    require_sb3("loading an SB3 checkpoint")
    import stable_baselines3

    algo = meta.get("algo")
    if algo not in _ALGOS:
        raise ValueError(f"checkpoint {os.fspath(path)!r}: unsupported algorithm {algo!r}")
    try:
        model = getattr(stable_baselines3, algo).load(os.fspath(path), device="cpu")
    except (zipfile.BadZipFile, EOFError, RuntimeError, KeyError, ValueError) as e:
        raise ValueError(f"checkpoint {os.fspath(path)!r} could not be loaded: {e}") from None
    if tuple(model.observation_space.shape) != tuple(meta["obs_shape"]):
        raise ValueError(
            f"checkpoint {os.fspath(path)!r}: model observation shape "
            f"{model.observation_space.shape} disagrees with its metadata {meta['obs_shape']}"
        )
    norm = None if meta.get("obs_norm") is None else ObsNorm.from_dict(meta["obs_norm"])
    return SB3Policy(model, norm, deterministic=deterministic)


# ---------------------------------------------------------------- evaluation
def team_returns(env, policy: Callable, seed: int) -> np.ndarray:
    """(B,) team return of the first episode of each env of BatchEnv ``env`` under ``policy``.

    The episodes start from ``reset(seed_key(seed))``, so a seed gives the same
    episodes to every policy.
    """
    from ..engine import seed_key

    state, obs = env.reset(seed_key(seed))
    out = np.full(env.num_envs, np.nan)
    for _ in range(env.task.max_steps):
        state, obs, _, _, _, info = env.step(state, policy(state, obs))
        done = np.asarray(info["done"], bool)
        new = done & np.isnan(out)
        if new.any():
            out[new] = np.asarray(info["episode_return"])[new].sum(-1)
        if not np.isnan(out).any():
            break
    return out


# ------------------------------------------------------------------ training
@dataclasses.dataclass
class TrainResult:
    """What :func:`train` produced."""

    out: Path
    config: SB3PPOConfig
    timesteps: int
    wall_time: float  # seconds, training and evaluations (not the final recording)
    random_team_return: float  # mean over the eval episodes
    evals: list[tuple[int, float, float]]  # (timesteps, mean team return, std)
    final_team_return: float
    best_team_return: float
    checkpoint: Path  # final.zip
    best: Path | None
    video: str | None = None
    rerun: str | None = None


def _make_callback(ctx: dict):
    from stable_baselines3.common.callbacks import BaseCallback

    class _EvalCheckpoint(BaseCallback):
        """Evaluates, logs and saves on the trainer's schedule."""

        def __init__(self):
            super().__init__()
            self.next_eval = ctx["cfg"].eval_every
            self.next_ckpt = ctx["cfg"].checkpoint_every

        def _on_step(self) -> bool:
            t = self.num_timesteps
            if t >= self.next_eval:
                while self.next_eval <= t:
                    self.next_eval += ctx["cfg"].eval_every
                ctx["evaluate"](t)
            if t >= self.next_ckpt:
                while self.next_ckpt <= t:
                    self.next_ckpt += ctx["cfg"].checkpoint_every
                ctx["save"](ctx["out"] / "checkpoint.zip")
            return True

    return _EvalCheckpoint()


def train(
    preset: str,
    *,
    config: SB3PPOConfig | None = None,
    overrides: dict[str, Any] | None = None,
    out: str | os.PathLike = "runs/sb3-ppo",
    seed: int = 0,
    threads: int | None = None,
    torch_threads: int | None = 1,
    progress: bool = True,
    record_episodes: int = 1,
    video: bool = True,
    rerun: bool = True,
    log: Callable[[str], None] | None = print,
) -> TrainResult:
    """Train shared PPO on ``preset`` (see the module docs); everything goes to ``out``.

    ``config`` defaults to :func:`default_config` of the preset; ``overrides``
    replace task Config fields; ``threads`` is MuJoCo's thread count;
    ``torch_threads`` (None: leave torch alone) is set process-wide;
    ``record_episodes=0`` skips the final recording; ``log`` gets progress
    lines (None: silent).
    """
    require_sb3("sb3-ppo training")
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from ..engine import make_batch
    from ..metrics import MetricsLogger
    from ..policies import RandomPolicy
    from ..registry import evaluation_overrides
    from ..wrappers.sb3 import MjMarlVecEnv

    say = log or (lambda s: None)
    cfg = (config or default_config(preset)).validate()
    overrides = dict(overrides or {})
    if not isinstance(seed, int) or isinstance(seed, bool) or not 0 <= seed < 2**31:
        raise ValueError(f"seed must be an int in 0..2**31-1, got {seed!r}")
    if not isinstance(record_episodes, int) or record_episodes < 0:
        raise ValueError(f"record_episodes must be an int >= 0, got {record_episodes!r}")
    if torch_threads is not None:
        if not isinstance(torch_threads, int) or torch_threads < 1:
            raise ValueError(f"torch_threads must be a positive int, got {torch_threads!r}")
        torch.set_num_threads(torch_threads)
    core = make_batch(preset, cfg.num_envs, threads=threads, **overrides)  # validates overrides
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    # evaluations (and the recording) run without reward shaping: the task's own return
    eval_overrides = evaluation_overrides(preset, overrides)
    eval_env = make_batch(preset, cfg.eval_episodes, threads=threads, **eval_overrides)
    eval_seed = seed + EVAL_SEED_OFFSET
    n_slots = cfg.num_envs * core.n_agents
    rollout = cfg.n_steps * n_slots
    batch_size = max(rollout // cfg.n_minibatches, 1)
    from ..atomic import write_json

    run_info = {
        "algo": "sb3-ppo",
        "preset": preset,
        "overrides": _jsonable(overrides),
        "seed": seed,
        "config": _jsonable(dataclasses.asdict(cfg)),
        "slots": n_slots,
        "rollout": rollout,
        "batch_size": batch_size,
        "versions": versions(),
    }
    write_json(out / "run.json", run_info)

    base = MjMarlVecEnv(core, seed=seed)
    venv = VecMonitor(base)
    normalizer = None
    if cfg.normalize_obs or cfg.normalize_reward:
        venv = normalizer = VecNormalize(
            venv, norm_obs=cfg.normalize_obs, norm_reward=cfg.normalize_reward, gamma=cfg.gamma
        )
    model = PPO(
        "MlpPolicy",
        venv,
        learning_rate=cfg.learning_rate,
        n_steps=cfg.n_steps,
        batch_size=batch_size,
        n_epochs=cfg.n_epochs,
        gamma=cfg.gamma,
        gae_lambda=cfg.gae_lambda,
        clip_range=cfg.clip_range,
        ent_coef=cfg.ent_coef,
        vf_coef=cfg.vf_coef,
        max_grad_norm=cfg.max_grad_norm,
        policy_kwargs={"net_arch": list(cfg.net_arch)},
        seed=seed,
        device="cpu",
        verbose=0,
    )
    obs_norm_live = normalizer if cfg.normalize_obs else None
    policy = SB3Policy(model, obs_norm_live)

    def frozen_norm():
        return ObsNorm.from_vecnormalize(normalizer) if cfg.normalize_obs else None

    def save(path: Path) -> None:
        save_checkpoint(model, path, checkpoint_meta(model, core, preset, overrides, frozen_norm()))

    evals: list[tuple[int, float, float]] = []
    best = {"ret": -math.inf, "path": None}
    t0 = time.monotonic()
    metrics = MetricsLogger(out / "metrics.jsonl")
    ok = False
    try:
        rand = team_returns(eval_env, RandomPolicy(eval_env, seed), eval_seed)
        metrics.log(
            0,
            {
                "baseline/random_team_return": float(rand.mean()),
                "baseline/random_team_return_std": float(rand.std()),
            },
        )
        say(
            f"{preset}: sb3-ppo, {n_slots} slots ({cfg.num_envs} envs x {core.n_agents} agents), "
            f"{cfg.total_timesteps} agent-steps; random team return {rand.mean():.3f}"
        )

        def evaluate(step: int) -> float:
            rets = team_returns(eval_env, policy, eval_seed)
            mean, std = float(rets.mean()), float(rets.std())
            evals.append((int(step), mean, std))
            values: dict[str, float] = {
                "eval/team_return": mean,
                "eval/team_return_std": std,
                "time/agent_steps_per_s": step / max(time.monotonic() - t_learn, 1e-9),
            }
            if model.ep_info_buffer:
                values["train/agent_return"] = float(
                    np.mean([e["r"] for e in model.ep_info_buffer])
                )
                values["train/agent_episode_length"] = float(
                    np.mean([e["l"] for e in model.ep_info_buffer])
                )
            for k, v in model.logger.name_to_value.items():
                if k.startswith("train/") and isinstance(v, (int, float)) and math.isfinite(v):
                    values.setdefault(k, float(v))
            metrics.log(int(step), values)
            if mean > best["ret"]:
                best["ret"] = mean
                best["path"] = out / "best.zip"
                save(best["path"])
            say(f"  {step:>10} agent-steps: team return {mean:.3f} +- {std:.3f}")
            return mean

        ctx = {"cfg": cfg, "out": out, "evaluate": evaluate, "save": save}
        t_learn = time.monotonic()
        model.learn(cfg.total_timesteps, callback=_make_callback(ctx), progress_bar=progress)
        if not evals or evals[-1][0] != model.num_timesteps:
            evaluate(model.num_timesteps)
        final_path = out / "final.zip"
        save(final_path)
        ok = True
    finally:
        metrics.close(ok=ok)
        venv.close()
    wall = time.monotonic() - t0
    result = TrainResult(
        out=out,
        config=cfg,
        timesteps=int(model.num_timesteps),
        wall_time=wall,
        random_team_return=float(rand.mean()),
        evals=evals,
        final_team_return=evals[-1][1],
        best_team_return=best["ret"],
        checkpoint=final_path,
        best=best["path"],
    )
    say(
        f"trained {result.timesteps} agent-steps in {wall:.0f} s: team return "
        f"{result.final_team_return:.3f} (best {result.best_team_return:.3f}, random "
        f"{result.random_team_return:.3f}); checkpoint {final_path}"
    )
    if record_episodes and (video or rerun):
        trained = SB3Policy(model, frozen_norm())
        result.video, result.rerun = _record(
            preset,
            trained,
            record_episodes,
            out,
            eval_seed,
            eval_overrides,
            video,
            rerun,
            progress,
            say,
        )
    return result


def _record(preset, policy, episodes, out, seed, overrides, video, rerun, progress, say):
    """Record the trained policy; without a GL context, only the Rerun file."""
    from ..record import record

    vid = out / "policy.mp4" if video else None
    rrd = out / "policy.rrd" if rerun else None
    try:
        res = record(
            preset,
            policy,
            episodes,
            video=vid,
            rerun=rrd,
            seed=seed,
            progress=progress,
            **overrides,
        )
    except RuntimeError as e:  # offscreen rendering unavailable
        if rrd is None:
            say(f"warning: no video recorded: {e}")
            return None, None
        say(f"warning: no video recorded ({e}); writing the Rerun recording only")
        res = record(preset, policy, episodes, rerun=rrd, seed=seed, progress=progress, **overrides)
    team = res.episode_returns.sum(-1)
    say(
        f"recorded {len(team)} episode(s), team return {team.mean():.3f}: "
        + ", ".join(p for p in (res.video, res.rerun) if p)
    )
    return res.video, res.rerun


# ------------------------------------------------------------------- CLI
_HELP = {
    "num_envs": "batched envs (SB3 sees num_envs * n_agents slots)",
    "total_timesteps": "training length in agent-steps (one per agent per env step)",
    "n_steps": "env steps per slot per rollout",
    "n_minibatches": "minibatches per epoch (batch size = n_steps * slots / this)",
    "n_epochs": "PPO epochs per rollout",
    "learning_rate": "Adam learning rate",
    "gamma": "discount factor",
    "gae_lambda": "GAE lambda",
    "clip_range": "PPO clip range",
    "ent_coef": "entropy bonus coefficient",
    "vf_coef": "value loss coefficient",
    "max_grad_norm": "gradient clipping norm",
    "net_arch": "hidden layer sizes of the policy and value MLPs, e.g. 64,64",
    "normalize_obs": "VecNormalize observations (stored in the checkpoint)",
    "normalize_reward": "VecNormalize rewards (training only)",
    "eval_every": "agent-steps between evaluations (0: total / 10)",
    "eval_episodes": "episodes (one per env, fixed seeds) per evaluation",
    "checkpoint_every": "agent-steps between checkpoint.zip saves (0: eval_every)",
}


def _net_arch(text: str) -> tuple[int, ...]:
    try:
        arch = tuple(int(x) for x in text.replace(" ", "").split(",") if x)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected sizes like 64,64, got {text!r}") from None
    if not arch or min(arch) < 1:
        raise argparse.ArgumentTypeError(f"expected positive sizes like 64,64, got {text!r}")
    return arch


def build_parser(preset: str) -> argparse.ArgumentParser:
    """The options of ``mjmarl train PRESET --algo sb3-ppo`` (defaults of PRESET's task)."""
    defaults = default_config(preset)
    p = argparse.ArgumentParser(
        prog=f"mjmarl train {preset} --algo sb3-ppo",
        description="Shared-parameter PPO (Stable-Baselines3): one policy for all agents.",
    )
    p.add_argument(
        "--out-dir",
        "--out",
        dest="out",
        metavar="DIR",
        default=None,
        help=f"output directory (default: runs/sb3-ppo-{preset}-seed<seed>)",
    )
    p.add_argument(
        "--seed", type=int, default=0, help="seed of training, evaluation, recording (default: 0)"
    )
    p.add_argument(
        "--set",
        metavar="KEY=VALUE",
        action="append",
        default=[],
        help="task config override, e.g. --set max_steps=50 (values parsed as JSON)",
    )
    g = p.add_argument_group("hyperparameters (defaults of the preset's task)")
    for f in dataclasses.fields(SB3PPOConfig):
        flag = "--" + f.name.replace("_", "-")
        d = getattr(defaults, f.name)
        shown = ",".join(map(str, d)) if f.name == "net_arch" else d
        text = f"{_HELP[f.name]} (default: {shown})"
        if isinstance(d, bool):
            g.add_argument(flag, action=argparse.BooleanOptionalAction, default=d, help=text)
        elif f.name == "net_arch":
            g.add_argument(flag, type=_net_arch, default=d, metavar="H1,H2", help=text)
        else:
            g.add_argument(flag, type=type(d), default=d, metavar=f.name.upper(), help=text)
    r = p.add_argument_group("run")
    r.add_argument("--threads", type=int, default=None, help="MuJoCo threads (default: all CPUs)")
    r.add_argument(
        "--torch-threads",
        type=int,
        default=1,
        help="torch threads, set process-wide (default: 1, fastest for small MLPs)",
    )
    r.add_argument(
        "--record-episodes",
        type=int,
        default=2,
        help="episodes of the trained policy recorded at the end (default: 2; 0: none)",
    )
    r.add_argument("--no-video", action="store_true", help="no policy.mp4 at the end")
    r.add_argument("--no-rerun", action="store_true", help="no policy.rrd at the end")
    r.add_argument("--no-progress", action="store_true", help="no progress bars")
    return p


def main(preset: str, argv: list[str]) -> int:
    """``mjmarl train PRESET --algo sb3-ppo ARGV...``: parse, train, report; 0 on success."""
    from ..config import parse_overrides as _parse_overrides
    from ..registry import get_preset

    try:
        get_preset(preset)
    except ValueError as e:
        print(f"mjmarl train: error: {e}", file=sys.stderr)
        return 2
    args = build_parser(preset).parse_args(list(argv))
    try:
        require_sb3("mjmarl train --algo sb3-ppo")
    except ImportError as e:
        print(f"mjmarl train: error: {e}", file=sys.stderr)
        return 2
    try:
        cfg = SB3PPOConfig(
            **{f.name: getattr(args, f.name) for f in dataclasses.fields(SB3PPOConfig)}
        )
        res = train(
            preset,
            config=cfg,
            overrides=_parse_overrides(args.set),
            out=args.out or f"runs/sb3-ppo-{preset}-seed{args.seed}",
            seed=args.seed,
            threads=args.threads,
            torch_threads=args.torch_threads,
            progress=not args.no_progress,
            record_episodes=args.record_episodes,
            video=not args.no_video,
            rerun=not args.no_rerun,
        )
    except (ValueError, OSError) as e:
        print(f"mjmarl train: error: {e}", file=sys.stderr)
        return 2
    print(
        json.dumps(
            {
                "preset": preset,
                "timesteps": res.timesteps,
                "wall_time_s": round(res.wall_time, 1),
                "random_team_return": res.random_team_return,
                "final_team_return": res.final_team_return,
                "best_team_return": res.best_team_return,
                "checkpoint": os.fspath(res.checkpoint),
                "video": res.video,
                "rerun": res.rerun,
            }
        )
    )
    return 0

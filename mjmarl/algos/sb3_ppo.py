"""Shared-parameter PPO with Stable-Baselines3 (``mjmarl train PRESET --algo sb3-ppo``).

Every agent of ``num_envs`` batched envs is one SB3 slot
(:class:`mjmarl.wrappers.sb3.MjMarlVecEnv`), so one policy is shared by all
agents; ``VecMonitor`` and ``VecNormalize`` wrap it.  A task of several agent
groups (robots and drones) trains that one policy over the padded spaces
(``pad=True`` of the VecEnv: an agent sees its own entries then zeros, and only its
own action channels act); one policy per group is ``--algo mappo`` / ``ippo``.
:func:`train` evaluates through an ``eval_fn`` callback every ``eval_every`` agent-steps
(during rollouts, with the policy that collects them) and once on the final model, reports
metrics to ``progress_fn`` and writes ``checkpoint.zip`` (periodic and final)
and ``best.zip`` (best evaluation), SB3 zips with ``mjmarl.json`` inside.
Outputs, defaults per preset and checkpoints: ``docs/training.md``.
SB3 and torch are imported only inside the functions that need them.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
import warnings
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from mjmarl.algos import common
from mjmarl.engine.batch import STATE
from mjmarl.wrappers.sb3 import require_sb3

FORMAT = "mjmarl-sb3-checkpoint/1"
META_NAME = "mjmarl.json"
CHECKPOINT_NAME = "checkpoint.zip"
BEST_NAME = "best.zip"
#: config fields that may differ between a checkpoint and the env it drives (and
#: every reward-shaping field, see :func:`mjmarl.config.shaping_fields`)
TOLERATED_CONFIG_FIELDS = (
    "max_steps",
    "impl",
    "mjx_max_geom_pairs",
    "mjx_max_contacts",
    "warp_contacts",
)
_ALGOS = ("PPO", "A2C")


# ------------------------------------------------------------------ options
@dataclasses.dataclass(frozen=True)
class SB3PPOConfig:
    """Options of an sb3-ppo run (``mjmarl train PRESET --algo sb3-ppo -h``); the
    preset's ``[train.sb3]`` table replaces the defaults."""

    seed: int = 0
    """Seed of training, evaluation and recording."""
    set: tuple[str, ...] = ()
    """Preset config override KEY=VALUE (value parsed as JSON when possible); repeatable."""
    out_dir: str | None = dataclasses.field(default=None, metadata={"aliases": ("--out",)})
    """Output directory (default runs/<algo>-<preset>-seed<seed>)."""
    num_envs: int = 16
    """Batched envs (SB3 sees num_envs * n_agents slots)."""
    total_timesteps: int = 300_000
    """Training length in agent-steps (one per agent per env step)."""
    n_steps: int = 128
    """Env steps per slot per rollout."""
    n_minibatches: int = 4
    """Minibatches per epoch (batch size = n_steps * slots / this)."""
    n_epochs: int = 10
    """PPO epochs per rollout."""
    learning_rate: float = 3e-4
    """Adam learning rate."""
    gamma: float = 0.99
    """Discount factor."""
    gae_lambda: float = 0.95
    """GAE lambda."""
    clip_range: float = 0.2
    """PPO clip range."""
    ent_coef: float = 0.0
    """Entropy bonus coefficient."""
    vf_coef: float = 0.5
    """Value loss coefficient."""
    max_grad_norm: float = 0.5
    """Gradient clipping norm."""
    net_arch: tuple[int, ...] = (64, 64)
    """Hidden layer sizes of the policy and value MLPs, e.g. 64,64 (or 64 64)."""
    cnn_channels: tuple[int, ...] = (16, 32)
    """Camera envs: filters of each conv layer of the CNN per image entry."""
    cnn_kernel: int = 3
    """Camera envs: conv kernel size (odd)."""
    cnn_stride: int = 2
    """Camera envs: conv stride."""
    cnn_features: int = 64
    """Camera envs: features of each image entry's CNN (a ReLU linear layer)."""
    normalize_obs: bool = True
    """VecNormalize observations (the statistics are stored in the checkpoint)."""
    normalize_reward: bool = True
    """VecNormalize rewards (training only)."""
    eval_every: int = 0
    """Agent-steps between evaluations (0: total_timesteps / 10)."""
    eval_episodes: int = 8
    """Episodes (one per env, fixed seeds) per evaluation."""
    checkpoint_every: int = 0
    """Agent-steps between checkpoint.zip saves (0: eval_every)."""
    threads: int | None = None
    """MuJoCo threads (default: all CPUs)."""
    torch_threads: int = 1
    """Torch threads, set process-wide (1 is fastest for small MLPs next to MuJoCo)."""
    record_episodes: int = 2
    """Episodes of the trained policy recorded at the end (0: none)."""
    video: bool = True
    """At the end, record policy.mp4 of the trained policy."""
    rerun: bool = True
    """Write metrics.rrd and, at the end, eval.rrd (Rerun) beside the JSON lines and video."""
    progress: bool = True
    """Show progress bars."""

    def __post_init__(self):
        ints_pos = ("num_envs", "total_timesteps", "n_steps", "n_minibatches", "n_epochs")
        ints_pos += ("cnn_kernel", "cnn_stride", "cnn_features")
        for name in ints_pos + ("eval_episodes", "torch_threads"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"{name} must be a positive int, got {v!r}")
        for name in ("eval_every", "checkpoint_every", "record_episodes"):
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
        for name in ("net_arch", "cnn_channels"):
            arch = tuple(getattr(self, name))
            if not arch or any(
                not isinstance(h, int) or isinstance(h, bool) or h < 1 for h in arch
            ):
                raise ValueError(f"{name} must be positive layer sizes, got {arch!r}")
            object.__setattr__(self, name, arch)
        if self.cnn_kernel % 2 == 0:
            raise ValueError(f"cnn_kernel must be odd (padding kernel // 2), got {self.cnn_kernel}")
        if not isinstance(self.seed, int) or isinstance(self.seed, bool):
            raise ValueError(f"seed must be an int in 0..2**31-1, got {self.seed!r}")
        if not 0 <= self.seed < 2**31:
            raise ValueError(f"seed must be an int in 0..2**31-1, got {self.seed!r}")
        if self.threads is not None and self.threads < 1:
            raise ValueError(f"threads must be >= 1, got {self.threads}")
        object.__setattr__(self, "set", tuple(self.set))

    def validate(self) -> SB3PPOConfig:
        """``self`` with the 0-defaults of eval_every and checkpoint_every resolved."""
        eval_every = self.eval_every or max(self.total_timesteps // 10, 1)
        return dataclasses.replace(
            self, eval_every=eval_every, checkpoint_every=self.checkpoint_every or eval_every
        )


DESCRIPTION = "Shared-parameter PPO (Stable-Baselines3): one policy for all agents."


def default_config(preset: str) -> SB3PPOConfig:
    """:class:`SB3PPOConfig` with the preset's ``[train.sb3]`` table applied.

    An unknown key in that table raises ValueError naming the preset file."""
    from mjmarl.algos.options import preset_defaults

    return SB3PPOConfig(**preset_defaults(SB3PPOConfig, preset, "sb3"))


# ----------------------------------------------------------------- policies
# ----------------------------------------------------------------- policies
@dataclasses.dataclass(frozen=True)
class ObsNorm:
    """VecNormalize's observation transform with frozen statistics (of the state
    vector; a camera env's dict observation has its ``"state"`` entry normalised and
    its images passed through, as ``VecNormalize(norm_obs_keys=["state"])`` does)."""

    mean: np.ndarray
    var: np.ndarray
    epsilon: float
    clip_obs: float

    def normalize_obs(self, obs):
        if isinstance(obs, dict):
            return {**obs, STATE: self.normalize_obs(obs[STATE])}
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
        rms = vn.obs_rms[STATE] if isinstance(vn.obs_rms, dict) else vn.obs_rms
        return ObsNorm(
            np.array(rms.mean, np.float64),
            np.array(rms.var, np.float64),
            float(vn.epsilon),
            float(vn.clip_obs),
        )


class SB3Policy:
    """A policy ``(state, obs) -> actions`` over a BatchEnv from one SB3 model.

    ``obs`` (B, N, D) is flattened to the model's B * N slots (env-major, as in
    :mod:`mjmarl.wrappers.sb3`), normalized by ``obs_norm`` (an :class:`ObsNorm`
    or a live ``VecNormalize``; None: raw) and mapped to actions (B, N, A)
    float32, or (B, N) int32 for discrete presets.  A camera env's ``obs`` is its
    dict (``"state"`` (B, N, D) and the images (B, N, H, W, C)), the model's a
    ``MultiInputPolicy``.  ``deterministic`` takes the distribution's mode.
    """

    def __init__(self, model, obs_norm=None, deterministic: bool = True):
        self.model = model
        self.obs_norm = obs_norm
        self.deterministic = deterministic
        self.discrete = isinstance(model.action_space, spaces.Discrete)
        space = model.observation_space
        #: the image entries of the model's dict observations (empty: a vector)
        dict_obs = isinstance(space, spaces.Dict)
        self.image_keys = tuple(k for k in space.spaces if k != STATE) if dict_obs else ()
        vec = space[STATE] if self.image_keys else space
        self.obs_dim = int(vec.shape[0])

    def __call__(self, state, obs) -> np.ndarray:
        if self.image_keys and not isinstance(obs, dict):
            raise ValueError(
                f"this policy reads camera images {list(self.image_keys)}: obs must be the "
                f"camera env's dict, got {type(obs).__name__}"
            )
        images = {}
        if isinstance(obs, dict):
            missing = [k for k in (STATE, *self.image_keys) if k not in obs]
            if missing:
                raise ValueError(f"obs lacks the entries {missing} this policy reads")
            images = {k: np.asarray(obs[k]) for k in self.image_keys}
            obs = obs[STATE]
        o = np.asarray(obs, np.float32)
        if o.ndim != 3 or o.shape[-1] != self.obs_dim:
            raise ValueError(f"obs must have shape (B, N, {self.obs_dim}), got {o.shape}")
        b, n, d = o.shape
        flat = o.reshape(b * n, d)
        if images:
            flat = {STATE: flat} | {k: v.reshape((b * n,) + v.shape[2:]) for k, v in images.items()}
        if self.obs_norm is not None:
            flat = self.obs_norm.normalize_obs(flat)
        actions, _ = self.model.predict(flat, deterministic=self.deterministic)
        if self.discrete:
            return np.asarray(actions).reshape(b, n).astype(np.int32)
        return np.asarray(actions).reshape(b, n, -1).astype(np.float32)


# --------------------------------------------------------------- checkpoints
def versions() -> dict[str, str]:
    """Versions of the packages a checkpoint depends on (:func:`mjmarl.algos.common.versions`)."""
    return common.versions("numpy", "stable_baselines3", "torch", "python")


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
        "images": {k: list(sp.shape) for k, sp in env.image_spaces.items()},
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
        "trainer": "sb3-ppo",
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
    from mjmarl.util.atomic import atomic_path, write_text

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


def is_checkpoint(path) -> bool:
    """Whether ``path`` is a zip file (the container of SB3 checkpoints; a truncated
    one too: :func:`read_checkpoint_meta` then says what is wrong)."""
    p = Path(path)
    if not p.is_file():
        return False
    with open(p, "rb") as f:
        return f.read(2) == b"PK"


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
    if meta.get("images", {}) != sig["images"]:
        have = sig["images"] or "none (no camera)"
        raise ValueError(
            f"{what} was trained on camera images {meta.get('images') or 'none (no camera)'} "
            f"(entry: shape), but the env gives {have}: a different camera config"
        )
    if meta["n_agents"] != sig["n_agents"]:
        raise ValueError(f"{what} has {meta['n_agents']} agents, the env {sig['n_agents']}")
    if meta["action_space"] != sig["action_space"]:
        raise ValueError(
            f"{what} acts in {meta['action_space']}, the env in {sig['action_space']} "
            "(action_mode or speed limits differ)"
        )
    if strict:
        from mjmarl.config import shaping_fields
        from mjmarl.tasks import TASKS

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
    space = model.observation_space
    vec = space[STATE] if isinstance(space, spaces.Dict) else space
    if tuple(vec.shape) != tuple(meta["obs_shape"]):
        raise ValueError(
            f"checkpoint {os.fspath(path)!r}: model observation shape "
            f"{vec.shape} disagrees with its metadata {meta['obs_shape']}"
        )
    norm = None if meta.get("obs_norm") is None else ObsNorm.from_dict(meta["obs_norm"])
    return SB3Policy(model, norm, deterministic=deterministic)


# ------------------------------------------------------------------ training
#: ``eval_fn(policy, step) -> (E,) team returns`` of the evaluation episodes
EvalFn = Callable[[Callable, int], np.ndarray]
ProgressFn = Callable[[int, dict], None]


@dataclasses.dataclass
class TrainResult:
    """What :func:`train` produced."""

    out: Path
    config: SB3PPOConfig
    timesteps: int  # agent-steps
    n_agents: int
    wall_time: float  # seconds, training and evaluations
    evals: list[tuple[int, float, float]]  # (timesteps, mean team return, std)
    final_returns: np.ndarray | None  # (E,) team returns of the last evaluation
    best_team_return: float
    checkpoint: Path  # checkpoint.zip (the final model)
    best: Path | None  # best.zip
    policy: SB3Policy  # the final policy, normalisation frozen
    info: dict  # slots, rollout and batch sizes

    @property
    def final_team_return(self) -> float:
        return self.evals[-1][1]


def _make_callback(on_step):
    from stable_baselines3.common.callbacks import BaseCallback

    class _Schedule(BaseCallback):
        """Calls ``on_step(num_timesteps)`` after every SB3 step."""

        def _on_step(self) -> bool:
            on_step(self.num_timesteps)
            return True

    return _Schedule()


def train(
    preset: str,
    config: SB3PPOConfig | None = None,
    *,
    eval_fn: EvalFn | None = None,
    progress_fn: ProgressFn | None = None,
    log: Callable[[str], None] | None = print,
) -> TrainResult:
    """Train shared PPO on ``preset``; checkpoints go to ``config.out_dir``.

    ``eval_fn(policy, step)`` returns the team returns of the evaluation
    episodes; it runs every ``eval_every`` agent-steps and at the end (None: no
    evaluations, no ``best.zip``).  ``progress_fn(step, values)`` gets the
    evaluation metrics, SB3's losses and the throughput; ``log`` progress lines.
    """
    require_sb3("sb3-ppo training")
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from mjmarl.config import parse_overrides
    from mjmarl.engine import make_batch
    from mjmarl.wrappers.sb3 import MjMarlVecEnv

    say = log or (lambda s: None)
    report = progress_fn or (lambda step, values: None)
    cfg = (config or default_config(preset)).validate()
    overrides = parse_overrides(cfg.set)
    torch.set_num_threads(cfg.torch_threads)
    core = make_batch(preset, cfg.num_envs, threads=cfg.threads, **overrides)  # validates
    if cfg.out_dir is None:
        raise ValueError("config.out_dir is needed: the checkpoints go there")
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    n_slots = cfg.num_envs * core.n_agents
    rollout = cfg.n_steps * n_slots
    batch_size = max(rollout // cfg.n_minibatches, 1)
    info = {"slots": n_slots, "rollout": rollout, "batch_size": batch_size}

    # a task of several agent groups trains one SB3 policy over the padded spaces
    # (every agent a slot; see mjmarl.wrappers.sb3); per-group policies: --algo mappo/ippo
    base = MjMarlVecEnv(core, seed=cfg.seed, pad=core.grouped)
    venv = VecMonitor(base)
    normalizer = None
    cameras = bool(base.image_keys)
    if cfg.normalize_obs or cfg.normalize_reward:
        venv = normalizer = VecNormalize(
            venv,
            norm_obs=cfg.normalize_obs,
            norm_reward=cfg.normalize_reward,
            gamma=cfg.gamma,
            norm_obs_keys=[STATE] if cameras else None,  # images pass through
        )
    policy_kwargs: dict[str, Any] = {"net_arch": list(cfg.net_arch)}
    if cameras:  # a MultiInputPolicy with a CNN per image entry (mjmarl.algos.sb3_extractor)
        from mjmarl.algos.sb3_extractor import CameraExtractor

        policy_kwargs["features_extractor_class"] = CameraExtractor
        policy_kwargs["features_extractor_kwargs"] = {
            "channels": list(cfg.cnn_channels),
            "kernel": cfg.cnn_kernel,
            "stride": cfg.cnn_stride,
            "features": cfg.cnn_features,
        }
    model = PPO(
        "MultiInputPolicy" if cameras else "MlpPolicy",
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
        policy_kwargs=policy_kwargs,
        seed=cfg.seed,
        device="cpu",
        verbose=0,
    )
    live = SB3Policy(model, normalizer if cfg.normalize_obs else None)

    def frozen_norm():
        return ObsNorm.from_vecnormalize(normalizer) if cfg.normalize_obs else None

    def save(path: Path) -> None:
        save_checkpoint(model, path, checkpoint_meta(model, core, preset, overrides, frozen_norm()))

    evals: list[tuple[int, float, float]] = []
    last: dict[str, Any] = {"returns": None}
    best = {"ret": -math.inf, "path": None}
    say(
        f"{preset}: sb3-ppo, {n_slots} slots ({cfg.num_envs} envs x {core.n_agents} agents), "
        f"{cfg.total_timesteps} agent-steps"
    )

    def evaluate(step: int) -> None:
        rets = np.asarray(eval_fn(live, step), np.float64)
        last["returns"] = rets
        mean, std = float(rets.mean()), float(rets.std())
        evals.append((int(step), mean, std))
        values: dict[str, float] = {
            "eval/team_return": mean,
            "eval/team_return_std": std,
            "time/agent_steps_per_s": step / max(time.monotonic() - t_learn, 1e-9),
        }
        if model.ep_info_buffer:
            values["train/agent_return"] = float(np.mean([e["r"] for e in model.ep_info_buffer]))
            values["train/agent_episode_length"] = float(
                np.mean([e["l"] for e in model.ep_info_buffer])
            )
        for k, v in model.logger.name_to_value.items():
            if k.startswith("train/") and isinstance(v, (int, float)) and math.isfinite(v):
                values.setdefault(k, float(v))
        report(int(step), values)
        if mean > best["ret"]:
            best["ret"] = mean
            best["path"] = out / BEST_NAME
            save(best["path"])
        say(f"  {step:>10} agent-steps: team return {mean:.3f} +- {std:.3f}")

    due = {"eval": cfg.eval_every, "ckpt": cfg.checkpoint_every}

    def on_step(t: int) -> None:
        # (an evaluation in the last rollout would see the policy before its final
        # update: the one after learn() evaluates the final model instead)
        if eval_fn is not None and due["eval"] <= t < cfg.total_timesteps:
            while due["eval"] <= t:
                due["eval"] += cfg.eval_every
            evaluate(t)
        if t >= due["ckpt"]:
            while due["ckpt"] <= t:
                due["ckpt"] += cfg.checkpoint_every
            save(out / CHECKPOINT_NAME)

    t0 = t_learn = time.monotonic()
    try:
        model.learn(
            cfg.total_timesteps, callback=_make_callback(on_step), progress_bar=cfg.progress
        )
        if eval_fn is not None:  # the final model (after the last rollout's update)
            evaluate(model.num_timesteps)
        save(out / CHECKPOINT_NAME)
    finally:
        venv.close()
    wall = time.monotonic() - t0
    result = TrainResult(
        out=out,
        config=cfg,
        timesteps=int(model.num_timesteps),
        n_agents=int(core.n_agents),
        wall_time=wall,
        evals=evals,
        final_returns=last["returns"],
        best_team_return=best["ret"],
        checkpoint=out / CHECKPOINT_NAME,
        best=best["path"],
        policy=SB3Policy(model, frozen_norm()),
        info=info,
    )
    if evals:
        say(
            f"trained {result.timesteps} agent-steps in {wall:.0f} s: team return "
            f"{result.final_team_return:.3f} (best {result.best_team_return:.3f}); "
            f"checkpoint {result.checkpoint}"
        )
    return result

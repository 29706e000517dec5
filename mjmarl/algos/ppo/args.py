"""Options of a JAX MAPPO / IPPO run: one documented field each (``--help`` shows the docs)."""

from __future__ import annotations

import dataclasses
from typing import Literal

from mjmarl.algos.options import flag as _flag
from mjmarl.algos.options import from_dict, parse
from mjmarl.backends import supporting
from mjmarl.engine import check_seed
from mjmarl.engine import multidevice as md


@dataclasses.dataclass(frozen=True)
class CNNConfig:
    """The encoders of the observation (:class:`~mjmarl.algos.ppo.networks.ObsEncoder`).

    Each camera image entry (the ``--cnn-*`` options; :class:`~.networks.ImageCNN`):
    conv layers of ``channels`` filters, ``kernel`` x ``kernel``, stride ``stride``,
    padding SAME, ReLU; flattened; a dense layer of ``features`` units, ReLU.

    The lidar with ``--lidar-encoder conv`` (the ``--lidar-*`` options;
    :class:`~.networks.LidarCNN`): 1-D conv layers over the rays of ``lidar_channels``
    filters, ``lidar_kernel`` rays wide, stride ``lidar_stride``, padding circular for
    a full-circle fan (SAME otherwise), ReLU; flattened; a dense layer of
    ``lidar_features`` units, ReLU."""

    channels: tuple[int, ...] = (16, 32)
    kernel: int = 3
    stride: int = 2
    features: int = 64
    lidar_channels: tuple[int, ...] = (16, 16)
    lidar_kernel: int = 5
    lidar_stride: int = 2
    lidar_features: int = 64


@dataclasses.dataclass(frozen=True)
class Args:
    """Options of a JAX MAPPO / IPPO run (``mjmarl train PRESET --algo mappo -h``)."""

    algo: Literal["mappo", "ippo", "cppo-cfb"] = "mappo"
    """mappo: centralised critic on the global state + agent id; ippo: critic on local obs;
    cppo-cfb: a centralised Q(s, u) critic and each agent's counterfactual advantage (its
    own action averaged out under its policy, the others' fixed; see ppo/cfb.py)."""
    seed: int = 0
    """Seed of the first trained seed (parameters, env episodes, action sampling)."""
    num_seeds: int = 1
    """Train this many seeds (seed, seed+1, ...) at once, vmapped over a seed axis."""
    backend: Literal["cpu", "mjx", "warp"] = "cpu"
    """Physics: cpu (MuJoCo C, Python rollout loop), mjx (MJX-JAX) or warp (MuJoCo Warp
    through MJX; needs the warp extra): on mjx and warp the whole update is jitted on
    the device."""
    devices: int = 1
    """Backend mjx: split each seed's envs over this many devices (GPUs); 0: all of them
    (of every process, multi-host); num_envs must be a multiple of it."""
    total_timesteps: int = 500_000
    """Env steps per seed (each env step moves every agent once)."""
    num_envs: int = 32
    """Parallel envs per seed."""
    num_steps: int = 64
    """Rollout length per update (env steps per env)."""
    learning_rate: float = 1e-3
    """Adam learning rate (start value when annealed)."""
    anneal_lr: bool = True
    """Anneal the learning rate linearly to 0 over --total-timesteps (a run stopped early
    by --stop-after or --time-limit ends above 0, so that --resume continues it as if
    it had never stopped)."""
    gamma: float = 0.99
    """Discount factor."""
    gae_lambda: float = 0.95
    """GAE lambda."""
    num_minibatches: int = 4
    """Minibatches per epoch (samples = num_envs * num_steps * n_agents, split evenly)."""
    update_epochs: int = 4
    """Epochs over the rollout per update."""
    clip_coef: float = 0.2
    """PPO ratio clipping epsilon (also the value clipping range, normalised units)."""
    clip_vloss: bool = True
    """Clip the value loss around the rollout's values."""
    ent_coef: float = 0.01
    """Entropy bonus coefficient (0.01, as in the MAPPO paper)."""
    vf_coef: float = 0.5
    """Value loss coefficient."""
    max_grad_norm: float = 0.5
    """Global gradient-norm clipping."""
    norm_adv: bool = True
    """Normalise advantages per minibatch (over live agents)."""
    norm_value: bool = True
    """Value normalisation: the critic predicts returns standardised by running statistics."""
    norm_obs: bool = True
    """Standardise actor and critic inputs by running statistics (clipped to +-10)."""
    hidden: tuple[int, ...] = (64, 64)
    """Hidden layer sizes of the actor and of the critic MLPs."""
    critic_input: Literal["global", "agent-specific"] = "global"
    """mappo / cppo-cfb critic input: global (the global state + one-hot id) or
    agent-specific (also the agent's own observation without the columns the global
    state already holds; see ppo/critic_state.py).  ippo: its observation only."""
    cfb_advantage: Literal["return", "q"] = "return"
    """cppo-cfb: the advantage subtracts the counterfactual baseline from the Q(lambda)
    return (return) or from the critic's Q(s, u) (q, COMA's form)."""
    cfb_samples: int = 8
    """cppo-cfb with continuous actions: samples of the agent's policy that estimate the
    baseline (discrete actions: the exact expectation over every action)."""
    recurrent: bool = False
    """GRU actor and critic (the last --hidden layer is a GRU): hidden states reset at
    episode starts and while an agent is dead, trained by backpropagation through each
    rollout (truncated BPTT over --num-steps); minibatches are whole agent sequences."""
    init_log_std: float = -0.5
    """Initial log std of the Gaussian policy (normalised action units)."""
    cnn_channels: tuple[int, ...] = (16, 32)
    """Camera envs: filters of each conv layer of the image encoder (one CNN per image
    entry, in the actor and in ippo's critic; unused without a camera)."""
    cnn_kernel: int = 3
    """Camera envs: kernel size of the image encoder's conv layers."""
    cnn_stride: int = 2
    """Camera envs: stride of the image encoder's conv layers (padding SAME)."""
    cnn_features: int = 64
    """Camera envs: units of the dense layer after the convs (features per image entry,
    concatenated after the state vector)."""
    lidar_encoder: Literal["mlp", "conv"] = "mlp"
    """Envs with a lidar: mlp feeds its readings to the networks as columns of the state
    vector (normalised like the rest); conv runs a 1-D CNN over the rays first (the
    ranges and one-hot hit classes as channels, unnormalised; circular padding for a
    360-degree fan) and feeds its features after the rest of the state vector, in the
    actor and in ippo's critic (MAPPO's critic sees the global state)."""
    lidar_channels: tuple[int, ...] = (16, 16)
    """--lidar-encoder conv: filters of each 1-D conv layer over the rays."""
    lidar_kernel: int = 5
    """--lidar-encoder conv: rays each conv filter spans."""
    lidar_stride: int = 2
    """--lidar-encoder conv: stride of the conv layers, in rays."""
    lidar_features: int = 64
    """--lidar-encoder conv: units of the dense layer after the convs."""
    curriculum: str | None = None
    """Train through the stages of this curriculum (a TOML file, or the name of one in
    tasks/curricula/) before the preset itself: config overrides per stage, promoted by
    task return or step budget (see ppo/curriculum.py)."""
    set: tuple[str, ...] = ()
    """Preset config override KEY=VALUE (value parsed as JSON when possible); repeatable."""
    out_dir: str | None = None
    """Output directory (default runs/<algo>-<preset>-seed<seed>)."""
    resume: str | None = None
    """Continue the run in this directory (or checkpoint file) with its saved options."""
    checkpoint_every: int = 50
    """Also write the checkpoint every this many updates (0: only at the end)."""
    stop_after: int = 0
    """Stop after this many updates of this invocation, with a checkpoint (0: run to the end)."""
    time_limit: float = 0.0
    """Stop with a checkpoint once this many seconds have passed (0: no limit); the final
    evaluation (and video) still runs, so a time-budgeted run reports its policy."""
    eval_episodes: int = 16
    """Deterministic evaluation episodes per seed at the end."""
    video: bool = True
    """At the end, record policy.mp4 and eval.rrd of one evaluation episode."""
    rerun: bool = True
    """Also log the curves to metrics.rrd (Rerun) beside metrics.jsonl."""
    progress: bool = True
    """Show a progress bar."""
    threads: int | None = None
    """CPU backend: MuJoCo threads (default: all cores)."""

    def __post_init__(self):
        positive = ("num_seeds", "total_timesteps", "num_envs", "num_steps")
        positive += ("num_minibatches", "update_epochs", "eval_episodes", "cfb_samples")
        for name in positive:
            if getattr(self, name) < 1:
                raise ValueError(f"--{_flag(name)} must be >= 1, got {getattr(self, name)}")
        for name in ("checkpoint_every", "stop_after"):
            if getattr(self, name) < 0:
                raise ValueError(f"--{_flag(name)} must be >= 0, got {getattr(self, name)}")
        for name in ("learning_rate", "clip_coef", "max_grad_norm"):
            if not getattr(self, name) > 0:
                raise ValueError(f"--{_flag(name)} must be > 0, got {getattr(self, name)}")
        for name in ("gamma", "gae_lambda"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"--{_flag(name)} must lie in [0, 1], got {getattr(self, name)}")
        if self.ent_coef < 0 or self.vf_coef < 0 or self.time_limit < 0:
            raise ValueError("--ent-coef, --vf-coef and --time-limit must be >= 0")
        if self.algo == "ippo" and self.critic_input != "global":
            raise ValueError(
                f"--critic-input {self.critic_input} needs a centralised critic (--algo mappo "
                "or cppo-cfb): ippo's critic sees the agent's own observation"
            )
        if self.recurrent and self.algo == "cppo-cfb":
            raise ValueError("--recurrent is not supported with --algo cppo-cfb (its Q critic "
                             "is evaluated on counterfactual actions step by step); use mappo "
                             "or ippo")  # fmt: skip
        if not self.hidden or min(self.hidden) < 1:
            raise ValueError(f"--hidden needs positive layer sizes, got {self.hidden}")
        if not self.cnn_channels or min(self.cnn_channels) < 1:
            raise ValueError(f"--cnn-channels needs positive filter counts, got "
                             f"{self.cnn_channels}")  # fmt: skip
        if not self.lidar_channels or min(self.lidar_channels) < 1:
            raise ValueError(f"--lidar-channels needs positive filter counts, got "
                             f"{self.lidar_channels}")  # fmt: skip
        for name in ("cnn_kernel", "cnn_stride", "cnn_features", "lidar_kernel",
                     "lidar_stride", "lidar_features"):  # fmt: skip
            if getattr(self, name) < 1:
                raise ValueError(f"--{_flag(name)} must be >= 1, got {getattr(self, name)}")
        if self.threads is not None and self.threads < 1:
            raise ValueError(f"--threads must be >= 1, got {self.threads}")
        try:  # every trained seed, seed .. seed + num_seeds - 1
            check_seed(self.seed)
            check_seed(self.seed + self.num_seeds - 1)
        except ValueError as e:
            raise ValueError(f"--seed: {e} (num_seeds={self.num_seeds})") from None
        if self.devices < 0:
            raise ValueError(f"--devices must be >= 0 (0: all devices), got {self.devices}")
        if self.devices != 1 and self.backend not in supporting("sharded"):
            names = " or ".join(supporting("sharded"))
            raise ValueError(
                f"--devices {self.devices} needs --backend {names}: the {self.backend} "
                "backend runs on one device (cpu: MuJoCo C on this host's CPU cores, set "
                "with --threads)"
            )
        if self.devices > 1:
            md.check_divisible(self.num_envs, self.devices, "--num-envs")
        if self.total_timesteps < self.num_envs * self.num_steps:
            raise ValueError(
                f"--total-timesteps {self.total_timesteps} is less than one update "
                f"(num_envs * num_steps = {self.num_envs * self.num_steps})"
            )

    @property
    def cnn(self) -> CNNConfig:
        """The encoders of a camera env's images and (``--lidar-encoder conv``) the lidar."""
        return CNNConfig(
            self.cnn_channels, self.cnn_kernel, self.cnn_stride, self.cnn_features,
            self.lidar_channels, self.lidar_kernel, self.lidar_stride, self.lidar_features,
        )  # fmt: skip

    @property
    def num_updates(self) -> int:
        return self.total_timesteps // (self.num_envs * self.num_steps)


#: options that may differ between a run and its ``--resume``: they change where
#: and how the run reports, never what it computes (``devices`` changes where:
#: the same update up to float rounding, see :mod:`mjmarl.engine.multidevice`)
SESSION_FIELDS = frozenset(
    {"resume", "out_dir", "checkpoint_every", "stop_after", "time_limit"}
    | {"eval_episodes", "video", "rerun", "progress", "threads", "devices"}
)


DESCRIPTION = "Train JAX MAPPO / IPPO / CPPO-CFB (shared actor) on an mjmarl preset."


def args_from_dict(d: dict) -> Args:
    """The Args of a JSON dict (a checkpoint's or ``summary.json``'s ``args``)."""
    return from_dict(Args, d)


def parse_args(
    argv: list[str],
    prog: str = "mjmarl train PRESET",
    with_preset: bool = False,
    defaults: dict | None = None,
):
    """``(Args, names of the options given explicitly[, preset])`` from ``argv``
    (:func:`mjmarl.algos.options.parse`; ``defaults`` replace the field defaults)."""
    return parse(Args, argv, prog, DESCRIPTION, defaults, with_preset)

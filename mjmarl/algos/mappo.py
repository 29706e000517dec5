"""MAPPO and IPPO in JAX: the trainer behind ``mjmarl train PRESET --algo mappo|ippo``.

One shared actor drives every agent (the agent id is in the observation when
the task has ``agent_id_obs``); see :mod:`mjmarl.algos.networks` for the
Gaussian / Categorical policies.  The two algorithms differ only in the critic:

- **MAPPO**: a centralised critic on the env's global state with the agent's
  one-hot id appended, so each agent gets its own value of the shared state;
- **IPPO**: a critic on the agent's own observation.

**One update** (PureJaxRL's structure, one function per step below):

1. *rollout*: ``num_steps`` steps of ``num_envs`` envs under the current
   policy (:func:`act`), recording a :class:`Transition` per step;
2. *learn* (:func:`learn`, one jitted function): critic values of every step
   and of every ``final_obs``, GAE (:mod:`mjmarl.algos.gae`: truncated steps
   bootstrap with ``V(final_obs)``, terminated ones with 0), value
   normalisation (:mod:`mjmarl.algos.normalize`), then ``update_epochs``
   epochs of ``num_minibatches`` shuffled minibatches of the PPO loss
   (:mod:`mjmarl.algos.losses`) with Adam, global-norm gradient clipping and a
   linearly annealed learning rate; finally the observation statistics are
   merged with the rollout (the next rollout uses them).

**Death masking**: an agent whose ``terminated`` is true while its env goes on
(a drone killed by a hazard) is dead from the next step until its env resets;
its steps are kept in the arrays but masked out of the loss, the advantage
normalisation and every running statistic.

**Backends**.  ``backend="cpu"``: the rollout is a Python loop over
``env.step_unchecked`` (MuJoCo C) with jitted policy inference, followed by
the jitted learn step.  ``backend="mjx"``: rollout (``lax.scan`` over
``env.pure_step(sim, ...)``) and learn form *one* jitted function, with the
MJX model ``sim`` passed as an argument, called once per update (Anakin
style, as Brax and PureJaxRL do); nothing but the metrics leaves the device.

**Devices**.  ``--backend mjx --devices N`` (0: all) splits each seed's envs
over N devices (GPUs) of one host, or of every host under ``jax.distributed``
(:mod:`mjmarl.multidevice`): each device simulates its slice of the envs
inside ``shard_map``, the policy, GAE and the minibatch SGD are partitioned by
XLA over the same global arrays (gradients all-reduced, parameters
replicated).  The env keys, random actions and minibatches do not depend on
N, so N devices compute the update of one device up to float rounding.

**Seeds**.  ``num_seeds = K`` trains seeds ``seed, seed + 1, ..., seed + K - 1``
at once: every per-seed function is ``jax.vmap``-ed over a leading seed axis
(the envs of all seeds form one batch of ``K * num_envs``).  Seed ``s`` of a
K-seed run starts exactly as a one-seed run with ``--seed s``.

**Outputs** (``--out-dir``, default ``runs/<algo>-<preset>-seed<seed>``):
``checkpoint.msgpack`` (:mod:`mjmarl.algos.checkpoint`), ``metrics.jsonl`` and
``metrics.rrd`` (:class:`mjmarl.metrics.MetricsLogger`; ``--no-rerun`` skips the
latter), at the end ``summary.json`` (evaluation returns, wall time,
env-steps/s, and what reproduces the run without its checkpoint: every Args
field, the config overrides, the device and the package versions),
``policy.mp4`` and ``eval.rrd`` (one recorded evaluation episode of seed 0,
:func:`mjmarl.record.record`; ``--no-video`` skips both).  The final evaluation
is deterministic (Gaussian mean / arg-max): ``eval_episodes``
episodes, the same ones for every seed (:func:`evaluate`).  A run stopped by
``--time-limit`` is evaluated too (``summary.json`` says ``finished: false``);
one stopped by ``--stop-after`` is not.  With reward shaping (the task's
``shaping_terms``, e.g. delivery's ``--set shaping=1.0``) the agents learn from
the shaped reward, ``charts/episode_return`` logs it and ``charts/task_return``
(``seedK/task_return``) the return without the shaping terms; the final
evaluation and the recording run with shaping off
(:func:`mjmarl.registry.evaluation_overrides`).  ``--resume DIR``
continues a run from its checkpoint: with the same machine and backend the
continued run is identical to an uninterrupted one.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import math
import os
import sys
import textwrap
import time
import typing
from functools import partial
from pathlib import Path
from typing import Any, Literal, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.sharding import Mesh

from .. import multidevice as md
from ..config import parse_overrides
from ..engine import check_seed, seed_key
from . import normalize as norm
from .gae import gae
from .losses import LossConfig, Minibatch, ppo_loss
from .networks import Critic, Policy

OBS_CLIP = 10.0  # normalised inputs are clipped to +-OBS_CLIP

# --------------------------------------------------------------------------- 1. arguments


@dataclasses.dataclass(frozen=True)
class Args:
    """Options of a JAX MAPPO / IPPO run (``mjmarl train PRESET --algo mappo -h``)."""

    algo: Literal["mappo", "ippo"] = "mappo"
    """mappo: centralised critic on the global state + agent id; ippo: critic on local obs."""
    seed: int = 0
    """Seed of the first trained seed (parameters, env episodes, action sampling)."""
    num_seeds: int = 1
    """Train this many seeds (seed, seed+1, ...) at once, vmapped over a seed axis."""
    backend: Literal["cpu", "mjx"] = "cpu"
    """Physics: cpu (MuJoCo C, Python rollout loop) or mjx (whole update jitted on the device)."""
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
    """Entropy bonus coefficient (0.01, as in the MAPPO paper: on picking-4ag, 3 CPU
    seeds reached 0.83 in 150 s with it and 0.58 in 430 s without)."""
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
    init_log_std: float = -0.5
    """Initial log std of the Gaussian policy (normalised action units)."""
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
        positive += ("num_minibatches", "update_epochs", "eval_episodes")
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
        if not self.hidden or min(self.hidden) < 1:
            raise ValueError(f"--hidden needs positive layer sizes, got {self.hidden}")
        if self.threads is not None and self.threads < 1:
            raise ValueError(f"--threads must be >= 1, got {self.threads}")
        try:  # every trained seed, seed .. seed + num_seeds - 1
            check_seed(self.seed)
            check_seed(self.seed + self.num_seeds - 1)
        except ValueError as e:
            raise ValueError(f"--seed: {e} (num_seeds={self.num_seeds})") from None
        if self.devices < 0:
            raise ValueError(f"--devices must be >= 0 (0: all devices), got {self.devices}")
        if self.devices != 1 and self.backend != "mjx":
            raise ValueError(
                f"--devices {self.devices} needs --backend mjx: the cpu backend steps MuJoCo C "
                "on this host's CPU cores (set those with --threads)"
            )
        if self.devices > 1:
            md.check_divisible(self.num_envs, self.devices, "--num-envs")
        if self.total_timesteps < self.num_envs * self.num_steps:
            raise ValueError(
                f"--total-timesteps {self.total_timesteps} is less than one update "
                f"(num_envs * num_steps = {self.num_envs * self.num_steps})"
            )

    @property
    def num_updates(self) -> int:
        return self.total_timesteps // (self.num_envs * self.num_steps)


#: options that may differ between a run and its ``--resume``: they change where
#: and how the run reports, never what it computes (``devices`` changes where:
#: the same update up to float rounding, see :mod:`mjmarl.multidevice`)
SESSION_FIELDS = frozenset(
    {"resume", "out_dir", "checkpoint_every", "stop_after", "time_limit"}
    | {"eval_episodes", "video", "rerun", "progress", "threads", "devices"}
)


def _flag(name: str) -> str:
    return name.replace("_", "-")


def field_docs(cls) -> dict[str, str]:
    """The docstring under each field of dataclass ``cls`` (CleanRL / tyro style)."""
    try:
        src = textwrap.dedent(inspect.getsource(cls))
    except (OSError, TypeError):  # pragma: no cover - no source (frozen app)
        return {}
    body = ast.parse(src).body[0].body
    docs = {}
    for node, nxt in zip(body, body[1:], strict=False):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(node.target, ast.Name)
            and isinstance(nxt, ast.Expr)
            and isinstance(nxt.value, ast.Constant)
            and isinstance(nxt.value.value, str)
        ):
            docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs


def _int(text: str) -> int:
    """An int from '1000', '1_000' or '1e3' (integral values only)."""
    try:
        return int(text.replace("_", ""))
    except ValueError:
        x = float(text)
        if not x.is_integer():
            raise ValueError(f"not an integer: {text!r}") from None
        return int(x)


_int.__name__ = "int"


def build_parser(prog: str, with_preset: bool = False) -> argparse.ArgumentParser:
    """An argparse parser generated from :class:`Args` (flags are the fields in kebab-case)."""
    p = argparse.ArgumentParser(
        prog=prog,
        description="Train JAX MAPPO / IPPO (shared actor) on an mjmarl preset.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
        exit_on_error=False,
        allow_abbrev=False,
    )
    if with_preset:
        p.add_argument("preset", help="preset name (see `mjmarl list`)")
    docs = field_docs(Args)
    hints = typing.get_type_hints(Args)
    for f in dataclasses.fields(Args):
        tp, flag = hints[f.name], "--" + _flag(f.name)
        kw: dict[str, Any] = {"help": docs.get(f.name, ""), "default": f.default, "dest": f.name}
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if tp is bool:
            kw["action"] = argparse.BooleanOptionalAction
        elif typing.get_origin(tp) is Literal:
            kw.update(choices=list(typing.get_args(tp)), type=str)
        elif tp == tuple[str, ...]:
            kw.update(action="append", metavar="KEY=VALUE", default=None)
        elif tp == tuple[int, ...]:
            kw.update(nargs="+", type=_int, metavar="INT")
        else:
            base = args[0] if args else tp
            kw["type"] = _int if base is int else base
            kw["metavar"] = {int: "INT", float: "FLOAT"}.get(base, "PATH")
        p.add_argument(flag, **kw)
    return p


def parse_args(argv: list[str], prog: str = "mjmarl train PRESET", with_preset: bool = False):
    """``(Args, names of the options given explicitly[, preset])`` from ``argv``.

    Unknown options and bad values raise ValueError naming them (with the
    closest known option); ``-h`` prints the help and raises ``SystemExit(0)``.
    """
    parser = build_parser(prog, with_preset)
    try:
        ns, unknown = parser.parse_known_args(argv)
    except argparse.ArgumentError as e:
        raise ValueError(f"{prog}: {e}") from None
    if unknown:
        from ..config import suggest

        flags = [o for a in parser._actions for o in a.option_strings]
        bad = unknown[0].split("=", 1)[0]
        raise ValueError(
            f"{prog}: unknown argument(s) {' '.join(unknown)}.{suggest(bad, flags)} "
            "See -h for the options."
        )
    values = vars(ns)
    preset = values.pop("preset", None)
    if values["set"] is None:
        values["set"] = ()
    for name in ("set", "hidden"):
        values[name] = tuple(values[name])
    given = {f.name for f in dataclasses.fields(Args) if values[f.name] != f.default} | _flags_in(
        argv, parser
    )
    args = Args(**values)
    return (args, given, preset) if with_preset else (args, given)


def _flags_in(argv: list[str], parser: argparse.ArgumentParser) -> set[str]:
    """Names of the Args fields whose flag appears in ``argv`` (even at its default)."""
    names = set()
    for a in parser._actions:
        opts = set(a.option_strings)
        if any(x.split("=", 1)[0] in opts for x in argv if x.startswith("--")):
            names.add(a.dest)
    return names & {f.name for f in dataclasses.fields(Args)}


# ------------------------------------------------------------ 2. static setup, training state


@dataclasses.dataclass(frozen=True)
class Setup:
    """The static pieces of a run: shapes, networks, optimiser (closed over by jitted code)."""

    args: Args
    policy: Policy
    critic: Critic
    optimizer: optax.GradientTransformation
    n_agents: int
    obs_dim: int
    critic_dim: int
    loss: LossConfig
    mesh: Mesh | None = None  # several devices: the env mesh the samples are split over
    #: the env's reward-shaping terms (Task.shaping_terms): task returns leave them out
    shaping_terms: tuple[str, ...] = ()

    @classmethod
    def make(cls, args: Args, env, mesh: Mesh | None = None) -> Setup:
        """The setup of ``args`` for a :class:`~mjmarl.engine.BatchEnv` (on ``mesh``)."""
        policy = Policy.for_env(env, args.hidden, args.init_log_std)
        obs_dim = int(env.observation_space.shape[0])
        state_dim = int(env.global_state_space.shape[0])
        setup = cls.build(args, policy, env.n_agents, obs_dim, state_dim, mesh)
        return dataclasses.replace(setup, shaping_terms=tuple(env.task.shaping_terms))

    @classmethod
    def build(
        cls, args: Args, policy: Policy, n: int, obs_dim: int, state_dim: int, mesh=None
    ) -> Setup:
        """The setup of ``args`` for ``n`` agents with the given policy and input sizes.

        ``mesh`` (a multi-device run): the device mesh of :mod:`mjmarl.multidevice`."""
        samples = args.num_envs * args.num_steps * n
        if samples % args.num_minibatches:
            raise ValueError(
                f"num_envs * num_steps * n_agents = {samples} samples per update do not split "
                f"into --num-minibatches {args.num_minibatches} equal minibatches"
            )
        critic_dim = obs_dim if args.algo == "ippo" else state_dim + n
        steps = args.num_updates * args.update_epochs * args.num_minibatches
        lr = args.learning_rate
        if args.anneal_lr:  # linearly to 0 over every gradient step of the run
            lr = optax.linear_schedule(args.learning_rate, 0.0, steps)
        optimizer = optax.chain(
            optax.clip_by_global_norm(args.max_grad_norm), optax.adam(lr, eps=1e-5)
        )
        loss = LossConfig(
            args.clip_coef, args.clip_vloss, args.vf_coef, args.ent_coef, args.norm_adv
        )
        critic = Critic(tuple(args.hidden))
        return cls(args, policy, critic, optimizer, n, obs_dim, critic_dim, loss, mesh)


class TrainState(NamedTuple):
    """Everything one seed's training carries from update to update."""

    params: dict  # {"actor": ..., "critic": ...}
    opt_state: Any
    obs_stats: norm.RunningStats  # actor inputs
    critic_stats: norm.RunningStats  # critic inputs
    value_stats: norm.RunningStats  # returns (value normalisation)
    key: jax.Array
    update: jax.Array  # () int32 updates done


class Transition(NamedTuple):
    """One rollout step of B envs (a rollout stacks them on a leading T axis)."""

    obs: jax.Array  # (B, N, D) observation the actions were chosen from
    global_state: jax.Array  # (B, S)
    raw_action: jax.Array  # (B, N, A) Gaussian sample, or (B, N) int
    reward: jax.Array  # (B, N)
    terminated: jax.Array  # (B, N) bool
    done: jax.Array  # (B,) bool: the env reset after this step
    final_obs: jax.Array  # (B, N, D) observation reached, before any reset
    final_global_state: jax.Array  # (B, S)
    alive: jax.Array  # (B, N) bool: False for agents dead before this step (death mask)
    episode_return: jax.Array  # (B, N) return of an episode that ended here
    episode_task_return: jax.Array  # (B, N) the same without reward-shaping terms


def init_train_state(setup: Setup, key) -> TrainState:
    """A fresh training state of one seed."""
    k_actor, k_critic, key = jax.random.split(key, 3)
    params = {
        "actor": setup.policy.init(k_actor, setup.obs_dim),
        "critic": setup.critic.init(k_critic, jnp.zeros((1, setup.critic_dim), jnp.float32)),
    }
    return TrainState(
        params=params,
        opt_state=setup.optimizer.init(params),
        obs_stats=norm.init((setup.obs_dim,)),
        critic_stats=norm.init((setup.critic_dim,)),
        value_stats=norm.init(()),
        key=key,
        update=jnp.zeros((), jnp.int32),
    )


def init_train_states(setup: Setup, keys) -> TrainState:
    """Fresh training states of ``len(keys)`` seeds, stacked on a leading seed axis.

    ``lax.map``, not ``vmap``: a vmapped orthogonal init is one batched QR, whose
    LAPACK kernel on the CPU splits the batch over XLA's thread pool
    (``jax::ParallelBatchMap``) and now and then never returns (jaxlib 0.10.2 on 2
    cores: 11 hangs in 83 runs of a 2-seed init, 0 in 36 with ``lax.map``; gdb
    showed every worker idle and the caller in ``BlockingCounter::Wait``).  One QR
    per seed gives the same parameters."""
    return jax.lax.map(partial(init_train_state, setup), keys)


def seed_keys(args: Args):
    """``(K, 2)`` train keys and ``(K, 2)`` env keys: seed ``seed + k`` for seed slot k."""
    keys = jnp.stack([seed_key(args.seed + k) for k in range(args.num_seeds)])
    split = jax.vmap(jax.random.split)(keys)  # (K, 2, 2)
    return split[:, 0], split[:, 1]


# ------------------------------------------------------------------------ 3. acting


def critic_input(setup: Setup, obs, global_state):
    """MAPPO: global state with each agent's one-hot id, per agent; IPPO: the agent's obs."""
    if setup.args.algo == "ippo":
        return obs
    n = setup.n_agents
    gs = jnp.broadcast_to(global_state[..., None, :], obs.shape[:-1] + global_state.shape[-1:])
    ids = jnp.broadcast_to(jnp.eye(n, dtype=obs.dtype), obs.shape[:-2] + (n, n))
    return jnp.concatenate([gs, ids], -1)


def _inputs(setup: Setup, stats: norm.RunningStats, x):
    return norm.normalize(stats, x, OBS_CLIP) if setup.args.norm_obs else x


def act(setup: Setup, ts: TrainState, obs):
    """Sample one seed's actions for obs (B, N, D): ``(ts with a new key, raw, env actions)``."""
    key, sub = jax.random.split(ts.key)
    raw = setup.policy.sample(ts.params["actor"], _inputs(setup, ts.obs_stats, obs), sub)
    return ts._replace(key=key), raw, setup.policy.to_env(raw)


def greedy_actions(setup: Setup, params, obs_stats, obs):
    """The deterministic actions (Gaussian mean, clipped; or arg-max) of one seed."""
    return setup.policy.to_env(setup.policy.mode(params, _inputs(setup, obs_stats, obs)))


class GreedyPolicy:
    """A ``policy(state, obs) -> actions`` callable of one trained seed (deterministic)."""

    def __init__(self, setup: Setup, params, obs_stats, action_dtype):
        self.params, self.obs_stats, self.dtype = params, obs_stats, action_dtype
        self._fn = jax.jit(partial(greedy_actions, setup))

    def __call__(self, state, obs) -> np.ndarray:
        a = self._fn(self.params, self.obs_stats, jnp.asarray(obs, jnp.float32))
        return np.asarray(a).astype(self.dtype)


# ------------------------------------------------------------------------ 4. learning


def _masked_var(x, mask):
    n = jnp.maximum(jnp.sum(mask), 1)
    mean = jnp.sum(jnp.where(mask, x, 0.0)) / n
    return jnp.sum(jnp.where(mask, (x - mean) ** 2, 0.0)) / n


def _split_samples(setup: Setup, mbs: Minibatch) -> Minibatch:
    """Several devices: each minibatch's samples split over the devices (axis 1 of
    the (num_minibatches, mb_size, ...) arrays), so that every device computes the
    loss of its share and XLA all-reduces the gradients.  One device: ``mbs``."""
    mesh = setup.mesh
    if mesh is None or mbs.mask.shape[1] % mesh.size:
        return mbs
    return jax.lax.with_sharding_constraint(mbs, md.env_sharding(mesh, 1))


def learn(setup: Setup, ts: TrainState, traj: Transition):
    """One PPO update of one seed from a rollout ``traj`` (leading axes T, B).

    Returns ``(new train state, metrics)``; see the module docs for the steps.
    """
    a = setup.args
    actor_p, critic_p = ts.params["actor"], ts.params["critic"]
    mask = traj.alive

    # values of every step and of every state reached, then GAE in real units
    obs_in = _inputs(setup, ts.obs_stats, traj.obs)
    c_raw = critic_input(setup, traj.obs, traj.global_state)
    c_in = _inputs(setup, ts.critic_stats, c_raw)
    c_next = _inputs(
        setup, ts.critic_stats, critic_input(setup, traj.final_obs, traj.final_global_state)
    )
    values = norm.denormalize(ts.value_stats, setup.critic.apply(critic_p, c_in))
    next_values = norm.denormalize(ts.value_stats, setup.critic.apply(critic_p, c_next))
    ended = traj.terminated | traj.done[..., None]
    advantages, returns = gae(
        traj.reward, values, next_values, traj.terminated, ended, a.gamma, a.gae_lambda
    )
    old_logp, _ = setup.policy.log_prob_entropy(actor_p, obs_in, traj.raw_action)

    # value normalisation: targets in the units of the updated return statistics
    value_stats = norm.update(ts.value_stats, returns, mask) if a.norm_value else ts.value_stats
    samples = Minibatch(
        obs=obs_in,
        critic_in=c_in,
        raw_action=traj.raw_action,
        old_logp=old_logp,
        old_value=norm.normalize(value_stats, values),
        target=norm.normalize(value_stats, returns),
        advantage=advantages,
        mask=mask,
    )
    n = math.prod(mask.shape)
    samples = jax.tree.map(lambda x: x.reshape((n,) + x.shape[mask.ndim :]), samples)
    mb_size = n // a.num_minibatches

    def minibatch_step(carry, mb: Minibatch):
        params, opt_state = carry
        grad_fn = jax.value_and_grad(ppo_loss, has_aux=True)
        (loss, metrics), grads = grad_fn(params, mb, setup.policy, setup.critic, setup.loss)
        updates, opt_state = setup.optimizer.update(grads, opt_state, params)
        params = optax.apply_updates(params, updates)
        metrics = {**metrics, "loss/total": loss, "loss/grad_norm": optax.tree.norm(grads)}
        return (params, opt_state), metrics

    def epoch(carry, key):
        perm = jax.random.permutation(key, n)
        mbs = jax.tree.map(
            lambda x: x[perm].reshape((a.num_minibatches, mb_size) + x.shape[1:]), samples
        )
        return jax.lax.scan(minibatch_step, carry, _split_samples(setup, mbs))

    key, sub = jax.random.split(ts.key)
    (params, opt_state), metrics = jax.lax.scan(
        epoch, (ts.params, ts.opt_state), jax.random.split(sub, a.update_epochs)
    )
    metrics = jax.tree.map(jnp.mean, metrics)

    # statistics of the inputs, for the next rollout (live agents only)
    obs_stats, critic_stats = ts.obs_stats, ts.critic_stats
    if a.norm_obs:
        obs_stats = norm.update(obs_stats, traj.obs, mask)
        critic_stats = norm.update(critic_stats, c_raw, mask)

    team = jnp.sum(traj.episode_return, -1)
    episodes = jnp.sum(traj.done)
    if setup.shaping_terms:  # the task's own return, as evaluations report it
        task_team = jnp.sum(traj.episode_task_return, -1)
        metrics["charts/task_return"] = jnp.sum(jnp.where(traj.done, task_team, 0.0)) / (
            jnp.maximum(episodes, 1)
        )
    frac = 1.0 - ts.update.astype(jnp.float32) / a.num_updates
    metrics.update(
        {
            "charts/episode_return": jnp.sum(jnp.where(traj.done, team, 0.0))
            / jnp.maximum(episodes, 1),
            "charts/episodes": episodes,
            "charts/step_reward": jnp.sum(jnp.where(mask, traj.reward, 0.0))
            / jnp.maximum(jnp.sum(mask), 1),
            "charts/alive_frac": jnp.mean(mask.astype(jnp.float32)),
            "charts/explained_variance": 1.0
            - _masked_var(returns - values, mask) / (_masked_var(returns, mask) + 1e-8),
            "charts/learning_rate": a.learning_rate * (frac if a.anneal_lr else 1.0),
            "charts/value_mean": value_stats.mean,
            "charts/value_std": jnp.sqrt(value_stats.var),
        }
    )
    new = TrainState(params, opt_state, obs_stats, critic_stats, value_stats, key, ts.update + 1)
    return new, metrics


# ------------------------------------------------------------------------ 5. rollouts


class EnvCarry(NamedTuple):
    """What the rollout carries between updates, besides the train state."""

    state: Any  # EnvState: flat (K * B) on cpu, (K, B, ...) on mjx
    obs: jax.Array  # (K, B, N, D)
    dead: jax.Array  # (K, B, N) bool: agents dead before the next step
    task_ret: jax.Array  # (K, B, N) running episode return without reward-shaping terms


def _task_returns(setup: Setup, task_ret, reward, terms, done):
    """``(returns of the episodes that ended, new running returns)``, both (B, N),
    of the reward without ``setup.shaping_terms`` (NumPy or JAX arrays)."""
    r = reward
    for name in setup.shaping_terms:
        r = r - terms[name]
    ended = task_ret + r
    xp = np if isinstance(ended, np.ndarray) else jnp
    return ended, xp.where(done[:, None], xp.zeros_like(ended), ended)


def _mjx_update(setup: Setup, env_step, sim, ts: TrainState, carry: EnvCarry):
    """Rollout (``lax.scan`` over ``env_step``) and learn of one seed, all in JAX.

    ``env_step(sim, state, actions)`` is the env's ``pure_step`` (or, on several
    devices, :func:`mjmarl.multidevice.sharded_step` of it)."""

    def step(c, _):
        ts, state, obs, dead, task_ret = c
        ts, raw, actions = act(setup, ts, obs)
        state2, obs2, reward, terminated, _, info = env_step(sim, state, actions)
        ended, task_ret = _task_returns(setup, task_ret, reward, info["reward_terms"], info["done"])
        tr = Transition(
            obs,
            state.global_state,
            raw,
            reward,
            terminated,
            info["done"],
            info["final_obs"],
            info["final_global_state"],
            ~dead,
            info["episode_return"],
            ended,
        )
        return (ts, state2, obs2, terminated & ~info["done"][:, None], task_ret), tr

    init = (ts, carry.state, carry.obs, carry.dead, carry.task_ret)
    (ts, state, obs, dead, task_ret), traj = jax.lax.scan(step, init, None, setup.args.num_steps)
    ts, metrics = learn(setup, ts, traj)
    return ts, EnvCarry(state, obs, dead, task_ret), metrics


class Runner:
    """The env and the jitted functions of a run; :meth:`update` performs one update.

    With ``backend="mjx"`` and ``devices`` resolving to N > 1 devices, each seed's
    envs are split over a mesh of N devices (:mod:`mjmarl.multidevice`):
    ``mesh`` is that mesh (else None), the env carry is split along its env
    axis (axis 1 of the (K, B, ...) arrays) and the train state is replicated.
    """

    def __init__(self, preset: str, args: Args, overrides: dict):
        from ..engine import make_batch

        self.args, self.preset, self.overrides = args, preset, overrides
        k, b = args.num_seeds, args.num_envs
        self.mesh = None
        if args.backend == "mjx" and md.resolve_devices(args.devices) > 1:
            self.mesh = md.make_mesh(args.devices)
            md.check_divisible(b, self.mesh.size, "--num-envs")
        extra = {"threads": args.threads} if args.backend == "cpu" else {}
        self.env = make_batch(preset, k * b, backend=args.backend, **extra, **overrides)
        self.setup = Setup.make(args, self.env, self.mesh)
        self.k, self.b = k, b
        if self.mesh is not None:
            self._init_sharded()
        elif args.backend == "mjx":
            self.sim = self.env.sim
            fn = jax.vmap(
                partial(_mjx_update, self.setup, self.env.pure_step), in_axes=(None, 0, 0)
            )
            self._update = jax.jit(fn, donate_argnums=(1, 2))
        else:
            self._act = jax.jit(jax.vmap(partial(act, self.setup)))
            self._learn = jax.jit(jax.vmap(partial(learn, self.setup)))
            self.env.warmup()  # compile the auto-reset now, not inside the first rollout

    def _init_sharded(self) -> None:
        """The jitted update and reset of a run split over the devices of ``self.mesh``."""
        mesh = self.mesh
        self._replicated, self._envs = md.replicated(mesh), md.env_sharding(mesh, 1)
        self.sim = md.put(self.env.sim, self._replicated)
        step = md.sharded_step(self.env, mesh)
        fn = jax.vmap(partial(_mjx_update, self.setup, step), in_axes=(None, 0, 0))
        out = (self._replicated, self._envs, self._replicated)  # ts, carry, metrics
        self._update = jax.jit(fn, donate_argnums=(1, 2), out_shardings=out)
        reset = jax.vmap(md.sharded_reset(self.env, mesh), in_axes=(None, 0))
        self._reset_sharded = jax.jit(reset, out_shardings=self._envs)

    # ----------------------------------------------------------- state
    def init(self) -> tuple[TrainState, EnvCarry]:
        """Fresh train states of every seed and the first observations of their envs.

        The env keys (hence the envs) of seed slot k are those of a one-seed,
        one-device run of seed ``seed + k``, whatever the number of devices."""
        train_keys, env_keys = seed_keys(self.args)
        ts = jax.jit(partial(init_train_states, self.setup))(train_keys)
        keys = jax.vmap(lambda kk: jax.random.split(kk, self.b))(env_keys)  # (K, B, 2)
        n = self.setup.n_agents
        dead = jnp.zeros((self.k, self.b, n), bool)
        task_ret = jnp.zeros((self.k, self.b, n), jnp.float32)
        if self.mesh is not None:  # each device resets its own envs
            state, obs = self._reset_sharded(self.sim, md.put(keys, self._envs))
            return self.commit(ts, EnvCarry(state, obs, dead, task_ret))
        state, obs = self.env.reset(keys.reshape(-1, 2))
        if self.args.backend == "mjx":
            state = jax.tree.map(self._split, state)
        carry = EnvCarry(state, self._split(obs), dead, task_ret)
        return self.commit(ts, carry)

    def commit(self, ts: TrainState, carry: EnvCarry):
        """MJX: every array committed to the device, as the update's outputs are (a mix of
        committed and uncommitted inputs would compile the update twice); several
        devices: the train state replicated, the carry split along its env axis."""
        if self.mesh is not None:
            return md.put(ts, self._replicated), md.put(carry, self._envs)
        if self.args.backend == "mjx":
            return jax.device_put((ts, carry), self.env.physics.device)
        return ts, carry

    def _split(self, x, axis: int = 0):
        """``(..., K * B, ...) -> (..., K, B, ...)`` at ``axis``: the seeds' envs apart."""
        return x.reshape(x.shape[:axis] + (self.k, self.b) + x.shape[axis + 1 :])

    def _join(self, x):
        """``(K, B, ...) -> (K * B, ...)``: the seeds' envs as the env's one batch."""
        return x.reshape((self.k * self.b,) + x.shape[2:])

    def greedy(self, ts: TrainState, seed_slot: int) -> GreedyPolicy:
        """The deterministic policy of seed slot ``seed_slot`` of the K-seed ``ts``."""
        if self.mesh is not None:  # replicated global arrays: this process's copy
            ts = md.to_host(ts)
        one = jax.tree.map(lambda x: x[seed_slot], ts)
        return GreedyPolicy(self.setup, one.params["actor"], one.obs_stats, self.env.action_dtype)

    # ----------------------------------------------------------- one update
    def update(self, ts: TrainState, carry: EnvCarry):
        """One update of every seed: ``(ts, carry, metrics (K,) arrays)``."""
        if self.args.backend == "mjx":
            return self._update(self.sim, ts, carry)
        ts, carry, traj = self._rollout_cpu(ts, carry)
        ts, metrics = self._learn(ts, traj)
        return ts, carry, metrics

    def _rollout_cpu(self, ts: TrainState, carry: EnvCarry):
        """``num_steps`` steps of the MuJoCo C backend; jitted policy inference per step."""
        state = carry.state
        obs, dead = self._join(np.asarray(carry.obs)), self._join(np.asarray(carry.dead))
        task_ret = self._join(np.asarray(carry.task_ret))
        steps = []
        for _ in range(self.args.num_steps):
            ts, raw, actions = self._act(ts, self._split(obs))
            global_state = np.asarray(state.global_state)
            actions = self._join(np.asarray(actions))
            state, obs2, reward, terminated, _, info = self.env.step_unchecked(state, actions)
            terminated, done = np.asarray(terminated), np.asarray(info["done"])
            terms = {k: np.asarray(info["reward_terms"][k]) for k in self.setup.shaping_terms}
            ended, task_ret = _task_returns(self.setup, task_ret, np.asarray(reward), terms, done)
            steps.append(
                Transition(
                    obs,
                    global_state,
                    self._join(np.asarray(raw)),
                    np.asarray(reward),
                    terminated,
                    done,
                    np.asarray(info["final_obs"]),
                    np.asarray(info["final_global_state"]),
                    ~dead,
                    np.asarray(info["episode_return"]),
                    ended,
                )
            )
            dead = terminated & ~done[:, None]
            obs = np.asarray(obs2)
        # (T, K * B, ...) -> (K, T, B, ...): seeds first, for the learn step vmapped over seeds
        traj = Transition(
            *(self._split(np.stack(xs), 1).swapaxes(0, 1) for xs in zip(*steps, strict=True))
        )
        carry = EnvCarry(state, self._split(obs), self._split(dead), self._split(task_ret))
        return ts, carry, traj


# ------------------------------------------------------------------------ 6. evaluation


def evaluate(env, policy, seed: int, episodes: int | None = None) -> np.ndarray:
    """Team returns of ``policy(state, obs)`` in the first episode of each of ``env``'s envs.

    ``env`` is a BatchEnv (its envs reset from ``seed_key(seed)``); returns the
    first ``episodes`` (default: all ``env.num_envs``) team returns.
    """
    n = env.num_envs if episodes is None else episodes
    if not 1 <= n <= env.num_envs:
        raise ValueError(f"episodes must lie in 1..{env.num_envs} (the env's batch), got {n}")
    state, obs = env.reset(seed_key(seed))
    returns = np.full((env.num_envs,), np.nan, np.float32)
    for _ in range(env.task.max_steps):
        state, obs, _, _, _, info = env.step(state, policy(state, obs))
        done = np.asarray(info["done"]) & np.isnan(returns)
        returns[done] = np.asarray(info["episode_return"]).sum(-1)[done]
        if not np.isnan(returns[:n]).any():
            break
    return returns[:n]


# ------------------------------------------------------------------------ 7. the run


@dataclasses.dataclass(frozen=True)
class TrainResult:
    """What :func:`train` did."""

    out_dir: Path
    checkpoint: Path
    updates: int  # updates done in total (all invocations)
    finished: bool  # reached total_timesteps (else stopped by --stop-after / --time-limit)
    wall_time: float  # seconds of this invocation
    env_steps_per_s: float  # env steps of all seeds per second, after the first (compiling) update
    eval_returns: np.ndarray | None  # (K, eval_episodes) team returns at the end
    train_state: TrainState  # the final (K-seed) train state


def default_out_dir(preset: str, args: Args) -> Path:
    name = Path(preset).stem if preset.endswith(".toml") else preset
    return Path("runs") / f"{args.algo}-{name}-seed{args.seed}"


def resolve_resume(preset: str, args: Args, given: set[str]) -> Args:
    """The Args of a resumed run: the checkpoint's, with this call's session options."""
    from .checkpoint import checkpoint_file, read_meta

    meta = read_meta(checkpoint_file(args.resume))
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
                f"--resume continues a run with its saved options: --{_flag(name)} is "
                f"{theirs!r} in the checkpoint, not {mine!r} (start a new run to change it)"
            )
    changes["resume"] = args.resume
    if "out_dir" not in given:
        changes["out_dir"] = os.fspath(checkpoint_file(args.resume).parent)
    return dataclasses.replace(saved, **changes)


def args_from_dict(d: dict) -> Args:
    hints = typing.get_type_hints(Args)
    known = {f.name for f in dataclasses.fields(Args)}
    tuples = (tuple[str, ...], tuple[int, ...])
    vals = {k: tuple(v) if hints[k] in tuples else v for k, v in d.items() if k in known}
    return Args(**vals)


def train(preset: str, args: Args, given: set[str] | None = None) -> TrainResult:
    """Train (or, with ``args.resume``, continue) a run; see the module docs.

    ``given`` names the options set explicitly (the CLI's); a resumed run takes
    its options from the checkpoint, and an explicit option that would change
    what it computes is an error (:data:`SESSION_FIELDS` may change).

    With ``backend="mjx"`` under a multi-process launcher, ``jax.distributed``
    is initialised first (:func:`mjmarl.multidevice.maybe_init_distributed`);
    then every process runs the same updates and process 0 alone writes the
    outputs (the resumed checkpoint must be readable by every process).
    """
    from .. import metrics as metrics_mod
    from ..registry import make_task
    from . import checkpoint as ckpt

    if args.backend == "mjx":
        md.maybe_init_distributed()
    primary = md.is_primary()
    if args.resume is not None:
        if given is None:  # library call: the options that differ from the defaults
            given = {f.name for f in dataclasses.fields(Args) if getattr(args, f.name) != f.default}
        args = resolve_resume(preset, args, given)
    overrides = parse_overrides(args.set)
    make_task(preset, **overrides)  # clear errors before anything is built or written
    out = Path(args.out_dir) if args.out_dir is not None else default_out_dir(preset, args)
    ckpt_path = out / ckpt.CHECKPOINT_NAME
    if args.resume is None and ckpt_path.exists():
        raise ValueError(
            f"{ckpt_path} exists: continue that run with --resume {out}, or choose "
            "another --out-dir"
        )
    if primary:
        out.mkdir(parents=True, exist_ok=True)

    t0 = time.monotonic()
    runner = Runner(preset, args, overrides)
    ts, carry = runner.init()
    previous_wall = 0.0
    old_lines: list[dict] = []
    if args.resume is not None:
        ts, carry, meta = ckpt.restore(ckpt.checkpoint_file(args.resume), runner, ts, carry)
        previous_wall = float(meta.get("wall_time", 0.0))
        # the lines of the earlier invocation up to its checkpoint, carried over
        old_lines = metrics_mod.read_lines(out / "metrics.jsonl", int(meta["env_steps"]))
    start = int(md.to_host(ts.update)[0])
    num_updates = args.num_updates
    steps_per_update = args.num_envs * args.num_steps  # per seed

    from tqdm.auto import tqdm

    t_first = t_last = 0.0  # end of the first and of the last update of this invocation
    sps = 0.0
    out_of_time = False
    done_here = 0
    if primary:
        logger = metrics_mod.MetricsLogger(out / "metrics.jsonl", rerun=args.rerun)
    else:  # the other processes of a multi-host run compute, process 0 reports
        logger = _NullLogger()
    try:
        for line in old_lines:
            step = line.pop("step")
            line.pop("time", None)
            if line:
                logger.log(step, line)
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
            _log(logger, u * steps_per_update, m, sps, previous_wall + now - t0, runner.k)
            bar.update(1)
            bar.set_postfix(ret=f"{m['charts/episode_return'].mean():.3f}", sps=f"{sps:.0f}")
            out_of_time = bool(args.time_limit and now - t0 >= args.time_limit)
            out_of_time = md.broadcast_flag(out_of_time)  # multi-host: process 0's clock decides
            stop = out_of_time or bool(args.stop_after and done_here >= args.stop_after)
            if u < num_updates and args.checkpoint_every and u % args.checkpoint_every == 0:
                ckpt.save(ckpt_path, runner, ts, carry, previous_wall + now - t0)
            if stop:
                break
        bar.close()
        wall = time.monotonic() - t0
        ckpt.save(ckpt_path, runner, ts, carry, previous_wall + wall)
        finished = u >= num_updates
        if done_here > 1:  # the first update compiles: leave it out
            sps = runner.k * steps_per_update * (done_here - 1) / (t_last - t_first)
        eval_returns = None
        if (finished or out_of_time) and primary:
            eval_returns = _final_eval(runner, ts, out, logger, u * steps_per_update)
        logger.close()
    except BaseException:
        logger.close(ok=False)
        raise
    result = TrainResult(out, ckpt_path, u, finished, wall, sps, eval_returns, ts)
    if primary:
        _write_summary(out, runner, result)
    return result


class _NullLogger:
    """The metrics logger of a multi-host run's non-zero processes: writes nothing."""

    def log(self, step: int, values: dict) -> None:
        pass

    def close(self, ok: bool = True) -> None:
        pass


def _log(logger, step: int, m: dict, sps: float, wall: float, k: int) -> None:
    values = {}
    for name, v in m.items():
        if name in ("charts/episode_return", "charts/task_return"):
            has = m["charts/episodes"] > 0
            if has.any():
                values[name] = float(v[has].mean())
            if k > 1:
                short = name.split("/")[1]
                values.update({f"seed{i}/{short}": float(v[i]) for i in range(k) if has[i]})
        else:
            values[name] = float(v.mean())
    values["perf/env_steps_per_s"] = sps
    values["perf/wall_time"] = wall
    logger.log(step, values)


def eval_seed(args: Args) -> int:
    """The env seed of the final evaluation (apart from the training seeds' envs)."""
    return args.seed + 10_000


def _final_eval(runner: Runner, ts: TrainState, out: Path, logger, step: int):
    """Deterministic evaluation of every seed, and the video / recording of seed 0.

    The evaluation runs on the training env when it has enough envs and runs
    on one device (nothing to compile), else on a CPU env of ``eval_episodes``
    envs; every seed sees the same episodes.
    """
    from ..engine import make_batch
    from ..registry import evaluation_overrides

    args, env = runner.args, runner.env
    extra = evaluation_overrides(runner.preset, runner.overrides)
    if env.num_envs < args.eval_episodes or runner.mesh is not None or extra != runner.overrides:
        env = make_batch(runner.preset, args.eval_episodes, threads=args.threads, **extra)
    returns = []
    for i in range(runner.k):
        returns.append(evaluate(env, runner.greedy(ts, i), eval_seed(args), args.eval_episodes))
    returns = np.stack(returns)
    logger.log(step, {"eval/team_return": float(returns.mean())})
    if args.video:
        from ..record import record

        env1 = make_batch(runner.preset, 1, threads=1, **extra)
        pol = runner.greedy(ts, 0)
        record(
            env1,
            pol,
            1,
            video=out / "policy.mp4",
            rerun=out / "eval.rrd",
            seed=eval_seed(args),
            progress=args.progress,
        )
    return returns


def _write_summary(out: Path, runner: Runner, r: TrainResult) -> None:
    """``summary.json``: the result, and what reproduces it without the checkpoint
    (every Args field, the config overrides, the device and the versions)."""
    from ..atomic import write_json
    from .checkpoint import provenance

    args = runner.args
    summary = {
        "preset": runner.preset,
        "algo": args.algo,
        "backend": args.backend,
        "seeds": list(range(args.seed, args.seed + args.num_seeds)),
        "updates": r.updates,
        "finished": r.finished,
        "env_steps_per_seed": r.updates * args.num_envs * args.num_steps,
        "wall_time_s": r.wall_time,
        "env_steps_per_s": r.env_steps_per_s,
        # reward-shaping terms trained on; the evaluation ran without them
        "shaping_terms": list(runner.setup.shaping_terms),
        "device": md.device_kind(jax.devices()[0]),
        **provenance(runner),
    }
    if r.eval_returns is not None:
        summary["eval_team_return_mean"] = float(r.eval_returns.mean())
        summary["eval_team_return_per_seed"] = r.eval_returns.mean(-1).tolist()
    write_json(out / "summary.json", summary)


# ------------------------------------------------------------------------ 8. command line


def main(preset: str, argv: list[str], algo: str | None = None) -> int:
    """``mjmarl train PRESET --algo mappo|ippo [options]``: train and report; returns 0.

    Errors (unknown options, bad values, a bad checkpoint) raise ValueError.
    """
    prog = f"mjmarl train {preset}"
    try:
        args, given = parse_args(list(argv), prog)
    except SystemExit as e:  # -h
        return int(e.code or 0)
    if algo is not None and "algo" not in given:
        args = dataclasses.replace(args, algo=algo)
        given = given | {"algo"}
    return _report(train(preset, args, given))


def script_main(argv: list[str] | None = None) -> int:
    """``python training/train_mappo.py PRESET [options]`` (same options as ``mjmarl train``)."""
    argv = sys.argv[1:] if argv is None else argv
    try:
        args, given, preset = parse_args(list(argv), "train_mappo.py", with_preset=True)
        return _report(train(preset, args, given))
    except SystemExit as e:
        return int(e.code or 0)
    except (ValueError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


def _report(r: TrainResult) -> int:
    if not md.is_primary():  # multi-host: process 0 reports
        return 0
    status = "finished" if r.finished else f"stopped at update {r.updates}; continue with --resume"
    print(f"{status}: {r.out_dir}")
    print(f"  wall time {r.wall_time:.1f} s, {r.env_steps_per_s:.0f} env-steps/s")
    if r.eval_returns is not None:
        per_seed = ", ".join(f"{x:.3f}" for x in r.eval_returns.mean(-1))
        print(f"  eval team return {r.eval_returns.mean():.3f} (per seed: {per_seed})")
    print(f"  checkpoint {r.checkpoint}")
    return 0

"""The static setup of a PPO run, its training state, and acting (sampled and greedy).

**Agent groups** (a task with more than one :class:`~mjmarl.tasks.groups.AgentGroup`):
the actor is a :class:`~.networks.GroupPolicy` (one shared actor per group), the
actor's input statistics are kept per group over each group's own columns, and
minibatches keep the agent axis (a sample is one env step of every agent, so that
each group's actor takes its agents' slice).  MAPPO keeps **one** centralised
critic on the global state and the one-hot agent id: the state is the same joint
state for every agent, the id already tells the critic whose value (hence which
group's) it predicts, and one critic learns from every agent's samples.  IPPO's
critic sees the agent's own observation, whose columns mean different things per
group: one critic per group (:class:`~.networks.GroupCritic`).  A task of one
group trains exactly as before (same parameters, same numbers).

**Camera observations** (:mod:`.obs`): the observation is a dict; the functions
here normalise, and keep statistics of, its ``"state"`` entry only, and pass the
images on to the networks' encoders (``Setup.layout``).  MAPPO's critic input is
built from the global state (and, agent-specific, the state entry's kept
columns); IPPO's is the agent's whole observation, images included.
"""

from __future__ import annotations

import dataclasses
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.sharding import Mesh

from mjmarl.algos.ppo import normalize as norm
from mjmarl.algos.ppo.args import Args
from mjmarl.algos.ppo.losses import LossConfig
from mjmarl.algos.ppo.networks import Critic, GroupCritic, GroupPolicy, Policy, RecurrentCritic
from mjmarl.algos.ppo.obs import ObsLayout, as_inputs, state_of, with_state
from mjmarl.engine import seed_key
from mjmarl.util.arrays import pad_last

OBS_CLIP = 10.0  # normalised inputs are clipped to +-OBS_CLIP


@dataclasses.dataclass(frozen=True)
class Setup:
    """The static pieces of a run: shapes, networks, optimiser (closed over by jitted code)."""

    args: Args
    policy: Policy
    critic: Critic | RecurrentCritic
    optimizer: optax.GradientTransformation
    n_agents: int
    obs_dim: int
    critic_dim: int
    loss: LossConfig
    mesh: Mesh | None = None  # several devices: the env mesh the samples are split over
    #: the env's reward-shaping terms (Task.shaping_terms): task returns leave them out
    shaping_terms: tuple[str, ...] = ()
    #: --critic-input agent-specific: the observation columns the critic input keeps
    critic_obs_columns: tuple[int, ...] = ()
    #: the task's AgentGroup tuple when it has more than one group (else empty)
    groups: tuple = ()
    #: a camera env's observation entries (dict observations), else None
    layout: ObsLayout | None = None

    @property
    def grouped(self) -> bool:
        """One actor per agent group (the task has several groups)."""
        return bool(self.groups)

    @property
    def recurrent(self) -> bool:
        """GRU actor and critic (``--recurrent``)."""
        return self.args.recurrent

    @property
    def cfb(self) -> bool:
        """A Q(s, u) critic with the counterfactual baseline (``--algo cppo-cfb``)."""
        return self.args.algo == "cppo-cfb"

    @property
    def critic_net_dim(self) -> int:
        """Width of the critic network's input: the (normalised) critic input, and for
        cppo-cfb the joint action after it (:mod:`mjmarl.algos.ppo.cfb`)."""
        return self.critic_dim + (self.n_agents * self.policy.n if self.cfb else 0)

    def critic_example(self):
        """A zero critic input of one row, as the critic's init sees it (IPPO with a
        camera: the agent's dict observation)."""
        if self.layout is not None and self.args.algo == "ippo":
            return self.layout.example()
        return jnp.zeros((1, self.critic_net_dim), jnp.float32)

    @classmethod
    def make(cls, args: Args, env, mesh: Mesh | None = None, critic_task=None) -> Setup:
        """The setup of ``args`` for a :class:`~mjmarl.engine.BatchEnv` (on ``mesh``).

        ``critic_task``: the task whose observation columns an agent-specific critic
        input keeps (default the env's; a curriculum's stages take the target's)."""
        groups = tuple(env.groups) if env.grouped else ()
        if groups:
            policy = GroupPolicy.for_groups(groups, args.hidden, args.init_log_std, args.recurrent)
        else:
            policy = Policy.for_env(env, args.hidden, args.init_log_std, args.recurrent)
        obs_dim = int(env.observation_space.shape[0])
        state_dim = int(env.global_state_space.shape[0])
        cols = ()
        if args.algo != "ippo" and args.critic_input == "agent-specific" and not groups:
            from mjmarl.algos.ppo.critic_state import kept_columns

            cols = kept_columns(env.task if critic_task is None else critic_task)
        layout = ObsLayout.for_env(env, lidar=args.lidar_encoder == "conv")
        setup = cls.build(
            args, policy, env.n_agents, obs_dim, state_dim, mesh, cols, groups, layout
        )
        return dataclasses.replace(setup, shaping_terms=tuple(env.task.shaping_terms))

    @classmethod
    def build(
        cls,
        args: Args,
        policy: Policy,
        n: int,
        obs_dim: int,
        state_dim: int,
        mesh=None,
        critic_obs_columns: tuple[int, ...] = (),
        groups: tuple = (),
        layout: ObsLayout | None = None,
    ) -> Setup:
        """The setup of ``args`` for ``n`` agents with the given policy and input sizes.

        ``mesh`` (a multi-device run): the device mesh of :mod:`mjmarl.engine.multidevice`;
        ``critic_obs_columns``: the observation columns of an agent-specific critic input
        (:func:`mjmarl.algos.ppo.critic_state.kept_columns`); ``groups``: the task's
        agent groups when it has several (``policy`` is then a GroupPolicy); ``layout``:
        the observation entries (:meth:`ObsLayout.for_env`; with images the actor, and
        IPPO's critic, get an image encoder of ``args.cnn``)."""
        if groups:
            check_group_args(args, groups)
        if layout is not None and not layout.encoded:
            layout = None
        if layout is not None:
            if groups:
                what = "camera observations" if layout.has_images else "--lidar-encoder conv"
                raise ValueError(
                    f"{what} ({layout.describe()}) are not supported with agent "
                    f"groups ({[g.name for g in groups]}) by the PPO trainers"
                )
            if layout.state_dim != obs_dim:
                raise ValueError(
                    f"the observation's state entry has {layout.state_dim} columns, "
                    f"obs_dim is {obs_dim}"
                )
            policy = dataclasses.replace(policy, layout=layout, cnn=args.cnn)
        samples = args.num_envs * args.num_steps * n
        if args.recurrent and (args.num_envs * n) % args.num_minibatches:
            raise ValueError(
                f"--recurrent: the num_envs * n_agents = {args.num_envs * n} agent sequences "
                f"of a rollout do not split into --num-minibatches {args.num_minibatches}"
            )
        if samples % args.num_minibatches:
            raise ValueError(
                f"num_envs * num_steps * n_agents = {samples} samples per update do not split "
                f"into --num-minibatches {args.num_minibatches} equal minibatches"
            )
        critic_dim = obs_dim if args.algo == "ippo" else state_dim + n
        cols = tuple(int(c) for c in critic_obs_columns)
        if args.algo != "ippo" and args.critic_input == "agent-specific":
            critic_dim += len(cols)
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
        enc = {}
        if layout is not None and args.algo == "ippo":  # the critic sees the agent's obs
            enc = {"layout": layout, "cnn": args.cnn}
        critic = (
            RecurrentCritic(tuple(args.hidden), **enc)
            if args.recurrent
            else Critic(tuple(args.hidden), **enc)
        )
        if groups and args.algo == "ippo":
            critic = GroupCritic(policy.slices, tuple(args.hidden), args.recurrent)
        return cls(
            args, policy, critic, optimizer, n, obs_dim, critic_dim, loss, mesh,
            critic_obs_columns=cols, groups=tuple(groups), layout=layout,
        )  # fmt: skip


def check_group_args(args: Args, groups) -> None:
    """ValueError for the options a run with agent groups does not support, naming them."""
    names = [g.name for g in groups]
    if args.algo == "cppo-cfb":
        raise ValueError(
            f"--algo cppo-cfb does not support agent groups (this task has groups {names}): "
            "its counterfactual baseline enumerates one action space for every agent; "
            "use --algo mappo or ippo"
        )
    if args.critic_input == "agent-specific":
        raise ValueError(
            f"--critic-input agent-specific does not support agent groups (this task has "
            f"groups {names}): the kept observation columns mean different things per "
            "group; use --critic-input global"
        )
    lead = args.num_envs if args.recurrent else args.num_envs * args.num_steps
    if lead % args.num_minibatches:
        what = "num_envs" if args.recurrent else "num_envs * num_steps"
        raise ValueError(
            f"with agent groups a minibatch holds every agent of its env steps: {what} = "
            f"{lead} does not split into --num-minibatches {args.num_minibatches}"
        )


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
    reset: Any = None  # (B, N) bool, recurrent runs: hidden states zeroed before this step


class RNNCarry(NamedTuple):
    """The hidden states of a recurrent run's agents (leading shape (B, N))."""

    actor: jax.Array  # (B, N, H) GRU carry of the actor
    critic: jax.Array  # (B, N, H) GRU carry of the critic
    reset: jax.Array  # (B, N) bool: zero both before the next step (episode start, dead)


def init_rnn(setup: Setup, lead: tuple[int, ...]) -> RNNCarry:
    """Zero hidden states of agents of leading shape ``lead``, reset before their first step."""
    shape = lead + (setup.policy.hidden_size,)  # two buffers: the MJX update donates both
    return RNNCarry(
        jnp.zeros(shape, jnp.float32), jnp.zeros(shape, jnp.float32), jnp.ones(lead, bool)
    )


def next_reset(terminated, done):
    """Which hidden states a step's outcome resets: an agent's after its episode ended
    (``done``, (B,)) or while it is dead (``terminated`` (B, N) in an env going on)."""
    xp = np if isinstance(terminated, np.ndarray) else jnp
    return xp.logical_or(terminated, done[:, None])


def init_train_state(setup: Setup, key) -> TrainState:
    """A fresh training state of one seed."""
    k_actor, k_critic, key = jax.random.split(key, 3)
    c0 = setup.critic_example()
    if setup.recurrent:
        h0 = jnp.zeros((1, setup.policy.hidden_size), jnp.float32)
        critic = setup.critic.init(k_critic, h0, c0, jnp.zeros((1,), bool))
    else:
        critic = setup.critic.init(k_critic, c0)
    params = {"actor": setup.policy.init(k_actor, setup.obs_dim), "critic": critic}
    obs_stats = norm.init((setup.obs_dim,))
    if setup.grouped:  # each group's own columns
        obs_stats = {g.name: norm.init((g.obs_dim,)) for g in setup.groups}
    critic_stats = norm.init((setup.critic_dim,))
    if setup.grouped and setup.args.algo == "ippo":  # the critic sees the observation
        critic_stats = {g.name: norm.init((g.obs_dim,)) for g in setup.groups}
    return TrainState(
        params=params,
        opt_state=setup.optimizer.init(params),
        obs_stats=obs_stats,
        critic_stats=critic_stats,
        value_stats=norm.init(()),
        key=key,
        update=jnp.zeros((), jnp.int32),
    )


def init_train_states(setup: Setup, keys) -> TrainState:
    """Fresh training states of ``len(keys)`` seeds, stacked on a leading seed axis.

    ``lax.map``, not ``vmap``: a vmapped orthogonal init is one batched QR, whose
    LAPACK kernel on the CPU now and then never returns (XLA's thread pool; see
    docs/performance.md).  One QR per seed gives the same parameters."""
    return jax.lax.map(partial(init_train_state, setup), keys)


def seed_keys(args: Args):
    """``(K, 2)`` train keys and ``(K, 2)`` env keys: seed ``seed + k`` for seed slot k."""
    keys = jnp.stack([seed_key(args.seed + k) for k in range(args.num_seeds)])
    split = jax.vmap(jax.random.split)(keys)  # (K, 2, 2)
    return split[:, 0], split[:, 1]


# ------------------------------------------------------------------------ 3. acting


def critic_input(setup: Setup, obs, global_state):
    """MAPPO and CPPO-CFB: global state with each agent's one-hot id, per agent (with
    ``--critic-input agent-specific`` the kept columns of the agent's observation between
    them); IPPO: the agent's obs."""
    if setup.args.algo == "ippo":
        return obs
    obs = state_of(obs)
    n = setup.n_agents
    gs = jnp.broadcast_to(global_state[..., None, :], obs.shape[:-1] + global_state.shape[-1:])
    ids = jnp.broadcast_to(jnp.eye(n, dtype=obs.dtype), obs.shape[:-2] + (n, n))
    if setup.args.critic_input == "agent-specific":  # mjmarl.algos.ppo.critic_state
        own = obs[..., np.asarray(setup.critic_obs_columns, np.int32)]
        return jnp.concatenate([gs, own, ids], -1)
    return jnp.concatenate([gs, ids], -1)


def normalized_inputs(setup: Setup, stats, x, obs: bool = True):
    """``x`` standardised by ``stats`` (with ``--norm-obs``): one RunningStats, or a dict
    of them per agent group, each over its group's agents and own columns of the padded
    (..., N, D) ``x`` (the padding stays 0).  A dict observation: its state entry.

    ``obs``: ``x`` is an agent observation (not MAPPO's critic input): with the lidar
    encoder its lidar block stays raw (ranges in [0, 1], class ids), as
    :class:`~.networks.LidarCNN` takes it."""
    if not setup.args.norm_obs:
        return x
    if not isinstance(stats, dict):
        state = state_of(x)
        y = norm.normalize(stats, state, OBS_CLIP)
        lid = setup.layout.lidar if setup.layout is not None and obs else None
        if lid is not None:
            y = jnp.concatenate([y[..., : lid.start], state[..., lid.start :]], -1)
        return with_state(x, y)
    d = x.shape[-1]
    parts = []
    for g in setup.groups:
        y = norm.normalize(stats[g.name], x[..., g.start : g.stop, : g.obs_dim], OBS_CLIP)
        parts.append(pad_last(y, d))
    return jnp.concatenate(parts, -2)


def updated_stats(setup: Setup, stats, x, mask):
    """``stats`` (one RunningStats or a dict per group, as :func:`normalized_inputs`)
    merged with the rows of ``x`` (..., N, D) where ``mask`` (..., N) (a dict
    observation: its state entry)."""
    x = state_of(x)
    if not isinstance(stats, dict):
        return norm.update(stats, x, mask)
    return {
        g.name: norm.update(
            stats[g.name], x[..., g.start : g.stop, : g.obs_dim], mask[..., g.start : g.stop]
        )
        for g in setup.groups
    }


def act(setup: Setup, ts: TrainState, obs):
    """Sample one seed's actions for obs (B, N, D): ``(ts with a new key, raw, env actions)``."""
    key, sub = jax.random.split(ts.key)
    raw = setup.policy.sample(ts.params["actor"], normalized_inputs(setup, ts.obs_stats, obs), sub)
    return ts._replace(key=key), raw, setup.policy.to_env(raw)


def act_recurrent(setup: Setup, ts: TrainState, obs, global_state, rnn: RNNCarry):
    """:func:`act` of a recurrent run: ``(ts, raw, env actions, carries after the step)``.
    The critic steps too, so that its carry follows the episode as the actor's does."""
    key, sub = jax.random.split(ts.key)
    x = normalized_inputs(setup, ts.obs_stats, obs)
    h_a, out = setup.policy.step(ts.params["actor"], rnn.actor, x, rnn.reset)
    raw = setup.policy.sample_from(out, sub)
    c_raw = critic_input(setup, obs, global_state)
    c = normalized_inputs(setup, ts.critic_stats, c_raw, setup.args.algo == "ippo")
    h_c, _ = setup.critic.apply(ts.params["critic"], rnn.critic, c, rnn.reset)
    return ts._replace(key=key), raw, setup.policy.to_env(raw), RNNCarry(h_a, h_c, rnn.reset)


def greedy_actions(setup: Setup, params, obs_stats, obs):
    """The deterministic actions (Gaussian mean, clipped; or arg-max) of one seed."""
    return setup.policy.to_env(setup.policy.mode(params, normalized_inputs(setup, obs_stats, obs)))


def greedy_step(setup: Setup, params, obs_stats, carry, obs, reset):
    """Recurrent :func:`greedy_actions`: ``(carry, actions)``."""
    x = normalized_inputs(setup, obs_stats, obs)
    carry, out = setup.policy.step(params, carry, x, reset)
    return carry, setup.policy.to_env(setup.policy.mode_from(out))


class GreedyPolicy:
    """A ``policy(state, obs) -> actions`` callable of one trained seed (deterministic).

    A recurrent policy keeps each agent's hidden state between calls and resets it
    where an env starts an episode (``state.t == 0``, after a reset or an auto-reset)."""

    def __init__(self, setup: Setup, params, obs_stats, action_dtype):
        self.params, self.obs_stats, self.dtype = params, obs_stats, action_dtype
        self.recurrent, self.hidden = setup.recurrent, setup.policy.hidden_size
        self.carry = None
        fn = greedy_step if setup.recurrent else greedy_actions
        self._fn = jax.jit(partial(fn, setup))

    def __call__(self, state, obs) -> np.ndarray:
        obs = as_inputs(obs)
        if not self.recurrent:
            a = self._fn(self.params, self.obs_stats, obs)
            return np.asarray(a).astype(self.dtype)
        lead = state_of(obs).shape[:-1]
        if self.carry is None or self.carry.shape[:-1] != lead:
            self.carry = jnp.zeros(lead + (self.hidden,), jnp.float32)
        reset = jnp.broadcast_to((jnp.asarray(state.t) == 0)[:, None], lead)
        self.carry, a = self._fn(self.params, self.obs_stats, self.carry, obs, reset)
        return np.asarray(a).astype(self.dtype)

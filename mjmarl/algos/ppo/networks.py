"""Actor and critic networks, and the action distributions of the JAX PPO trainers.

**Actor** (shared by every agent: one set of parameters, applied to each
agent's own observation; the agent id is part of the observation when the task
has ``agent_id_obs``; a task of several agent groups gets one such actor per
group, :class:`GroupPolicy`, and IPPO one critic per group, :class:`GroupCritic`):

- continuous action boxes: a diagonal **Gaussian** in *normalised* action
  units with a state-independent, learned ``log_std``.  A raw sample ``u`` is
  what the loss scores (its log-probability is exact, the entropy analytic);
  the env receives ``clip(u, -1, 1)`` mapped affinely onto the box
  ``[low, high]`` of each channel (CleanRL's and MAPPO's clipped Gaussian, no
  tanh squashing).  The third channel of the ground tasks (pick / load-unload,
  ``[-1, 1]``, ``> 0`` means act) is simply one more channel of this Gaussian:
  the policy learns to push its mean above or below 0, and the deterministic
  action (the mean) acts exactly when the mean is positive.
- ``action_mode="discrete"`` (``Discrete(k)``): a **Categorical** over the
  ``k`` actions; the deterministic action is the arg-max.

**Critic**: an MLP to one scalar.  MAPPO feeds it the env's global state with
the agent's one-hot id appended (each agent gets its own value of the shared
state); IPPO feeds it the agent's local observation; CPPO-CFB appends the joint
action to MAPPO's input, so that it is a Q(s, u) (:mod:`.cfb`).  It predicts *normalised*
values (see :mod:`mjmarl.algos.ppo.normalize`).

Both are tanh MLPs with orthogonal initialisation (gain sqrt 2 in hidden
layers, 0.01 on the policy head, 1 on the value head), as in CleanRL's PPO.

**Recurrent** (``--recurrent``): the last hidden layer of each is a GRU cell
(:class:`RecurrentNet`: tanh layers of ``hidden[:-1]``, a GRU of ``hidden[-1]``
units, the same head).  A module call is ``(carry, x, reset) -> (carry, out)``;
``reset`` (bool, the leading shape of ``x``) zeroes the carry first: at an
episode's first step and while the agent is dead.

**Images** (an env with a camera, :mod:`.obs`): the actor's input is the dict
observation, and :class:`ObsEncoder` turns it into one feature vector before the
layers above: each image entry scaled to [0, 1] by its space's bounds (uint8 RGB
/ 255, depth as it is), a small CNN per entry (:class:`ImageCNN`: ``CNNConfig``
conv layers with ReLU, flattened, a ReLU dense layer of ``features`` units), the
features concatenated after the (normalised) state vector.  IPPO's critic encodes
its agent's observation the same way (its own CNNs); MAPPO's critic sees the
global state vector, no images.  Lidar readings are columns of the state vector
and go through the MLP like the rest of it, unless ``--lidar-encoder conv``:
then :class:`LidarCNN` turns the lidar block (unnormalised: ranges in [0, 1] and
hit classes one-hot, one channel each, a row of ``rays`` positions; circular
padding for a 360-degree fan, so that ray 0 and the last ray are neighbours) into
``lidar_features`` features that replace the block before the MLP.  Without
images and without the lidar encoder no encoder is built: the parameters are
exactly those of a state-only run.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from mjmarl.algos.ppo.args import CNNConfig
from mjmarl.algos.ppo.obs import STATE, ObsLayout
from mjmarl.util.arrays import pad_last

_LOG_2PI_E = math.log(2 * math.pi * math.e)


def _dense(features: int, gain: float) -> nn.Dense:
    return nn.Dense(
        features, kernel_init=nn.initializers.orthogonal(gain), bias_init=nn.initializers.zeros
    )


def _convs(x, channels, kernel: tuple, strides: tuple, padding: str):
    """ReLU conv layers of ``channels`` filters (called inside a compact module: the
    layers are its ``Conv_0``, ``Conv_1``, ...)."""
    for c in channels:
        conv = nn.Conv(
            c, kernel, strides=strides, padding=padding,
            kernel_init=nn.initializers.orthogonal(math.sqrt(2.0)),
            bias_init=nn.initializers.zeros,
        )  # fmt: skip
        x = nn.relu(conv(x))
    return x


class ImageCNN(nn.Module):
    """(M, H, W, C) float images in [0, 1] -> (M, features) (see :class:`CNNConfig`)."""

    cnn: CNNConfig

    @nn.compact
    def __call__(self, x):
        k, s = self.cnn.kernel, self.cnn.stride
        x = _convs(x, self.cnn.channels, (k, k), (s, s), "SAME")
        x = x.reshape(x.shape[0], -1)
        return nn.relu(_dense(self.cnn.features, math.sqrt(2.0))(x))


class LidarCNN(nn.Module):
    """(M, R) ranges in [0, 1] and (M, R) class ids (or None) -> (M, features): 1-D convs
    over the R rays (see :class:`CNNConfig`'s ``lidar_*`` fields)."""

    cnn: CNNConfig
    n_classes: int
    circular: bool

    @nn.compact
    def __call__(self, ranges, classes):
        x = ranges[..., None]
        if self.n_classes:
            ids = jnp.round(classes).astype(jnp.int32)
            x = jnp.concatenate([x, jax.nn.one_hot(ids, self.n_classes, dtype=x.dtype)], -1)
        k, s = self.cnn.lidar_kernel, self.cnn.lidar_stride
        x = _convs(x, self.cnn.lidar_channels, (k,), (s,), "CIRCULAR" if self.circular else "SAME")
        x = x.reshape(x.shape[0], -1)
        return nn.relu(_dense(self.cnn.lidar_features, math.sqrt(2.0))(x))


class ObsEncoder(nn.Module):
    """An observation (leading shape L) -> (L, features): the state vector (without its
    lidar block when the layout has one: :class:`LidarCNN` features instead, after
    it), then each image entry's :class:`ImageCNN` features (layout order)."""

    layout: ObsLayout
    cnn: CNNConfig

    @nn.compact
    def __call__(self, obs):
        state = obs[STATE] if isinstance(obs, dict) else obs
        lid = self.layout.lidar
        parts = [state]
        if lid is not None:
            lead = state.shape[:-1]
            block = state[..., lid.start : lid.start + lid.width].reshape(-1, lid.width)
            classes = block[:, lid.rays :] if lid.n_classes else None
            f = LidarCNN(self.cnn, lid.n_classes, lid.circular, name="lidar_cnn")(
                block[:, : lid.rays], classes
            )
            parts = [state[..., : lid.start], f.reshape(lead + f.shape[-1:])]
        for e in self.layout.images:
            x = obs[e.name]
            lead = x.shape[:-3]
            x = x.reshape((-1,) + x.shape[-3:]).astype(jnp.float32)
            span = e.high - e.low if e.high > e.low else 1.0  # one-class segmentation: 0
            x = (x - e.low) / span
            f = ImageCNN(self.cnn, name=f"cnn_{e.name}")(x)
            parts.append(f.reshape(lead + f.shape[-1:]))
        return jnp.concatenate(parts, -1)


def _encoded(layout: ObsLayout | None, cnn: CNNConfig | None, obs):
    """``obs`` through an :class:`ObsEncoder` of the calling module (a dict observation,
    or the lidar encoder), or ``obs`` itself (``layout`` None: no encoder)."""
    return obs if layout is None else ObsEncoder(layout, cnn)(obs)


class MLP(nn.Module):
    """tanh hidden layers, then a linear head of ``out`` features with init gain ``out_gain``."""

    hidden: Sequence[int]
    out: int
    out_gain: float

    @nn.compact
    def __call__(self, x):
        for h in self.hidden:
            x = nn.tanh(_dense(h, math.sqrt(2.0))(x))
        return _dense(self.out, self.out_gain)(x)


class GaussianActor(nn.Module):
    """Mean of each normalised action channel, and a learned state-independent log std."""

    hidden: Sequence[int]
    act_dim: int
    init_log_std: float
    layout: ObsLayout | None = None  # a dict observation: its encoder
    cnn: CNNConfig | None = None

    @nn.compact
    def __call__(self, obs):
        mean = MLP(self.hidden, self.act_dim, 0.01)(_encoded(self.layout, self.cnn, obs))
        init = nn.initializers.constant(self.init_log_std)
        log_std = self.param("log_std", init, (self.act_dim,))
        return mean, jnp.broadcast_to(log_std, mean.shape)


class CategoricalActor(nn.Module):
    """Logits of the ``n_actions`` discrete actions."""

    hidden: Sequence[int]
    n_actions: int
    layout: ObsLayout | None = None  # a dict observation: its encoder
    cnn: CNNConfig | None = None

    @nn.compact
    def __call__(self, obs):
        return MLP(self.hidden, self.n_actions, 0.01)(_encoded(self.layout, self.cnn, obs))


class Critic(nn.Module):
    """One (normalised) value per input row."""

    hidden: Sequence[int]
    layout: ObsLayout | None = None  # a dict observation: its encoder
    cnn: CNNConfig | None = None

    @nn.compact
    def __call__(self, x):
        return MLP(self.hidden, 1, 1.0)(_encoded(self.layout, self.cnn, x))[..., 0]


class RecurrentNet(nn.Module):
    """tanh layers of ``hidden[:-1]``, a GRU cell of ``hidden[-1]`` units, a linear head."""

    hidden: Sequence[int]
    out: int
    out_gain: float

    @nn.compact
    def __call__(self, carry, x, reset):
        carry = jnp.where(reset[..., None], 0.0, carry)
        for h in self.hidden[:-1]:
            x = nn.tanh(_dense(h, math.sqrt(2.0))(x))
        carry, y = nn.GRUCell(self.hidden[-1])(carry, x)
        return carry, _dense(self.out, self.out_gain)(y)


class RecurrentGaussianActor(nn.Module):
    """:class:`GaussianActor` with a GRU: ``(carry, obs, reset) -> (carry, (mean, log_std))``."""

    hidden: Sequence[int]
    act_dim: int
    init_log_std: float
    layout: ObsLayout | None = None  # a dict observation: its encoder
    cnn: CNNConfig | None = None

    @nn.compact
    def __call__(self, carry, obs, reset):
        obs = _encoded(self.layout, self.cnn, obs)
        carry, mean = RecurrentNet(self.hidden, self.act_dim, 0.01)(carry, obs, reset)
        init = nn.initializers.constant(self.init_log_std)
        log_std = self.param("log_std", init, (self.act_dim,))
        return carry, (mean, jnp.broadcast_to(log_std, mean.shape))


class RecurrentCategoricalActor(nn.Module):
    """:class:`CategoricalActor` with a GRU: ``(carry, obs, reset) -> (carry, logits)``."""

    hidden: Sequence[int]
    n_actions: int
    layout: ObsLayout | None = None  # a dict observation: its encoder
    cnn: CNNConfig | None = None

    @nn.compact
    def __call__(self, carry, obs, reset):
        obs = _encoded(self.layout, self.cnn, obs)
        return RecurrentNet(self.hidden, self.n_actions, 0.01)(carry, obs, reset)


class RecurrentCritic(nn.Module):
    """:class:`Critic` with a GRU: ``(carry, x, reset) -> (carry, value)``."""

    hidden: Sequence[int]
    layout: ObsLayout | None = None  # a dict observation: its encoder
    cnn: CNNConfig | None = None

    @nn.compact
    def __call__(self, carry, x, reset):
        x = _encoded(self.layout, self.cnn, x)
        carry, v = RecurrentNet(self.hidden, 1, 1.0)(carry, x, reset)
        return carry, v[..., 0]


def unroll(module: nn.Module, params, carry, xs, resets):
    """A recurrent module over a time-major sequence: ``(final carry, carries after each
    step (T, ..., H), outputs (T, ...))`` from ``carry`` (..., H), inputs ``xs``
    (T, ..., D) and ``resets`` (T, ...)."""

    def step(c, inp):
        x, r = inp
        c, out = module.apply(params, c, x, r)
        return c, (c, out)

    final, (carries, outs) = jax.lax.scan(step, carry, (xs, resets))
    return final, carries, outs


@dataclasses.dataclass(frozen=True)
class Policy:
    """The shared actor and its action distribution, for one env's action space.

    ``discrete`` selects the Categorical (``n`` actions) or the clipped Gaussian
    (``n`` channels, env box ``low``/``high``).  Methods take the actor's
    ``params`` and (already normalised) observations of any leading shape.
    """

    discrete: bool
    n: int
    hidden: tuple[int, ...]
    init_log_std: float = -0.5
    low: tuple[float, ...] = ()
    high: tuple[float, ...] = ()
    recurrent: bool = False  # a GRU actor: methods of the recurrent kind (``step``)
    #: a dict observation with images: the entries and their encoder (None: an array)
    layout: ObsLayout | None = None
    cnn: CNNConfig | None = None

    @classmethod
    def for_env(
        cls, env, hidden: Sequence[int], init_log_std: float, recurrent: bool = False
    ) -> Policy:
        """The policy for a :class:`~mjmarl.engine.BatchEnv`'s action space."""
        if env.discrete:
            n = int(env.action_space.n)
            return cls(True, n, tuple(hidden), init_log_std, recurrent=recurrent)
        low = tuple(float(x) for x in env.action_space.low)
        high = tuple(float(x) for x in env.action_space.high)
        return cls(False, len(low), tuple(hidden), init_log_std, low, high, recurrent)

    @property
    def hidden_size(self) -> int:
        """Units of the GRU (recurrent policies)."""
        return int(self.hidden[-1])

    @property
    def module(self) -> nn.Module:
        enc = {"layout": self.layout, "cnn": self.cnn}
        if self.recurrent:
            if self.discrete:
                return RecurrentCategoricalActor(self.hidden, self.n, **enc)
            return RecurrentGaussianActor(self.hidden, self.n, self.init_log_std, **enc)
        if self.discrete:
            return CategoricalActor(self.hidden, self.n, **enc)
        return GaussianActor(self.hidden, self.n, self.init_log_std, **enc)

    def init(self, key, obs_dim: int):
        if self.layout is not None:
            obs = self.layout.example()
        else:
            obs = jnp.zeros((1, obs_dim), jnp.float32)
        if self.recurrent:
            carry = jnp.zeros((1, self.hidden_size), jnp.float32)
            return self.module.init(key, carry, obs, jnp.zeros((1,), bool))
        return self.module.init(key, obs)

    def step(self, params, carry, obs, reset):
        """Recurrent policies: ``(carry, distribution parameters)`` of one step."""
        return self.module.apply(params, carry, obs, reset)

    def sample(self, params, obs, key):
        """A raw action per row: Gaussian sample (float, unclipped) or Categorical index."""
        return self.sample_from(self.module.apply(params, obs), key)

    def sample_from(self, out, key):
        """:meth:`sample` from the module's output ``out`` (logits or (mean, log_std))."""
        if self.discrete:
            return jax.random.categorical(key, out).astype(jnp.int32)
        mean, log_std = out
        return mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape)

    def mode(self, params, obs):
        """The deterministic raw action: the Gaussian mean or the most likely action."""
        return self.mode_from(self.module.apply(params, obs))

    def mode_from(self, out):
        """:meth:`mode` from the module's output ``out``."""
        if self.discrete:
            return jnp.argmax(out, -1).astype(jnp.int32)
        return out[0]

    def log_prob_entropy(self, params, obs, raw):
        """(log-probability of ``raw``, entropy of the distribution), per row."""
        return self.log_prob_entropy_from(self.module.apply(params, obs), raw)

    def log_prob_entropy_from(self, out, raw):
        """:meth:`log_prob_entropy` from the module's output ``out``."""
        if self.discrete:
            logp_all = jax.nn.log_softmax(out)
            logp = jnp.take_along_axis(logp_all, raw[..., None].astype(jnp.int32), -1)[..., 0]
            entropy = -jnp.sum(jnp.exp(logp_all) * logp_all, -1)
            return logp, entropy
        mean, log_std = out
        z = (raw - mean) * jnp.exp(-log_std)
        logp = jnp.sum(-0.5 * z * z - log_std - 0.5 * math.log(2 * math.pi), -1)
        entropy = jnp.sum(log_std + 0.5 * _LOG_2PI_E, -1)
        return logp, entropy

    def to_env(self, raw):
        """Raw actions as the env's actions: int32 indices, or clipped and mapped onto the box."""
        if self.discrete:
            return raw.astype(jnp.int32)
        low, high = np.asarray(self.low, np.float32), np.asarray(self.high, np.float32)
        u = jnp.clip(raw, -1.0, 1.0)
        return (0.5 * (high + low) + 0.5 * (high - low) * u).astype(jnp.float32)


# ------------------------------------------------------------------ agent groups


class _Apply:
    """A module-like view of a group network: ``apply(params, *inputs)`` as a flax
    module's (what :func:`unroll` and the losses call)."""

    def __init__(self, net):
        self.net = net

    def apply(self, params, *inputs):
        if len(inputs) == 1:
            return self.net.apply(params, inputs[0])
        return self.net.step(params, *inputs)


@dataclasses.dataclass(frozen=True)
class GroupPolicy:
    """One actor per agent group (:mod:`mjmarl.tasks.groups`): parameters shared by the
    agents of a group, not across groups.

    Methods take the padded arrays of the whole agent axis, as :class:`Policy`'s do
    (observations (..., N, D), raw actions (..., N, A) or (..., N)), with the agent
    axis second to last (last for discrete raw actions).  The actor of group ``g``
    sees its agents' first ``D_g`` observation columns and samples its own action
    space: ``A_g`` Gaussian channels (the raw action is padded with zeros up to
    ``A``, and so is the env action: the env ignores those channels) or ``n_g``
    Categorical logits (env actions ``0 .. n_g - 1``).  Log-probabilities and
    entropies of an agent come from its group's distribution.  Parameters are
    ``{group name: that actor's parameters}``.
    """

    #: per group: (name, first agent, agent after the last, observation columns D_g)
    slices: tuple[tuple[str, int, int, int], ...]
    policies: tuple[Policy, ...]  # the group's own actor (its action space)
    n: int  # padded width: action channels A, or the largest n_g (discrete)

    @classmethod
    def for_groups(
        cls, groups, hidden: Sequence[int], init_log_std: float, recurrent: bool = False
    ) -> GroupPolicy:
        """The policy of a task's :class:`~mjmarl.tasks.groups.AgentGroup` tuple."""
        pols = []
        for g in groups:
            if g.n_discrete is not None:
                pols.append(Policy(True, int(g.n_discrete), tuple(hidden), init_log_std,
                                   recurrent=recurrent))  # fmt: skip
            else:
                low = tuple(float(x) for x in g.action_low)
                high = tuple(float(x) for x in g.action_high)
                pols.append(Policy(False, len(low), tuple(hidden), init_log_std, low, high,
                                   recurrent))  # fmt: skip
        slices = tuple((g.name, int(g.start), int(g.stop), int(g.obs_dim)) for g in groups)
        return cls(slices, tuple(pols), max(p.n for p in pols))

    @property
    def discrete(self) -> bool:
        return self.policies[0].discrete

    @property
    def recurrent(self) -> bool:
        return self.policies[0].recurrent

    @property
    def hidden(self) -> tuple[int, ...]:
        return self.policies[0].hidden

    @property
    def hidden_size(self) -> int:
        return self.policies[0].hidden_size

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(s[0] for s in self.slices)

    @property
    def module(self) -> _Apply:
        return _Apply(self)

    def _each(self):
        return zip(self.slices, self.policies, strict=True)

    def init(self, key, obs_dim: int = 0):
        """``{group: actor parameters}`` (``obs_dim`` is unused: each group has its own)."""
        keys = jax.random.split(key, len(self.policies))
        return {s[0]: p.init(k, s[3]) for (s, p), k in zip(self._each(), keys, strict=True)}

    def apply(self, params, obs):
        """Each group's distribution parameters for its agents (a tuple, group order)."""
        return tuple(
            p.module.apply(params[name], obs[..., a:b, :d]) for (name, a, b, d), p in self._each()
        )

    def step(self, params, carry, obs, reset):
        """Recurrent: ``(carry (..., N, H), per-group distribution parameters)``."""
        carries, outs = [], []
        for (name, a, b, d), p in self._each():
            c, out = p.step(params[name], carry[..., a:b, :], obs[..., a:b, :d], reset[..., a:b])
            carries.append(c)
            outs.append(out)
        return jnp.concatenate(carries, -2), tuple(outs)

    def _join_raw(self, raws):
        if self.discrete:
            return jnp.concatenate(raws, -1)
        return jnp.concatenate([pad_last(r, self.n) for r in raws], -2)

    def _raw(self, raw, i: int):
        _, a, b, _ = self.slices[i]
        if self.discrete:
            return raw[..., a:b]
        return raw[..., a:b, : self.policies[i].n]

    def sample_from(self, outs, key):
        keys = jax.random.split(key, len(self.policies))
        return self._join_raw(
            [p.sample_from(o, k) for p, o, k in zip(self.policies, outs, keys, strict=True)]
        )

    def sample(self, params, obs, key):
        return self.sample_from(self.apply(params, obs), key)

    def mode_from(self, outs):
        return self._join_raw([p.mode_from(o) for p, o in zip(self.policies, outs, strict=True)])

    def mode(self, params, obs):
        return self.mode_from(self.apply(params, obs))

    def log_prob_entropy_from(self, outs, raw):
        pairs = [
            p.log_prob_entropy_from(o, self._raw(raw, i))
            for i, (p, o) in enumerate(zip(self.policies, outs, strict=True))
        ]
        return (
            jnp.concatenate([lp for lp, _ in pairs], -1),
            jnp.concatenate([e for _, e in pairs], -1),
        )

    def log_prob_entropy(self, params, obs, raw):
        return self.log_prob_entropy_from(self.apply(params, obs), raw)

    def to_env(self, raw):
        """Padded env actions: each group's own (zeros in the channels it does not own)."""
        if self.discrete:
            return raw.astype(jnp.int32)
        acts = [pad_last(p.to_env(self._raw(raw, i)), self.n) for i, p in enumerate(self.policies)]
        return jnp.concatenate(acts, -2)


@dataclasses.dataclass(frozen=True)
class GroupCritic:
    """IPPO with agent groups: one critic per group on its agents' own observation
    columns (inputs (..., N, D) padded, values (..., N)); parameters
    ``{group name: that critic's parameters}``.  Called as a flax critic module is:
    ``apply(params, x)``, or ``apply(params, carry, x, reset)`` when recurrent."""

    slices: tuple[tuple[str, int, int, int], ...]  # as GroupPolicy's: D_g = input width
    hidden: tuple[int, ...]
    recurrent: bool = False

    @property
    def net(self) -> nn.Module:
        return RecurrentCritic(self.hidden) if self.recurrent else Critic(self.hidden)

    def init(self, key, *inputs):
        """``{group: critic parameters}`` (``inputs`` as a flax init's: only their
        leading shape matters, each group has its own input width)."""
        keys = jax.random.split(key, len(self.slices))
        out = {}
        for (name, _, _, d), k in zip(self.slices, keys, strict=True):
            x = jnp.zeros((1, d), jnp.float32)
            if self.recurrent:
                h = jnp.zeros((1, self.hidden[-1]), jnp.float32)
                out[name] = self.net.init(k, h, x, jnp.zeros((1,), bool))
            else:
                out[name] = self.net.init(k, x)
        return out

    def apply(self, params, *inputs):
        net = self.net
        if not self.recurrent:
            (x,) = inputs
            return jnp.concatenate(
                [net.apply(params[n], x[..., a:b, :d]) for n, a, b, d in self.slices], -1
            )
        carry, x, reset = inputs
        carries, values = [], []
        for n, a, b, d in self.slices:
            c, v = net.apply(params[n], carry[..., a:b, :], x[..., a:b, :d], reset[..., a:b])
            carries.append(c)
            values.append(v)
        return jnp.concatenate(carries, -2), jnp.concatenate(values, -1)

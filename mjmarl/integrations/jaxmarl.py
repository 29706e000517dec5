"""JaxMARL's ``MultiAgentEnv`` over mjmarl's MJX backend: :class:`JaxMarlEnv`.

``JaxMarlEnv("picking-4ag", action_mode="discrete")`` is one env of a preset (with
Config overrides) behind JaxMARL's functional interface, so JaxMARL-style training
code (``jax.vmap(env.reset)(keys)``, ``jax.jit(jax.vmap(env.step))``, batchify /
unbatchify over ``env.agents``, ``dones["__all__"]``) runs on our tasks unmodified.
Everything is pure JAX on the MJX backend (``mjmarl.make_batch(name, 1, "mjx")``).

**Agents** are named as the PettingZoo wrapper names them, the task's
:attr:`~mjmarl.tasks.Task.agent_names` (``robot_0``, ``drone_3``, ...);
``agent_classes`` is ``{group: its agents}`` of the task's agent groups
(:mod:`mjmarl.tasks.groups`; one group, ``{agent_prefix: agents}``, for a team
of one kind).

**Spaces** (``jaxmarl.environments.spaces``, the same object for every agent of
a group): observations ``Box(obs_low, obs_high, (D_g,))`` float32 of the agent's
group; actions ``Discrete(n_g)`` int32 for ``action_mode="discrete"`` presets,
else ``Box(action_low, action_high, (A_g,))`` float32; the global state
``world_state_space = Box(task.state_low, task.state_high, (S,))``.  An agent's
observation is its row of the padded (N, D) array cut to its group's ``D_g``
entries, and its action fills the first ``A_g`` channels of the padded actions
(``state.obs`` keeps the padded (N, D) array).

**reset(key) -> (obs, state)**: a new episode drawn from ``key`` (a
``jax.random.PRNGKey`` or a typed ``jax.random.key``); it equals env ``i`` of
``mjmarl.make_batch(name, B, backend="mjx").reset(keys)`` for ``key = keys[i]``.

**step(key, state, actions, reset_state=None) -> (obs, state, rewards, dones,
infos)**, JaxMARL's semantics:

- ``actions``: a dict with an action for *every* agent (dead ones too: theirs are
  ignored); discrete actions are cast to int32 and clipped into ``0..n_g-1``,
  continuous ones clipped to the box by the task.  Nothing is checked for NaN
  under ``jit`` (a blown-up physics step is undone and truncates the episode).
- ``rewards[agent]`` float32 scalars; ``dones[agent]`` is ``terminated |
  truncated`` of that agent; ``dones["__all__"]`` that the episode ended (every
  agent terminated, ``max_steps`` reached, or the physics diverged).
- **Auto-reset**: when ``dones["__all__"]``, the returned ``obs`` and ``state``
  are the next episode's first (the MJX step resets inside itself, once); with
  ``reset_state`` given, that state (and ``get_obs(reset_state)``) is returned
  instead of the env's own new episode.
- **Randomness and keys**: every random draw (each new episode's layout) comes
  from the key chain that ``reset(key)`` seeds in ``state.env.key``; ``step``'s
  ``key`` is **not used**.  A trajectory is therefore a function of the reset key
  and the actions alone (the same as :class:`~mjmarl.engine.BatchEnv`'s).
- **Agents that die** (a coverage drone over a hazard) while the episode goes on:
  ``dones[agent]`` is True from the step of the death to the episode's end, their
  observation is all zeros and their reward 0 after the death step (that step has
  the death penalty), and their actions are ignored; ``state.done`` flags them.
- ``infos``: every leaf is a ``(num_agents,)`` array (so JaxMARL's IPPO
  ``info.reshape(NUM_ACTORS)`` works): ``terminated``, ``truncated``,
  ``returned_episode`` (the episode ended this step), ``episode_return`` (each
  agent's return of the episode so far, this step included: the finished
  episode's where ``returned_episode``), ``diverged`` and ``reward_terms`` (a dict
  of the task's named reward terms, which sum to the reward).

**Centralised critics**: :meth:`JaxMarlEnv.world_state` ``(state) -> (S,)`` is the
task's global state of the current step (``state.env.global_state``), with
``world_state_space``.  ``get_avail_actions`` gives all-True masks (discrete only:
every action is always available; a dead agent's is ignored).

**State** (:class:`JaxMarlState`, a JaxMARL ``State``): ``done`` (N,) agents
finished in the current episode, ``step`` control steps of the episode, ``env``
the engine's :class:`~mjmarl.engine.EnvState` of this one env (no batch axis:
MJX data, task state, key chain, return, global state) and ``obs`` (N, D).

**Design note: the MJX model.**  JaxMARL's ``step`` has no argument for the model
(``self`` is a static argument), so ``reset`` / ``step`` close over it and the
model's arrays become constants of the user's jitted function.  mjmarl's own
trainers pass the model as a jit argument (closing over it once made compiles
hang); for this adapter both were measured on small presets (B = 4, CPU): the
closure compiled as fast and its step ran faster (docs/performance.md, "JaxMARL
adapter"), so ``reset`` / ``step`` keep it.  :meth:`JaxMarlEnv.reset_sim` /
:meth:`JaxMarlEnv.step_sim` take the model (:attr:`JaxMarlEnv.sim`) as their
first argument for code that wants it passed in (large scenes, GPUs):
``jax.vmap(env.step_sim, in_axes=(None, 0, 0, 0))``.
"""

from __future__ import annotations

import sys
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from mjmarl.engine import BatchEnv, EnvState, make_batch
from mjmarl.tasks import Task
from mjmarl.util.arrays import pad_last

# importing jaxmarl sets sys.stdout / sys.stderr back to sys.__stdout__ /
# sys.__stderr__ (its MABrax module silences brax so); keep the caller's streams
_streams = sys.stdout, sys.stderr
try:
    from jaxmarl.environments.multi_agent_env import MultiAgentEnv, State
    from jaxmarl.environments.spaces import Box, Discrete
except ImportError as e:  # pragma: no cover - exercised without the extra
    raise ImportError(
        f"mjmarl.integrations.jaxmarl needs JaxMARL ({e}): pip install 'mjmarl[jaxmarl]'"
    ) from e
finally:
    sys.stdout, sys.stderr = _streams


__all__ = ["JaxMarlEnv", "JaxMarlState"]


@struct.dataclass
class JaxMarlState(State):
    """One env's state: JaxMARL's ``done`` (N,) bool (agents finished in the
    current episode) and ``step`` (control steps of the episode), the engine's
    ``env`` :class:`~mjmarl.engine.EnvState` without a batch axis, and ``obs``
    (N, D) float32, the observation of the current step."""

    env: EnvState
    obs: jax.Array


def _raw_key(key) -> jax.Array:
    """A (2,) uint32 key from a raw or a typed JAX PRNG key."""
    key = jnp.asarray(key)
    if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        key = jax.random.key_data(key)
    if key.shape != (2,) or key.dtype != jnp.uint32:
        raise ValueError(
            f"key must be one jax.random.PRNGKey (shape (2,) uint32), got {key.shape} {key.dtype}"
        )
    return key


def _first(tree):
    return jax.tree.map(lambda x: x[0], tree)


def _batch1(tree):
    return jax.tree.map(lambda x: x[None], tree)


class JaxMarlEnv(MultiAgentEnv):
    """One env of preset ``preset`` (Config ``overrides``), or of a
    :class:`~mjmarl.tasks.Task` instance, as a JaxMARL ``MultiAgentEnv`` on the
    MJX backend (see the module docs for the semantics).

    Attributes besides JaxMARL's: ``preset``, ``batch`` (the underlying one-env
    :class:`~mjmarl.engine.BatchEnv`), ``task``, ``max_steps``, ``sim`` and
    ``world_state_space``.
    """

    def __init__(self, preset: str | Task, **overrides):
        if isinstance(preset, Task):
            if overrides:
                raise ValueError(
                    f"config overrides {sorted(overrides)} need a preset name; a Task "
                    "instance comes with its Config"
                )
            self.batch = BatchEnv(preset, 1, "mjx")
            preset = preset.name
        else:
            self.batch = make_batch(preset, 1, backend="mjx", **overrides)
        task = self.task = self.batch.task
        super().__init__(num_agents=task.n_agents)
        self.preset = preset
        self.max_steps = task.max_steps
        self.agents = list(task.agent_names)
        self.a_to_i = {a: i for i, a in enumerate(self.agents)}
        self.groups = self.batch.groups
        self.observation_spaces, self.action_spaces = {}, {}
        #: per agent: its group's observation entries and action size (shape, or n)
        self._obs_cols, self._act_size = {}, {}
        for g in self.groups:
            obs_space = Box(g.obs_low, g.obs_high, (g.obs_dim,), jnp.float32)
            if self.batch.discrete:
                act_space = Discrete(g.n_discrete)
            else:
                act_space = Box(g.action_low, g.action_high, (g.act_dim,), jnp.float32)
            for a in g.agents:
                self.observation_spaces[a] = obs_space
                self.action_spaces[a] = act_space
                self._obs_cols[a] = g.obs_dim
                self._act_size[a] = g.n_discrete if self.batch.discrete else g.act_dim
        self.world_state_space = Box(task.state_low, task.state_high, (task.state_dim,))

    @property
    def name(self) -> str:
        return f"mjmarl_{self.preset}"

    @property
    def agent_classes(self) -> dict:
        """``{group: its agents}`` (:mod:`mjmarl.tasks.groups`)."""
        return {g.name: g.agents for g in self.groups}

    @property
    def sim(self):
        """The ``(mjx_model, data0)`` pytree that :meth:`reset_sim` / :meth:`step_sim` take."""
        return self.batch.sim

    # ------------------------------------------------------- JaxMARL interface
    @partial(jax.jit, static_argnums=(0,))
    def reset(self, key):
        return self.reset_sim(self.sim, key)

    @partial(jax.jit, static_argnums=(0,))
    def step(self, key, state: JaxMarlState, actions, reset_state: JaxMarlState | None = None):
        return self.step_sim(self.sim, key, state, actions, reset_state)

    def step_env(self, key, state: JaxMarlState, actions):
        """Not offered: mjmarl's MJX step resets an ended episode inside itself, so
        there is no step that leaves it in place; use :meth:`step`."""
        raise NotImplementedError(
            "JaxMarlEnv has no step without auto-reset (the MJX step resets ended "
            "episodes itself): use step(); dones['__all__'] marks an episode's end"
        )

    def get_obs(self, state: JaxMarlState) -> dict:
        """``{agent: (D_g,) observation}`` (the padded row cut to the agent's group)."""
        cols = self._obs_cols
        return {a: state.obs[i, : cols[a]] for i, a in enumerate(self.agents)}

    def get_avail_actions(self, state: JaxMarlState) -> dict:
        """All-True (n_g,) masks: every discrete action of an agent's group is
        always available."""
        if not self.batch.discrete:
            raise ValueError(
                f"get_avail_actions needs discrete actions; {self.preset} has Box actions "
                "(pass action_mode='discrete' where the task has it)"
            )
        return {a: jnp.ones((self.action_spaces[a].n,), bool) for a in self.agents}

    def world_state(self, state: JaxMarlState) -> jax.Array:
        """(S,) float32 global state of the current step, for centralised critics."""
        return state.env.global_state

    # ------------------------------------------------- the model as an argument
    def reset_sim(self, sim, key):
        """:meth:`reset` with the MJX model ``sim`` (:attr:`sim`) passed in."""
        env, obs = self.batch.pure_reset(sim, _raw_key(key)[None])
        env, obs = _first(env), obs[0]
        state = JaxMarlState(done=jnp.zeros((self.num_agents,), bool), step=env.t, env=env, obs=obs)
        return self.get_obs(state), state

    def step_sim(self, sim, key, state: JaxMarlState, actions, reset_state=None):
        """:meth:`step` with the MJX model ``sim`` (:attr:`sim`) passed in; ``key``
        is not used (see the module docs)."""
        del key
        out = self.batch.pure_step(sim, _batch1(state.env), self.action_array(actions)[None])
        env, obs, rew, term, trunc, info = _first(out)
        ended = info["done"]
        new = JaxMarlState(done=term & ~ended, step=env.t, env=env, obs=obs)
        if reset_state is not None:
            new = jax.tree.map(lambda r, s: jnp.where(ended, r, s), reset_state, new)
        n = self.num_agents
        finished = term | trunc
        rewards = {a: rew[i] for i, a in enumerate(self.agents)}
        dones = {a: finished[i] for i, a in enumerate(self.agents)}
        dones["__all__"] = ended
        infos = {
            "terminated": term,
            "truncated": jnp.broadcast_to(trunc, (n,)),
            "returned_episode": jnp.broadcast_to(ended, (n,)),
            "episode_return": info["episode_return"],
            "diverged": jnp.broadcast_to(info["diverged"], (n,)),
            "reward_terms": dict(info["reward_terms"]),
        }
        return self.get_obs(new), new, rewards, dones, infos

    # ---------------------------------------------------------------- helpers
    def action_array(self, actions) -> jax.Array:
        """JaxMARL's ``{agent: action}`` dict as the engine's (N,) int32 or padded
        (N, A) float32 array (an agent's ``A_g`` channels first, zeros after); a
        missing agent or a wrong size for the agent's group raises ValueError."""
        missing = [a for a in self.agents if a not in actions]
        unknown = [a for a in actions if a not in self.a_to_i]
        if missing or unknown:
            raise ValueError(
                f"actions need one entry per agent of {self.agents} (dead agents' are "
                f"ignored); missing {missing}, unknown {unknown}"
            )
        discrete = self.batch.discrete
        width = self.task.act_dim
        rows = []
        for a in self.agents:
            x = jnp.asarray(actions[a])
            shape = () if discrete else (self._act_size[a],)
            if x.size != int(np.prod(shape)):
                raise ValueError(f"action of {a!r} must have shape {shape}, got {x.shape}")
            x = x.reshape(shape)
            if discrete:
                x = jnp.clip(x.astype(jnp.int32), 0, self._act_size[a] - 1)
            else:
                x = pad_last(x.astype(jnp.float32), width)
            rows.append(x)
        stacked = jnp.stack(rows)
        return stacked.astype(jnp.int32 if discrete else jnp.float32)

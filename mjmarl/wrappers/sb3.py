"""Stable-Baselines3 ``VecEnv`` over the batched CPU core: one slot per agent.

:class:`MjMarlVecEnv` (also ``mjmarl.sb3_vec_env(name, num_envs, seed=...)``)
runs ``B = num_envs`` envs of ``N`` agents in one :class:`~mjmarl.engine.BatchEnv`
and shows SB3 ``B * N`` independent *slots*, so a single SB3 policy is shared by
every agent (parameter sharing; each agent sees its own observation, which
carries its one-hot id when ``agent_id_obs`` is on).

**Slot layout.**  Env-major: slot ``s = b * N + n`` is agent ``n`` of env ``b``
(:meth:`MjMarlVecEnv.slot`, :meth:`MjMarlVecEnv.env_agent`).  Observations are
``(B * N, D)`` float32, rewards ``(B * N,)`` float32 (each agent's own reward),
actions ``(B * N, A)`` float32 for Box tasks or ``(B * N,)`` integers for
``action_mode="discrete"`` presets (``Discrete(k)``; ``(B * N, 1)`` is accepted
too).  ``num_envs`` (SB3's name) is the number of slots; the number of batched
envs is :attr:`MjMarlVecEnv.num_batch_envs`, the agents per env that have slots
:attr:`MjMarlVecEnv.n_agents`.

**Cameras.**  On a camera env (``camera="rgb"`` etc.; :attr:`MjMarlVecEnv.image_keys`)
the observation space is a ``Dict`` of ``"state"`` (``(D,)`` float32) and the
camera's image entries (``"rgb"`` ``(H, W, 3)`` uint8, ``"depth"`` ``(H, W, 1)``
float32, ``"segmentation"`` ``(H, W, 1)`` uint8), the layout of the PettingZoo
env's; observations are dicts of ``(B * N, ...)`` arrays and a
``terminal_observation`` is a dict of one slot's entries (so the BatchEnv must keep
``final_images=True``).  Train them with SB3's ``MultiInputPolicy``: SB3 wraps the
env in ``VecTransposeImage`` for the RGB entry by itself, and ``VecNormalize`` takes
``norm_obs_keys=["state"]``; ``mjmarl train PRESET --algo sb3-ppo`` uses
:class:`mjmarl.algos.sb3_extractor.CameraExtractor`, a small CNN per image entry.
A task of several agent groups has no camera.

**Agent groups** (:mod:`mjmarl.tasks.groups`).  One SB3 policy has one
observation and one action space, so a task with several agent groups (a team
of robots and drones) needs one of two choices, else ``ValueError`` naming the
groups:

- ``group="robot"`` serves one group: ``N = N_g`` slots per env, slot ``b * N_g
  + j`` is agent ``j`` of the group in env ``b``, with the group's own spaces
  (``D_g`` observation entries, ``A_g`` action channels or ``Discrete(n_g)``).
  The other groups' actions come from ``others``: a callable ``others(obs) ->
  {group: actions}`` given ``{group: (B, N_h, D_h)}`` observations of every
  *other* group (the current step's, dead agents' all zero) and returning their
  ``(B, N_h, A_h)`` float (or ``(B, N_h)`` int) actions, checked like the slots'
  own.  The default ``others=None`` gives them zeros (discrete: action 0), the
  no-op of the shipped tasks (no motion, no task action).  Rewards, dones and
  infos are those of the served agents; ``global_state()`` is still the whole
  team's.
- ``pad=True`` gives every agent a slot with the task's padded spaces: an agent
  of group ``g`` sees its ``D_g`` entries followed by zeros and only its first
  ``A_g`` action channels act (the rest are ignored by the task), so one shared
  policy must tell the kinds apart from the observation (e.g. ``agent_id_obs``
  or the zero padding) and its outputs in another group's channels have no
  effect on (and get no gradient signal from) the env.  Discrete tasks whose
  groups have different numbers of actions cannot be padded (a shared
  ``Discrete`` policy would pick actions a group lacks): use ``group=``.

A task of one group needs neither (``group=`` may name its one group).

**Dones.**  The core resets an env inside ``step`` when its episode ends (all
agents terminated, or ``max_steps`` reached).  A slot reports ``done=True``
exactly once per agent-episode:

- when its env's episode ends, for every agent still alive; or
- when the agent alone is terminated while its env goes on (a coverage drone
  that died over a hazard).

A done slot's info holds ``terminal_observation`` (the core's
``info["final_obs"]`` of that agent: the observation reached before any
reset), ``TimeLimit.truncated`` (``True`` when the env hit ``max_steps`` and the
agent itself was not terminated, so SB3 bootstraps the value of
``terminal_observation``; ``False`` on termination) and ``agent_return`` (the
agent's return over the agent-episode, from the core).  Every slot of an env
whose episode ended this step also gets ``env_done=True`` and ``team_return``
(the sum of the env's agents' returns).

**Dead agents.**  After its done, a terminated agent whose env continues is
*dead*: its slot keeps receiving an all-zero observation and reward 0, reports
``done=False``, and its actions are ignored (replaced by zeros, the no-op,
before the step; they are still validated) until its env's episode ends.  At
that end the dead slot does **not** report a second done: the step's
observation is simply the new episode's first observation and the slot is
alive again.  Consequences for SB3's bookkeeping, exactly:

- :class:`~stable_baselines3.common.vec_env.VecMonitor` records one episode per
  agent-episode; its return ``r`` equals the agent's return (the dead steps
  add 0), so ``ep_rew_mean`` is the mean per-agent return.  Its length ``l``
  of an agent's *first* episode ends at the death; the dead steps are counted
  into the length of that slot's *next* episode (VecMonitor counts every step
  of every slot).
- In PPO's rollouts the dead steps are transitions from the zero observation
  with reward 0 (no agent ever sees an all-zero observation while alive); the
  death itself is a true terminal transition, so no live state bootstraps from
  a dead one.

``info["alive"]`` (per slot) tells whether the agent is alive after the step.

**Seeding.**  ``MjMarlVecEnv(..., seed=s)`` makes the first :meth:`reset` use
the key :func:`mjmarl.engine.seed_key` gives ``s`` (``jax.random.PRNGKey(s)``
below 2**32; split into the ``B`` env keys, as
:meth:`BatchEnv.reset` does); :meth:`seed` sets the key of the next reset the
same way (SB3 calls it when a model is built with ``seed=``).  A reset without
a new seed draws the next seed from a NumPy generator owned by the env (seeded
by the last seed; never global state), and the core's auto-resets advance
per-env JAX keys, so a run is a function of its seeds and actions alone.
``seed()`` returns the seed once per slot.

**Attributes and methods of slots.**  :meth:`get_attr`, :meth:`set_attr` and
:meth:`env_method` address per-slot views with ``env_index``, ``agent_index``,
``agent`` (its name, e.g. ``robot_1``), ``observation_space``,
``action_space``, ``render_mode``, ``alive``, and the methods ``render()``
(the frame of the slot's env), ``global_state()`` (its env's ``(S,)`` global
state) and ``get_wrapper_attr(name)``; any other name is looked up on the
shared :class:`~mjmarl.engine.BatchEnv` (``task``, ``n_agents``,
``global_state_space``, ...).  :meth:`set_attr` stores the value on the slot
views only (it changes nothing in the simulation) and refuses the read-only
names above.  :meth:`env_is_wrapped` is ``False`` for every slot: there is no
per-slot ``gymnasium`` env to wrap.

**Rendering.**  :meth:`render` (``"rgb_array"``) tiles one frame per batched
env (not per slot) drawn by :class:`mjmarl.viz.render.FrameRenderer`;
:meth:`get_images` returns one frame per slot (the slots of an env share
theirs).  With ``render_mode=None`` they still render on request.

**Validation.**  :meth:`step_async` raises ``ValueError`` for a wrong shape or
dtype, a non-finite value or an out-of-range discrete action, naming the slot
with its env and agent.  Continuous values outside the action box are clipped
by the core.

**Pickling.**  ``pickle`` and ``copy.deepcopy`` carry the preset (or the
BatchEnv's own recipe), overrides, seeds and seed generator, the current states
of all envs, the dead-agent mask, render settings, attributes set on slots and
the served group (with ``others``, which must then be picklable itself);
the copy rebuilds its simulator and steps on exactly as the original would.  So
the env can be sent to SB3's ``SubprocVecEnv`` workers or saved with a model's
training state.

The env works under ``VecMonitor`` and ``VecNormalize``.  Stable-Baselines3
(``pip install stable-baselines3``) is imported when :class:`MjMarlVecEnv` is
first used, not when this module (or :mod:`mjmarl`) is imported.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from gymnasium import spaces

from mjmarl.engine import BatchEnv, EnvState, check_seed, make_batch, seed_key
from mjmarl.engine.batch import STATE

# MjMarlVecEnv is defined on first access (module __getattr__, below)
__all__ = ["MjMarlVecEnv", "sb3_vec_env"]  # noqa: F822

_READ_ONLY = ("env_index", "agent_index", "agent", "observation_space", "action_space", "alive")


class _Slot:
    """What :meth:`MjMarlVecEnv.get_attr` and friends see of one slot."""

    def __init__(self, vec: _SlotVecEnv, env_index: int, agent_index: int):
        object.__setattr__(self, "_vec", vec)
        object.__setattr__(self, "env_index", env_index)
        object.__setattr__(self, "agent_index", agent_index)
        object.__setattr__(self, "agent", vec.core.agent_names[agent_index])

    @property
    def observation_space(self) -> spaces.Space:
        return self._vec.observation_space

    @property
    def action_space(self) -> spaces.Space:
        return self._vec.action_space

    @property
    def render_mode(self) -> str | None:
        return self._vec._render_mode

    @property
    def alive(self) -> bool:
        return not bool(self._vec._dead[self.env_index, self.agent_index])

    def render(self) -> np.ndarray:
        """(H, W, 3) uint8 frame of this slot's env."""
        return self._vec._frame(self.env_index)

    def global_state(self) -> np.ndarray:
        """(S,) global state of this slot's env."""
        self._vec._need_reset()
        return np.asarray(self._vec.state.global_state)[self.env_index].copy()

    def get_wrapper_attr(self, name: str) -> Any:
        return getattr(self, name)

    def __getattr__(self, name: str) -> Any:  # only called when normal lookup fails
        if name.startswith("__"):
            raise AttributeError(name)
        try:
            return getattr(self._vec.core, name)
        except AttributeError:
            raise AttributeError(
                f"slot {self._vec.slot(self.env_index, self.agent_index)} (env {self.env_index}, "
                f"agent {self.agent_index}) has no attribute {name!r}"
            ) from None

    def __setattr__(self, name: str, value: Any) -> None:
        if name in _READ_ONLY or name == "render_mode":
            raise AttributeError(f"{name!r} of an mjmarl SB3 slot is read-only")
        object.__setattr__(self, name, value)


class _SlotVecEnv:
    """SB3 VecEnv with one slot per agent of ``num_envs`` batched envs (see module docs).

    ``env`` is a preset name (``overrides`` replace its Config fields) or an
    existing :class:`~mjmarl.engine.BatchEnv` (then ``num_envs`` must be None or
    match it).  ``threads`` is the MuJoCo thread count of a new BatchEnv;
    ``render_mode`` is None or ``"rgb_array"``, ``render_size`` the frame
    ``(width, height)``.  ``group`` / ``others`` / ``pad`` choose how a task of
    several agent groups is served (module docs, "Agent groups").
    """

    def __init__(
        self,
        env: str | BatchEnv,
        num_envs: int | None = None,
        *,
        seed: int = 0,
        render_mode: str | None = None,
        render_size: tuple[int, int] = (240, 240),
        threads: int | None = None,
        group: str | None = None,
        others=None,
        pad: bool = False,
        **overrides,
    ):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if isinstance(env, BatchEnv):
            if overrides or threads is not None:
                raise ValueError("config overrides and threads need a preset name, not a BatchEnv")
            if num_envs is not None and num_envs != env.num_envs:
                raise ValueError(f"num_envs={num_envs} but the BatchEnv has {env.num_envs} envs")
            if env.backend_name != "cpu":
                raise ValueError(
                    f"MjMarlVecEnv needs a backend='cpu' BatchEnv, got {env.backend_name!r}"
                )
            core = env
            self.preset: str | None = None
        elif isinstance(env, str):
            core = make_batch(
                env, 1 if num_envs is None else num_envs, threads=threads, **overrides
            )
            self.preset = env
        else:
            raise ValueError(f"env must be a preset name or a BatchEnv, got {type(env).__name__}")
        if core.camera is not None and not core.final_images:
            raise ValueError(
                "MjMarlVecEnv needs the camera images of the frames episodes end in (SB3's "
                "terminal_observation), and this BatchEnv was made with final_images=False"
            )
        self.core = core
        self.overrides = dict(overrides)
        self.num_batch_envs = core.num_envs
        self.discrete = core.discrete
        obs_space, act_space = self._served(group, others, pad)
        #: the image entries of a camera env's dict observations (empty: vectors)
        self.image_keys = tuple(core.image_spaces)
        if self.image_keys:  # a task of agent groups has no camera (its config refuses one)
            obs_space = core.agent_observation_space
        #: agents per env that have slots (the served group's, else the task's)
        self.n_agents = self._stop - self._first
        self._render_mode = render_mode
        self.render_size = tuple(int(v) for v in render_size)
        self._seed = check_seed(seed)
        self._rng = np.random.default_rng(self._seed)
        self._pending_seed: int | None = self._seed
        self.state: EnvState | None = None
        self._dead = np.zeros((self.num_batch_envs, self.core.n_agents), bool)
        self._actions: np.ndarray | None = None
        self._renderer = None
        self._frames: dict[int, np.ndarray] = {}
        self._slots = self._make_slots()
        super().__init__(len(self._slots), obs_space, act_space)

    def _served(self, group, others, pad) -> tuple[spaces.Space, spaces.Space]:
        """Check the group choice (module docs) and set the served agents; returns
        the slots' observation and action spaces."""
        core = self.core
        groups = core.groups
        names = [g.name for g in groups]
        if others is not None and not callable(others):
            raise ValueError(f"others must be a callable obs -> {{group: actions}}, got {others!r}")
        #: the served group (None: every agent has a slot)
        self.group = None
        self._others = others
        self._first, self._stop, self._obs_cols = 0, core.n_agents, core.task.obs_dim
        if group is not None:
            if pad:
                raise ValueError("choose group=... (one group's agents) or pad=True, not both")
            if group not in names:
                raise ValueError(f"unknown agent group {group!r}; this env's groups are {names}")
        if not core.grouped:
            if others is not None:
                raise ValueError("others= needs a task of several agent groups")
            return core.observation_space, core.action_space
        if group is None and not pad:
            raise ValueError(
                f"this task has agent groups {names} with their own spaces: pass group=<one "
                "of them> to serve one group (the others act through others=) or pad=True "
                "for every agent on the padded spaces (see mjmarl.wrappers.sb3)"
            )
        if pad:
            if others is not None:
                raise ValueError("others= needs group=...: with pad=True every agent has a slot")
            counts = {g.name: g.n_discrete for g in groups}
            if self.discrete and len(set(counts.values())) > 1:
                raise ValueError(
                    f"pad=True cannot serve discrete groups with different numbers of actions "
                    f"{counts}: pass group=<one of {names}>"
                )
            return core.observation_space, core.action_space
        g = groups[names.index(group)]
        self.group = group
        self._first, self._stop, self._obs_cols = g.start, g.stop, g.obs_dim
        return core.group_spaces[group]

    # -------------------------------------------------------------- pickling
    _SLOT_FIELDS = ("_vec", "env_index", "agent_index", "agent")

    def __getstate__(self):
        d = self.__dict__.copy()
        d["_renderer"], d["_frames"] = None, {}
        d["_slots"] = [
            {k: v for k, v in vars(s).items() if k not in self._SLOT_FIELDS} for s in self._slots
        ]
        if self.state is not None:
            d["state"] = self.core.state_to_host(self.state)
        return d

    def __setstate__(self, d):
        extras = d["_slots"]
        self.__dict__.update(d)  # core: rebuilt by BatchEnv's own pickling
        self._slots = self._make_slots()
        for slot, attrs in zip(self._slots, extras, strict=True):
            for k, v in attrs.items():
                object.__setattr__(slot, k, v)
        if d["state"] is not None:
            self.state = self.core.state_from_host(d["state"])

    def _make_slots(self) -> list[_Slot]:
        b, n = np.divmod(np.arange(self.num_batch_envs * self.n_agents), self.n_agents)
        return [_Slot(self, int(i), self._first + int(j)) for i, j in zip(b, n, strict=True)]

    # ---------------------------------------------------------------- layout
    def slot(self, env_index: int, agent_index: int) -> int:
        """Slot of agent ``agent_index`` (on the task's agent axis) of env
        ``env_index``: ``b * N + n`` (``n`` counted within the served group)."""
        j = int(agent_index) - self._first
        if not 0 <= j < self.n_agents:
            raise ValueError(
                f"agent {agent_index} has no slot: this VecEnv serves agents "
                f"{self._first}..{self._stop - 1} (group {self.group!r})"
            )
        return int(env_index) * self.n_agents + j

    def env_agent(self, slot: int) -> tuple[int, int]:
        """``(env_index, agent_index)`` of ``slot`` (the agent on the task's axis)."""
        b, n = divmod(int(slot), self.n_agents)
        return b, self._first + n

    @property
    def alive(self) -> np.ndarray:
        """(B, N) bool: which agents with slots are alive (not dead, see the module docs)."""
        return ~self._dead[:, self._first : self._stop]

    def _where(self, slot: int) -> str:
        b, n = self.env_agent(slot)
        return f"slot {slot} (env {b}, agent {n} {self._slots[slot].agent!r})"

    # ------------------------------------------------------------- stepping
    def reset(self) -> np.ndarray:
        """Reset every env; returns the ``(B * N, D)`` observations (seeding: module docs)."""
        if any(self._options):
            raise ValueError(f"mjmarl envs take no reset options, got {self._options[0]!r}")
        seed = self._pending_seed
        if seed is None:
            seed = int(self._rng.integers(0, 2**31 - 1))
        else:
            self._rng = np.random.default_rng(seed)
        self._pending_seed = None
        self._reset_seeds()
        self._reset_options()
        self.state, obs = self.core.reset(seed_key(seed))
        obs = _host(obs)
        self._dead = np.zeros((self.num_batch_envs, self.core.n_agents), bool)
        self._actions = None
        self._frames.clear()
        self.reset_infos = [
            {"env_index": s.env_index, "agent_index": s.agent_index, "seed": seed}
            for s in self._slots
        ]
        return self._slot_obs(obs)

    def _slot_obs(self, obs):
        """The slots' (num_slots, D) observations of the (B, N, D) padded ones (the
        other groups' kept for ``others``); a camera env's dicts entry by entry."""
        if isinstance(obs, dict):
            return {k: v.reshape((self.num_envs,) + v.shape[2:]) for k, v in obs.items()}
        if self.group is None:
            return obs.reshape(self.num_envs, -1)
        self._obs = obs
        return obs[:, self._first : self._stop, : self._obs_cols].reshape(self.num_envs, -1)

    def step_async(self, actions: np.ndarray) -> None:
        self._need_reset()
        acts = self._check(actions)
        if self.group is not None:
            acts = self._with_others(acts)
        self._actions = acts

    def _with_others(self, acts: np.ndarray) -> np.ndarray:
        """The padded (B, N, ...) actions: the slots' ``acts`` and the other groups'
        (from ``others``, or zeros; module docs)."""
        core = self.core
        split = core.split_obs(self._obs)
        other = {g: o for g, o in split.items() if g != self.group}
        if self._others is None:
            b = self.num_batch_envs
            theirs = {
                g.name: np.zeros((b, g.count), np.int32)
                if self.discrete
                else np.zeros((b, g.count, g.act_dim), np.float32)
                for g in core.groups
                if g.name in other
            }
        else:
            theirs = self._others(other)
            if not isinstance(theirs, dict) or set(theirs) != set(other):
                raise ValueError(
                    f"others(obs) must return a dict of actions of the groups {sorted(other)}, "
                    f"got {type(theirs).__name__}"
                    + (f" with keys {sorted(theirs)}" if isinstance(theirs, dict) else "")
                )
        padded = core.check_actions(core.join_actions({**theirs, self.group: acts}))
        if self._dead.any():
            padded[self._dead] = 0  # as for the slots: dead agents' actions are ignored
        return padded

    def step_wait(self):
        if self._actions is None:
            raise ValueError("step_wait() without a pending step_async(actions)")
        acts, self._actions = self._actions, None
        state, obs, rew, term, trunc, info = self.core.step_unchecked(self.state, acts)
        self.state = state
        self._frames.clear()
        obs = _host(obs)
        rew = np.array(rew, np.float32)
        term = np.asarray(term, bool)
        trunc = np.asarray(trunc, bool)
        env_done = np.asarray(info["done"], bool)
        was_dead = self._dead
        done = (term | env_done[:, None]) & ~was_dead
        rew[was_dead] = 0.0
        dead = (was_dead | term) & ~env_done[:, None]
        for v in obs.values() if isinstance(obs, dict) else (obs,):
            v[dead] = 0
        self._dead = dead
        first, stop, cols = self._first, self._stop, self._obs_cols
        if self.group is not None:  # the served group's agents only
            rew, done, term = rew[:, first:stop], done[:, first:stop], term[:, first:stop]
            dead = dead[:, first:stop]
        infos: list[dict[str, Any]] = [{"alive": not d} for d in dead.reshape(-1)]
        if done.any() or env_done.any():
            final = info["final_obs"]
            if isinstance(final, dict):  # a camera env (no agent groups)
                final = {k: np.asarray(v) for k, v in final.items()}
                final[STATE] = final[STATE].astype(np.float32, copy=False)
            else:
                final = np.asarray(final, np.float32)[:, first:stop, :cols]

            ret = np.asarray(info["episode_return"], np.float32)
            team = ret.sum(-1)
            ret = ret[:, first:stop]
            n_ag = self.n_agents
            for b in np.flatnonzero(env_done):
                for n in range(n_ag):
                    infos[b * n_ag + n].update(env_done=True, team_return=float(team[b]))
            for b, n in np.argwhere(done):
                infos[b * n_ag + n].update(
                    terminal_observation=_slot_entry(final, b, n),
                    **{"TimeLimit.truncated": bool(trunc[b] and not term[b, n])},
                    agent_return=float(ret[b, n]),
                )
        return self._slot_obs(obs), rew.reshape(-1), done.reshape(-1), infos

    def _need_reset(self) -> None:
        if self.state is None:
            raise ValueError("call reset() before stepping (or reading the state of) the env")

    def _check(self, actions) -> np.ndarray:
        """Actions as the core's (B, N, ...) array, or ValueError naming the slot."""
        a = np.asarray(actions)
        s = self.num_envs
        if self.discrete:
            if a.shape == (s, 1):
                a = a[:, 0]
            if a.shape != (s,):
                raise ValueError(
                    f"actions must have shape (num_slots,) = ({s},) (one Discrete action per "
                    f"slot, slot = env * {self.n_agents} + agent), got {a.shape}"
                )
            if a.dtype.kind not in "iu":
                raise ValueError(f"discrete actions must be integers, got dtype {a.dtype}")
            k = self.action_space.n
            bad = (a < 0) | (a >= k)
            if bad.any():
                i = int(np.flatnonzero(bad)[0])
                raise ValueError(
                    f"discrete action {a[i]} of {self._where(i)} is outside 0..{k - 1}"
                )
            out = a.astype(np.int32).reshape(self.num_batch_envs, self.n_agents)
            dead = self._dead[:, self._first : self._stop]
        else:
            shape = (s,) + self.action_space.shape
            if a.shape != shape:
                raise ValueError(
                    f"actions must have shape (num_slots, act_dim) = {shape} (slot = env * "
                    f"{self.n_agents} + agent), got {a.shape}"
                )
            if a.dtype.kind not in "fiu":
                raise ValueError(f"actions must be a real numeric array, got dtype {a.dtype}")
            bad = ~np.isfinite(a)
            if bad.any():
                i, c = (int(v) for v in np.argwhere(bad)[0])
                raise ValueError(
                    f"action of {self._where(i)} is not finite (NaN or inf) in channel {c}: {a[i]}"
                )
            out = a.astype(np.float32).reshape((self.num_batch_envs, self.n_agents, -1))
            dead = self._dead[:, self._first : self._stop]
        if dead.any():
            out[dead] = 0  # dead agents' actions are ignored (out is a fresh copy)
        return out

    # ----------------------------------------------------------------- seeding
    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Seed of the next :meth:`reset` (``None``: drawn from the env's own generator)."""
        if seed is None:
            seed = int(self._rng.integers(0, 2**31 - 1))
        seed = check_seed(seed)
        self._pending_seed = seed
        self._seeds = [seed] * self.num_envs
        return list(self._seeds)

    # ------------------------------------------------------------ attributes
    def _indices(self, indices) -> list[int]:
        idx = list(self._get_indices(indices))
        for i in idx:
            if not isinstance(i, (int, np.integer)) or not 0 <= i < self.num_envs:
                raise IndexError(f"slot index {i!r} outside 0..{self.num_envs - 1}")
        return [int(i) for i in idx]

    def get_attr(self, attr_name: str, indices: Iterable[int] | int | None = None) -> list[Any]:
        return [getattr(self._slots[i], attr_name) for i in self._indices(indices)]

    def set_attr(
        self, attr_name: str, value: Any, indices: Iterable[int] | int | None = None
    ) -> None:
        for i in self._indices(indices):
            setattr(self._slots[i], attr_name, value)

    def env_method(
        self,
        method_name: str,
        *method_args,
        indices: Iterable[int] | int | None = None,
        **method_kwargs,
    ) -> list[Any]:
        return [
            getattr(self._slots[i], method_name)(*method_args, **method_kwargs)
            for i in self._indices(indices)
        ]

    def env_is_wrapped(
        self, wrapper_class, indices: Iterable[int] | int | None = None
    ) -> list[bool]:
        return [False for _ in self._indices(indices)]

    # -------------------------------------------------------------- rendering
    def _frame(self, env_index: int) -> np.ndarray:
        self._need_reset()
        frame = self._frames.get(env_index)
        if frame is None:
            if self._renderer is None:
                from mjmarl.viz.render import FrameRenderer

                w, h = self.render_size
                self._renderer = FrameRenderer(self.core, width=w, height=h)
            frame = self._renderer.render(self.state, env_index)
            self._frames[env_index] = frame
        return frame

    def get_images(self) -> Sequence[np.ndarray | None]:
        """One (H, W, 3) frame per slot (the slots of one env share it)."""
        return [self._frame(s.env_index) for s in self._slots]

    def render(self, mode: str | None = None) -> np.ndarray | None:
        """The frames of the ``B`` envs tiled into one (rgb_array) image."""
        mode = mode or self._render_mode or "rgb_array"
        if mode != "rgb_array":
            raise ValueError(f"MjMarlVecEnv renders mode 'rgb_array' only, got {mode!r}")
        from stable_baselines3.common.vec_env.base_vec_env import tile_images

        return tile_images([self._frame(b) for b in range(self.num_batch_envs)])

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        self._frames.clear()

    def global_state(self) -> np.ndarray:
        """(B, S) global state of the current step (for centralized critics)."""
        self._need_reset()
        return np.asarray(self.state.global_state)


def _host(obs):
    """A step's observations as fresh host arrays (written to: dead agents' are
    zeroed): float32 vectors, or a camera env's dict (images keep their dtypes)."""
    if isinstance(obs, dict):
        return {k: np.array(v, np.float32 if k == STATE else None) for k, v in obs.items()}
    return np.array(obs, np.float32)


def _slot_entry(obs, b: int, n: int):
    """A copy of agent ``n`` of env ``b`` in (B, N, ...) observations (or a dict of them)."""
    if isinstance(obs, dict):
        return {k: v[b, n].copy() for k, v in obs.items()}
    return obs[b, n].copy()


_CLASS: type | None = None


def require_sb3(what: str) -> None:
    """ImportError naming the ``sb3`` extra to install unless Stable-Baselines3
    (and so torch) imports; ``what`` names the feature that needs it."""
    try:
        import stable_baselines3  # noqa: F401  (imports torch)
    except ImportError as e:
        raise ImportError(
            f"{what} needs stable-baselines3 and torch ({e}): pip install 'mjmarl[sb3]' "
            "(in a checkout: pip install -e '.[sb3]')"
        ) from e


def _vec_env_class() -> type:
    """Define :class:`MjMarlVecEnv` (a ``VecEnv`` subclass) on first use.

    Importing this module does not import Stable-Baselines3 (or torch); asking
    for ``MjMarlVecEnv`` does.
    """
    global _CLASS
    if _CLASS is None:
        require_sb3("MjMarlVecEnv")
        from stable_baselines3.common.vec_env import VecEnv

        class MjMarlVecEnv(_SlotVecEnv, VecEnv):
            __doc__ = _SlotVecEnv.__doc__

        MjMarlVecEnv.__module__ = __name__
        MjMarlVecEnv.__qualname__ = "MjMarlVecEnv"
        _CLASS = MjMarlVecEnv
    return _CLASS


def __getattr__(name: str) -> Any:
    if name == "MjMarlVecEnv":
        return _vec_env_class()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def sb3_vec_env(
    name: str,
    num_envs: int = 1,
    seed: int = 0,
    *,
    render_mode: str | None = None,
    threads: int | None = None,
    group: str | None = None,
    others=None,
    pad: bool = False,
    **overrides,
) -> _SlotVecEnv:
    """:class:`MjMarlVecEnv` of preset ``name`` with ``num_envs`` envs (slots and
    ``group`` / ``others`` / ``pad`` for agent groups: module docs)."""
    return _vec_env_class()(
        name,
        num_envs,
        seed=seed,
        render_mode=render_mode,
        threads=threads,
        group=group,
        others=others,
        pad=pad,
        **overrides,
    )

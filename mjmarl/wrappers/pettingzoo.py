"""PettingZoo ``ParallelEnv`` over the batched core with B = 1.

Agents are named ``robot_0 ... robot_{N-1}`` (``drone_i`` on coverage): the
task's :attr:`~mjmarl.tasks.Task.agent_names`.

**Agent groups** (:mod:`mjmarl.tasks.groups`).  A task with agents of several
kinds names them per group (``robot_0, robot_1, drone_0, ...``) and each agent
gets its group's spaces: ``observation_space(agent)`` is the group's
``Box(obs_low, obs_high)`` of ``D_g`` entries (the observation returned is the
agent's row of the padded array cut to those ``D_g`` columns) and
``action_space(agent)`` the group's ``Box`` of ``A_g`` channels or
``Discrete(n_g)``; ``step`` writes each agent's action into the first ``A_g``
channels of the padded array (the rest, which the task ignores, stay zero) and
checks it against its own group's space.  :attr:`MjMarlParallelEnv.group_map`
is ``{group: agents}`` (pass it to TorchRL's ``PettingZooWrapper(group_map=...)``)
and ``state()`` stays the joint global state of the whole team.  A task of one
group has every agent on the same space objects and no padding.
``step(actions)`` takes a dict with one action per live agent (every name in
``env.agents``).  A missing live agent, an unknown name, a wrong shape or a
non-finite value raises ``ValueError`` naming the agent.  Actions outside the
action box are clipped (see the task's docs).

**Actions for finished agents.**  PettingZoo's convention is that an agent which
has left ``agents`` (terminated, e.g. a coverage drone lost over a hazard) takes
no action, but many clients (TorchRL's ``PettingZooWrapper``, padded vector
wrappers) send one for every agent of a group.  By default such an action is
ignored after the same checks as a live agent's (shape, dtype, finite values):
the step's ``infos[agent]["ignored_actions"]`` (for every agent returned) lists
the finished agents whose actions were dropped, :attr:`ignored_actions` counts
them over the env's life, and a ``FinishedAgentActionWarning`` is issued once
per env.  ``strict_actions=True`` raises ``ValueError`` instead.

**Cameras** (a preset with ``camera`` on, :mod:`mjmarl.sensors.camera`).
``observation_space(agent)`` is ``gymnasium.spaces.Dict({"state": Box(float32, (D,)),
"rgb": Box(0, 255, (H, W, 3), uint8), "depth": Box(0, 1, (H, W, 1), float32),
"segmentation": Box(0, C, (H, W, 1), uint8)})`` with the entries the config turns
on, and each agent's observation is a dict of NumPy arrays of those shapes (its own
camera's images, rendered from the step's physics state).  Tasks of several agent
groups have no camera.

When an episode ends, the returned observations are the terminal ones and
``agents`` becomes empty; ``state()`` and ``render()`` then show that last step
until ``reset()`` starts the next episode.  ``reset(seed=s)``
reproduces an episode exactly; ``reset()`` without a seed draws the next seed
from a generator owned by the env (seeded by the last seed given, never from
global state).

**Pickling and copies.**  ``pickle`` and ``copy.deepcopy`` carry the preset
name (or, for an env built from a Task, its class and Config), config
overrides, ``render_mode``, ``render_size``, ``strict_actions``, the current
episode (physics and task state, live agents), the seed generator and the
ignored-action count; the copy rebuilds its simulator from the preset,
so it steps on exactly as the original would (the same actions give the same
observations and rewards) while the two stay independent.  One exception: an
env that was never reset with a seed draws its episodes from fresh entropy, and
so does each copy of it, so copies made to fill a vector env do not replay one
another's episodes (once seeded, copies replay the seeded sequence).  The renderer is
not carried (it opens again on the next ``render()``).  SuperSuit's vector
wrappers and SB3's ``SubprocVecEnv`` rely on this.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping

import numpy as np
from pettingzoo import ParallelEnv

from mjmarl.engine import BatchEnv, check_seed, make_batch, seed_key
from mjmarl.tasks import Task


class FinishedAgentActionWarning(UserWarning):
    """An action for an agent that has left ``agents`` was ignored (once per env)."""


class MjMarlParallelEnv(ParallelEnv):
    """One env of an mjmarl preset as a PettingZoo ParallelEnv (see the module docs).

    ``name`` is a preset name (or ``.toml`` path), with ``overrides`` replacing
    fields of its Config, or a :class:`~mjmarl.tasks.Task` instance (a task not
    registered as a preset; no overrides then).  ``strict_actions=True`` refuses
    actions for finished agents instead of ignoring them.
    """

    metadata = {"render_modes": ["rgb_array"], "name": "mjmarl", "is_parallelizable": True}

    def __init__(
        self,
        name: str | Task,
        render_mode: str | None = None,
        *,
        render_size=(480, 480),
        strict_actions: bool = False,
        **overrides,
    ):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        # the env keeps its state private and copies or converts what it returns,
        # so the core may write each step's outputs into reused buffers; it resets
        # by itself, so an ended episode stays at its last step (state(), render())
        opts = {"threads": 1, "autoreset": False, "reuse_outputs": True}
        if isinstance(name, Task):
            if overrides:
                raise ValueError(
                    f"config overrides {sorted(overrides)} need a preset name; a Task "
                    "instance comes with its Config"
                )
            self.core = BatchEnv(name, 1, **opts)
            name = name.name
        elif isinstance(name, str):
            self.core = make_batch(name, 1, **opts, **overrides)
        else:
            raise ValueError(f"env must be a preset name or a Task, got {type(name).__name__}")
        task = self.core.task
        self.preset = name
        self.overrides = dict(overrides)
        self.strict_actions = bool(strict_actions)
        #: actions for finished agents ignored so far (see the module docs)
        self.ignored_actions = 0
        self._ignored_now: list[str] = []
        self._warned_ignored = False
        self.render_mode = render_mode
        self.render_size = tuple(render_size)
        self.metadata = {
            **self.metadata,
            "name": f"mjmarl_{name}",
            "render_fps": int(round(1.0 / task.control_dt)),
        }
        self.possible_agents = list(task.agent_names)
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self.agents: list[str] = []
        groups = self.core.groups
        #: ``{group name: its agents}`` (one group unless the task declares several)
        self.group_map = {g.name: g.agents for g in groups}
        self._grouped = self.core.grouped
        self._obs_space = self.core.observation_space
        self._act_space = self.core.action_space
        if self._grouped:
            group_of = {a: g for g in groups for a in g.agents}
            space = self.core.group_spaces
            self._obs_spaces = {a: space[group_of[a].name][0] for a in self.possible_agents}
            self._act_spaces = {a: space[group_of[a].name][1] for a in self.possible_agents}
            self._obs_cols = {a: group_of[a].obs_dim for a in self.possible_agents}
            self._groups = groups
        else:
            self._obs_spaces = dict.fromkeys(self.possible_agents, self._obs_space)
            self._act_spaces = dict.fromkeys(self.possible_agents, self._act_space)
        #: the image keys of a camera env (empty without a camera)
        self._images = tuple(self.core.image_spaces)
        if self._images:
            space = self.core.agent_observation_space
            self._obs_spaces = dict.fromkeys(self.possible_agents, space)
        self.state_space = self.core.global_state_space
        self._act_shape = self._act_space.shape
        self._state = None
        self._rng = np.random.default_rng()
        self._seeded = False  # whether reset(seed=...) was ever called (see __setstate__)
        self._renderer = None
        self._actions = np.zeros(self.core.action_shape, self.core.action_dtype)

    # spaces are the same objects on every call (no functools.cache: a cache on a
    # method keeps every env that ever called it alive)
    def observation_space(self, agent):
        self._check_name(agent)
        return self._obs_spaces[agent]

    def action_space(self, agent):
        self._check_name(agent)
        return self._act_spaces[agent]

    def _check_name(self, agent):
        if agent not in self._index:
            raise ValueError(
                f"unknown agent {agent!r}; agents of this env: {', '.join(self.possible_agents)}"
            )

    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            seed = check_seed(seed)  # a clear error before NumPy's for a bad seed
            self._rng = np.random.default_rng(seed)
            self._seeded = True
        else:
            seed = int(self._rng.integers(0, 2**31 - 1))
        self._state, obs = self.core.reset(seed_key(seed)[None])
        self.agents = list(self.possible_agents)
        # every agent alive: a slice, so writing their actions is a plain copy (an
        # index array made it a fancy-index assignment, 13 us of a 300 us step)
        self._alive_idx = slice(None)
        if self._images:
            return self._agent_dicts(obs), {a: {} for a in self.agents}
        obs = np.array(obs)[0]
        if self._grouped:
            self._live_groups = self._live_by_group()
            cols = self._obs_cols
            out = {a: obs[i, : cols[a]] for i, a in enumerate(self.agents)}
            return out, {a: {} for a in self.agents}
        return {a: obs[i] for i, a in enumerate(self.agents)}, {a: {} for a in self.agents}

    def _live_by_group(self) -> list:
        """``(group, live agents, their indices)`` of each group with a live agent
        (a slice while the whole group lives: a plain copy when writing actions)."""
        live = set(self.agents)
        out = []
        for g in self._groups:
            names = [a for a in g.agents if a in live]
            if len(names) == g.count:
                out.append((g, names, slice(g.start, g.stop)))
            elif names:
                out.append((g, names, np.array([self._index[a] for a in names], np.intp)))
        return out

    def _action_array(self, actions) -> np.ndarray:
        if self._state is None:
            raise ValueError("step() called before reset()")
        if not self.agents:
            raise ValueError("the episode is over (all agents are done); call reset()")
        # (a dict first: isinstance against the Mapping ABC costs ~1 us a step)
        if type(actions) is not dict and not isinstance(actions, Mapping):
            raise ValueError(
                f"actions must be a dict {{agent: action}}, got {type(actions).__name__}"
            )
        agents = self.agents
        if self._ignored_now:
            self._ignored_now = []
        if len(actions) != len(agents) or any(a not in actions for a in agents):
            actions = self._live_actions(actions)
        if self._grouped:
            return self._grouped_action_array(actions)
        try:
            stacked = np.asarray([actions[a] for a in agents])
        except (ValueError, TypeError):  # ragged shapes
            self._bad_values(actions)
        if self.core.discrete:
            if (
                stacked.shape != (len(agents),)
                or stacked.dtype.kind not in "iu"
                or not ((stacked >= 0) & (stacked < self._act_space.n)).all()
            ):
                self._bad_values(actions)
        elif (
            stacked.shape != (len(agents),) + self._act_shape
            or stacked.dtype.kind not in "fiu"
            or np.count_nonzero(np.isfinite(stacked)) != stacked.size  # (.all(): ~1 us more)
        ):
            self._bad_values(actions)
        arr = self._actions
        arr[0, self._alive_idx] = stacked
        return arr

    def _grouped_action_array(self, actions) -> np.ndarray:
        """The padded (1, N, ...) action array of a task of several groups: each
        group's live agents' actions, checked against the group's space, written
        into its agents' rows (its first ``A_g`` channels when continuous)."""
        arr = self._actions
        for g, names, idx in self._live_groups:
            try:
                stacked = np.asarray([actions[a] for a in names])
            except (ValueError, TypeError):  # ragged shapes
                self._bad_values(actions)
            if g.n_discrete is not None:
                if (
                    stacked.shape != (len(names),)
                    or stacked.dtype.kind not in "iu"
                    or not ((stacked >= 0) & (stacked < g.n_discrete)).all()
                ):
                    self._bad_values(actions)
                arr[0, idx] = stacked
            else:
                if (
                    stacked.shape != (len(names), g.act_dim)
                    or stacked.dtype.kind not in "fiu"
                    or np.count_nonzero(np.isfinite(stacked)) != stacked.size
                ):
                    self._bad_values(actions)
                arr[0, idx, : g.act_dim] = stacked
        return arr

    def _live_actions(self, actions) -> dict:
        """The live agents' actions, or ValueError for an unknown name, a missing
        live agent or (``strict_actions``) a finished agent's action; finished
        agents' actions are checked, then ignored (see the module docs)."""
        for agent in actions:
            if agent not in self._index:
                raise ValueError(
                    f"unknown agent {agent!r} in actions; live agents: {', '.join(self.agents)}"
                )
        live = set(self.agents)
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"no action for agent(s) {', '.join(missing)}")
        finished = [a for a in actions if a not in live]
        if self.strict_actions:
            raise ValueError(
                f"agent(s) {', '.join(finished)} are done and take no action "
                "(strict_actions=True; without it such actions are ignored)"
            )
        self._check_values({a: actions[a] for a in finished})
        self._ignored_now = finished
        self.ignored_actions += len(finished)
        if not self._warned_ignored:
            self._warned_ignored = True
            warnings.warn(
                f"ignored the action(s) of finished agent(s) {', '.join(finished)}: they left "
                "env.agents and take no action (counted in infos['ignored_actions'] and "
                "env.ignored_actions; strict_actions=True raises instead; warned once per env)",
                FinishedAgentActionWarning,
                stacklevel=4,
            )
        return {a: actions[a] for a in self.agents}

    def _bad_values(self, actions):
        self._check_values(actions)
        raise AssertionError("unreachable: actions were checked")  # pragma: no cover

    def _check_values(self, actions) -> None:
        """ValueError naming the first agent whose action is malformed."""
        for agent, act in actions.items():
            a = np.asarray(act)
            space = self._act_spaces[agent]  # the agent's group's space
            if self.core.discrete:
                n = space.n
                if a.shape != () or a.dtype.kind not in "iu" or not 0 <= int(a) < n:
                    raise ValueError(
                        f"action for {agent!r} must be an integer in 0..{n - 1}, got {act!r}"
                    )
                continue
            if a.shape != space.shape:
                raise ValueError(
                    f"action for {agent!r} must have shape {space.shape}, got {a.shape}"
                )
            if a.dtype.kind not in "fiu":
                raise ValueError(f"action for {agent!r} must be numeric, got dtype {a.dtype}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"action for {agent!r} contains NaN or inf: {a}")

    def step(self, actions):
        arr = self._action_array(actions)
        self._state, obs, rew, term, trunc, info = self.core.step_unchecked(self._state, arr)
        # convert to NumPy before indexing: indexing a jax.Array dispatches an op
        done = bool(info["done"][0])
        if self._images:
            observations = self._agent_dicts(info["final_obs"] if done else obs)
            return self._step_out(observations, done, rew, term, trunc, info)
        obs = (info["final_obs"] if done else obs)[0].copy()
        if self._grouped:
            cols, idx = self._obs_cols, self._index
            observations = {a: obs[idx[a], : cols[a]] for a in self.agents}
        else:
            observations = {a: obs[self._index[a]] for a in self.agents}
        return self._step_out(observations, done, rew, term, trunc, info)

    def _agent_dicts(self, obs) -> dict:
        """Each live agent's dict observation of a camera env's batched ``obs``
        (``{"state": (1, N, D), key: (1, N, H, W, C)}``): copies of the state rows,
        the images as they are (each step renders new arrays)."""
        state = np.array(obs["state"][0])
        images = [(k, obs[k][0]) for k in self._images]
        idx = self._index
        return {
            a: {"state": state[idx[a]], **{k: v[idx[a]] for k, v in images}} for a in self.agents
        }

    def _step_out(self, observations, done: bool, rew, term, trunc, info):
        """The step's five dicts from the live agents' ``observations`` (and the
        episode bookkeeping: agents that finished leave ``agents``; ``done``: the
        episode ended in this step)."""
        rew, term, trunc = rew[0], term[0], bool(trunc[0])
        terms = {k: v[0] for k, v in info["reward_terms"].items()}
        agents = self.agents
        idx = self._index
        rewards = {a: float(rew[idx[a]]) for a in agents}
        terminations = {a: bool(term[idx[a]]) for a in agents}
        truncations = {a: trunc for a in agents}
        infos = {
            a: {"reward_terms": {k: float(v[idx[a]]) for k, v in terms.items()}} for a in agents
        }
        if self._ignored_now:
            ignored = list(self._ignored_now)
            for a in agents:
                infos[a]["ignored_actions"] = ignored
        if done:
            ret = np.asarray(info["episode_return"])[0]
            for a in agents:
                infos[a]["episode_return"] = float(ret[idx[a]])
            self.agents = []
        else:
            if np.count_nonzero(term):
                self.agents = [a for a in agents if not terminations[a]]
                self._alive_idx = np.array([idx[a] for a in self.agents], np.intp)
                if self._grouped:
                    self._live_groups = self._live_by_group()
        return observations, rewards, terminations, truncations, infos

    def state(self) -> np.ndarray:
        if self._state is None:
            raise ValueError("state() called before reset()")
        return np.array(self._state.global_state)[0]

    def render(self):
        if self.render_mode is None:
            return None
        if self._state is None:
            raise ValueError("render() called before reset()")
        if self._renderer is None:
            from mjmarl.viz.render import FrameRenderer

            w, h = self.render_size
            self._renderer = FrameRenderer(self.core, width=w, height=h)
        return self._renderer.render(self._state, 0)

    # ------------------------------------------------------------ pickling
    def __getstate__(self):
        d = self.__dict__.copy()
        d["_renderer"] = None
        if self._state is not None:
            d["_state"] = self.core.state_to_host(self._state)
        return d

    def __setstate__(self, d):
        self.__dict__.update(d)  # core: rebuilt by BatchEnv's own pickling
        if d["_state"] is not None:
            self._state = self.core.state_from_host(d["_state"])
        if not self._seeded:
            # a never-seeded env draws its episodes from fresh entropy, and so do
            # its copies: copies made to fill a vector env (SuperSuit) would
            # otherwise replay each other's unseeded episodes
            self._rng = np.random.default_rng()

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

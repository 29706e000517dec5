"""PettingZoo ``ParallelEnv`` over the batched core with B = 1.

Agents are named ``robot_0 ... robot_{N-1}``.  ``step(actions)`` takes a dict
with one action per live agent; a missing, unknown or finished agent, a wrong
shape or a non-finite value raises ``ValueError`` naming the agent.  Actions
outside the action box are clipped (see the task's docs).

When an episode ends, the returned observations are the terminal ones and
``agents`` becomes empty; ``state()`` and ``render()`` then show that last step
until ``reset()`` starts the next episode.  ``reset(seed=s)``
reproduces an episode exactly; ``reset()`` without a seed draws the next seed
from a generator owned by the env (seeded by the last seed given, never from
global state).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from pettingzoo import ParallelEnv

from mjmarl.engine import check_seed, make_batch, seed_key


class MjMarlParallelEnv(ParallelEnv):
    """One env of an mjmarl preset as a PettingZoo ParallelEnv."""

    metadata = {"render_modes": ["rgb_array"], "name": "mjmarl", "is_parallelizable": True}

    def __init__(
        self, name: str, render_mode: str | None = None, *, render_size=(480, 480), **overrides
    ):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        # the env keeps its state private and copies or converts what it returns,
        # so the core may write each step's outputs into reused buffers; it resets
        # by itself, so an ended episode stays at its last step (state(), render())
        self.core = make_batch(name, 1, threads=1, autoreset=False, reuse_outputs=True, **overrides)
        task = self.core.task
        self.preset = name
        self.render_mode = render_mode
        self.render_size = tuple(render_size)
        self.metadata = {
            **self.metadata,
            "name": f"mjmarl_{name}",
            "render_fps": int(round(1.0 / task.control_dt)),
        }
        prefix = task.agent_prefix
        self.possible_agents = [f"{prefix}_{i}" for i in range(task.n_agents)]
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self.agents: list[str] = []
        self._obs_space = self.core.observation_space
        self._act_space = self.core.action_space
        self.state_space = self.core.global_state_space
        self._act_shape = self._act_space.shape
        self._state = None
        self._rng = np.random.default_rng()
        self._renderer = None
        self._actions = np.zeros(self.core.action_shape, self.core.action_dtype)

    # spaces are the same objects on every call (no functools.cache: a cache on a
    # method keeps every env that ever called it alive)
    def observation_space(self, agent):
        self._check_name(agent)
        return self._obs_space

    def action_space(self, agent):
        self._check_name(agent)
        return self._act_space

    def _check_name(self, agent):
        if agent not in self._index:
            raise ValueError(
                f"unknown agent {agent!r}; agents of this env: {', '.join(self.possible_agents)}"
            )

    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            seed = check_seed(seed)  # a clear error before NumPy's for a bad seed
            self._rng = np.random.default_rng(seed)
        else:
            seed = int(self._rng.integers(0, 2**31 - 1))
        self._state, obs = self.core.reset(seed_key(seed)[None])
        self.agents = list(self.possible_agents)
        # every agent alive: a slice, so writing their actions is a plain copy (an
        # index array made it a fancy-index assignment, 13 us of a 300 us step)
        self._alive_idx = slice(None)
        obs = np.array(obs)[0]
        return {a: obs[i] for i, a in enumerate(self.agents)}, {a: {} for a in self.agents}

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
        if len(actions) != len(agents) or any(a not in actions for a in agents):
            self._bad_keys(actions)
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

    def _bad_keys(self, actions):
        for agent in actions:
            if agent not in self._index:
                raise ValueError(
                    f"unknown agent {agent!r} in actions; live agents: {', '.join(self.agents)}"
                )
        dead = [a for a in actions if a not in self.agents]
        if dead:
            raise ValueError(f"agent(s) {', '.join(dead)} are done and take no action")
        missing = [a for a in self.agents if a not in actions]
        raise ValueError(f"no action for agent(s) {', '.join(missing)}")

    def _bad_values(self, actions):
        for agent, act in actions.items():
            a = np.asarray(act)
            if self.core.discrete:
                n = self._act_space.n
                if a.shape != () or a.dtype.kind not in "iu" or not 0 <= int(a) < n:
                    raise ValueError(
                        f"action for {agent!r} must be an integer in 0..{n - 1}, got {act!r}"
                    )
                continue
            if a.shape != self._act_shape:
                raise ValueError(
                    f"action for {agent!r} must have shape {self._act_shape}, got {a.shape}"
                )
            if a.dtype.kind not in "fiu":
                raise ValueError(f"action for {agent!r} must be numeric, got dtype {a.dtype}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"action for {agent!r} contains NaN or inf: {a}")
        raise AssertionError("unreachable: actions were checked")  # pragma: no cover

    def step(self, actions):
        arr = self._action_array(actions)
        self._state, obs, rew, term, trunc, info = self.core.step_unchecked(self._state, arr)
        # convert to NumPy before indexing: indexing a jax.Array dispatches an op
        done = bool(info["done"][0])
        obs = (info["final_obs"] if done else obs)[0].copy()
        rew, term, trunc = rew[0], term[0], bool(trunc[0])
        terms = {k: v[0] for k, v in info["reward_terms"].items()}
        agents = self.agents
        idx = self._index
        observations = {a: obs[idx[a]] for a in agents}
        rewards = {a: float(rew[idx[a]]) for a in agents}
        terminations = {a: bool(term[idx[a]]) for a in agents}
        truncations = {a: trunc for a in agents}
        infos = {
            a: {"reward_terms": {k: float(v[idx[a]]) for k, v in terms.items()}} for a in agents
        }
        if done:
            ret = np.asarray(info["episode_return"])[0]
            for a in agents:
                infos[a]["episode_return"] = float(ret[idx[a]])
            self.agents = []
        else:
            if np.count_nonzero(term):
                self.agents = [a for a in agents if not terminations[a]]
                self._alive_idx = np.array([idx[a] for a in self.agents], np.intp)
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

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

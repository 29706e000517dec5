"""A whole team as one ``gymnasium.Env``: the centralised single-agent view.

:class:`TeamEnv` (also ``mjmarl.gym_env(name)``) shows one env of a preset as a
single agent that controls every robot, so any single-agent library runs on it
(SB3's ``DummyVecEnv`` / ``SubprocVecEnv``, gymnasium's vector envs, wrappers):

- **Observation** ``Box((N * D,), float32)``: the agents' observations
  concatenated in agent order; a finished (dead) agent's block is zeros.  With
  a camera (``camera != "none"``) a ``Dict``: ``"state"`` that ``Box((N * D,),
  float32)`` and each image entry of the agents' cameras stacked in agent order,
  ``"rgb"`` ``Box((N, H, W, 3), uint8)``, ``"depth"`` ``Box((N, H, W, 1),
  float32)``, ...; a finished agent's images are zeros too.
- **Action** ``Box((N * A,), float32)`` for continuous tasks (agent ``i``'s
  command is ``action[i * A:(i + 1) * A]``), ``MultiDiscrete([k] * N)`` for
  ``action_mode="discrete"`` presets.  Finished agents' parts are ignored.
- **Reward**: the team reward, the sum of the live agents' rewards of the step.
- **Episode end**: ``terminated`` when the episode ended with every agent
  terminated (the task's own end, e.g. all items collected), ``truncated`` when
  it hit ``max_steps``; ``info`` holds ``agent_rewards`` (N,), ``alive`` (N,)
  and, at the end, ``episode_return`` (N,: each agent's return, deaths included).
- **Seeding** and **pickling** as :class:`~mjmarl.wrappers.pettingzoo.MjMarlParallelEnv`,
  which it wraps (``env.parallel``): a pickled or deep-copied TeamEnv carries
  its episode and steps on exactly as the original would.

This view trains one policy over the joint action (a centralised baseline); for
parameter-shared per-agent policies use :func:`mjmarl.sb3_vec_env` instead.
"""

from __future__ import annotations

from collections import OrderedDict

import gymnasium
import numpy as np

from mjmarl.engine.batch import STATE
from mjmarl.wrappers.pettingzoo import MjMarlParallelEnv


class TeamEnv(gymnasium.Env):
    """One env of preset ``name`` as a single-agent ``gymnasium.Env`` (module docs).

    ``render_mode`` is None or ``"rgb_array"``; ``overrides`` replace fields of
    the preset's Config."""

    def __init__(self, name: str, render_mode: str | None = None, **overrides):
        self.parallel = MjMarlParallelEnv(name, render_mode=render_mode, **overrides)
        par = self.parallel
        self.metadata = par.metadata
        self.render_mode = par.render_mode
        self.agents = list(par.possible_agents)
        self._index = {name: i for i, name in enumerate(self.agents)}
        n = len(self.agents)
        obs = par.observation_space(self.agents[0])
        act = par.action_space(self.agents[0])
        #: a camera env's image entries ``{key: Box}`` of one agent (empty without)
        self._images: dict[str, gymnasium.spaces.Box] = {}
        if isinstance(obs, gymnasium.spaces.Dict):
            self._images = {k: v for k, v in obs.spaces.items() if k != STATE}
            obs = obs[STATE]
        self._obs_dim = int(np.prod(obs.shape))
        state = gymnasium.spaces.Box(
            np.tile(obs.low.reshape(-1), n), np.tile(obs.high.reshape(-1), n), dtype=np.float32
        )
        self.observation_space = state
        if self._images:  # state first (an OrderedDict: gymnasium sorts a dict's keys)
            entries = [(STATE, state)]
            for k, b in self._images.items():
                shape = (n,) + b.shape
                lo, hi = (np.broadcast_to(x, shape).copy() for x in (b.low, b.high))
                entries.append((k, gymnasium.spaces.Box(lo, hi, dtype=b.dtype)))
            self.observation_space = gymnasium.spaces.Dict(OrderedDict(entries))
        if isinstance(act, gymnasium.spaces.Discrete):
            self.action_space = gymnasium.spaces.MultiDiscrete([int(act.n)] * n)
            self._act_shape: tuple[int, ...] = (n,)
        else:
            self.action_space = gymnasium.spaces.Box(
                np.tile(act.low, n), np.tile(act.high, n), dtype=np.float32
            )
            self._act_shape = (n,) + act.shape

    def _joint(self, obs: dict, dead=()):
        """The team's observation of the agents' ``obs``; zeros for the agents not in
        ``obs`` (finished) and for ``dead`` (those that died in this step)."""
        n = len(self.agents)
        out = np.zeros((n, self._obs_dim), np.float32)
        images = {k: np.zeros((n,) + b.shape, b.dtype) for k, b in self._images.items()}
        for i, a in enumerate(self.agents):
            if a in obs and a not in dead:
                if images:
                    out[i] = obs[a][STATE]
                    for k, v in images.items():
                        v[i] = obs[a][k]
                else:
                    out[i] = obs[a]
        return {STATE: out.reshape(-1), **images} if images else out.reshape(-1)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        obs, _ = self.parallel.reset(seed=seed, options=options)
        self._return = np.zeros(len(self.agents), np.float32)
        return self._joint(obs), {"alive": np.ones(len(self.agents), bool)}

    def step(self, action):
        a = np.asarray(action)
        flat = int(np.prod(self._act_shape))
        if a.size != flat or (a.shape != self._act_shape and a.shape != (flat,)):
            raise ValueError(
                f"the team action must have shape {self.action_space.shape} "
                f"({len(self.agents)} agents), got {a.shape}"
            )
        a = a.reshape(self._act_shape)
        index = self._index
        obs, rew, term, trunc, _ = self.parallel.step(
            {x: a[index[x]] for x in self.parallel.agents}
        )
        agent_rewards = np.zeros(len(self.agents), np.float32)
        for x, r in rew.items():
            agent_rewards[index[x]] = r
        self._return += agent_rewards
        ended = not self.parallel.agents
        alive = np.zeros(len(self.agents), bool)
        alive[[index[x] for x in self.parallel.agents]] = True
        info = {"agent_rewards": agent_rewards, "alive": alive}
        terminated = truncated = False
        if ended:
            truncated = any(trunc.values())
            terminated = not truncated
            info["episode_return"] = self._return.copy()
        # an agent that died while the episode goes on (a coverage drone over a hazard)
        # gets PettingZoo's last observation of it: its state is zeros, but its camera
        # still renders from where it fell; the team view shows zeros for it from here
        dead = () if ended else {x for x, t in term.items() if t}
        obs = self._joint(obs, dead)
        return obs, float(agent_rewards.sum()), terminated, truncated, info

    def render(self):
        return self.parallel.render()

    def close(self):
        self.parallel.close()

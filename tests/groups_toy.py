"""A two-group task for tests of the group plumbing (wrappers, trainers), before and
beside the real mixed-team tasks: picking where the first half of the robots are
*scouts* (no pick channel, fewer observation entries) and the rest *pickers*.

Scouts observe the picking observation without its last ``SCOUT_DROP`` entries
(the task writes zeros there, as the padded layout asks) and act with the two
motion channels only (the pick channel of the padded action is ignored for them:
they never pick).  In discrete mode scouts have the first 5 discrete actions (no
``task`` action).  Not a preset: build it with ``TwoKinds(TwoKinds.Config(...))``.
"""

from __future__ import annotations

import jax.numpy as jnp

from mjmarl.tasks import Picking
from mjmarl.tasks.groups import AgentGroup, padded_bounds

SCOUT_DROP = 3


class TwoKinds(Picking):
    name = "test-two-kinds"

    def __init__(self, cfg):
        super().__init__(cfg)
        n = cfg.n_agents
        if n < 2:
            raise ValueError("TwoKinds needs at least 2 agents")
        ns = n // 2
        self.n_scouts = ns
        d = self.obs_dim
        scout = AgentGroup(
            "scout",
            0,
            ns,
            self.obs_low[: d - SCOUT_DROP],
            self.obs_high[: d - SCOUT_DROP],
            self.action_low[:2],
            self.action_high[:2],
            None if self.discrete_table is None else 5,
        )
        picker = AgentGroup(
            "picker",
            ns,
            n - ns,
            self.obs_low,
            self.obs_high,
            self.action_low,
            self.action_high,
            None if self.discrete_table is None else len(self.discrete_table),
        )
        self.groups = (scout, picker)
        self.obs_low, self.obs_high = padded_bounds(self.groups, "obs")
        self.action_low, self.action_high = padded_bounds(self.groups, "action")

    def _no_scout_picks(self, action):
        is_scout = jnp.arange(self.n_agents) < self.n_scouts
        return action.at[:, 2].set(jnp.where(is_scout, -1.0, action[:, 2]))

    def update(self, state, action, phys):
        return super().update(state, self._no_scout_picks(action), phys)

    def observe(self, state, phys):
        obs, gs = super().observe(state, phys)
        d = self.obs_dim
        is_scout = (jnp.arange(self.n_agents) < self.n_scouts)[:, None]
        cols = (jnp.arange(d) >= d - SCOUT_DROP)[None, :]
        return jnp.where(is_scout & cols, 0.0, obs), gs

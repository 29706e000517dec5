"""SuperSuit pieces that our envs need beyond SuperSuit's own release.

:func:`black_death_v3` is SuperSuit's ``black_death_v3`` (finished agents keep
receiving zero observations and reward 0, so a fixed-size vector env can hold a
team whose drones die) with the fix of SuperSuit PR #265: SuperSuit 3.11.0 ends
an episode only when every agent is terminated *and* truncated at once (issue
#254), so an episode that ends at the time limit never ends for it and the next
step reaches an env whose episode is over.  Here it ends when every agent is
terminated *or* truncated, and the end is reported as the env's own kind: every
agent truncated at the time limit, terminated otherwise (SuperSuit sets both).
As in SuperSuit, an agent that dies mid-episode gets no done of its own: its
slot sees zeros and reward 0 until the episode ends.  Use it exactly as SuperSuit's::

    import supersuit as ss
    from mjmarl.integrations.supersuit import black_death_v3

    env = black_death_v3(mjmarl.parallel_env("coverage-16ag-hazards"))
    vec = ss.concat_vec_envs_v1(ss.pettingzoo_env_to_vec_env_v1(env), 4,
                                base_class="stable_baselines3")

Needs ``pip install 'mjmarl[supersuit]'``.
"""

from __future__ import annotations

import numpy as np

try:
    from supersuit.multiagent_wrappers.black_death import black_death_par
except ImportError as e:  # pragma: no cover
    raise ImportError(
        f"mjmarl.integrations.supersuit needs SuperSuit ({e}): pip install 'mjmarl[supersuit]'"
    ) from e


class BlackDeath(black_death_par):
    """SuperSuit's black-death parallel wrapper, ending episodes on termination
    *or* truncation of every agent (see the module docs)."""

    def step(self, actions):
        active = {agent: actions[agent] for agent in self.env.agents}
        obs, rews, terms, truncs, infos = self.env.step(active)
        gone = [a for a in self.agents if a not in obs]
        zeros = {a: np.zeros_like(self.observation_space(a).low) for a in gone}
        done_flags = np.fromiter(terms.values(), bool) | np.fromiter(truncs.values(), bool)
        env_done = bool(done_flags.all())
        # (SuperSuit reports both flags; here the episode's own kind of end)
        truncated = env_done and any(truncs.values())
        terminations = {a: env_done and not truncated for a in self.agents}
        truncations = {a: truncated for a in self.agents}
        total_obs = {**zeros, **obs}
        total_rews = {**{a: 0.0 for a in gone}, **rews}
        total_infos = {**{a: {} for a in gone}, **infos}
        if env_done:
            self.agents.clear()
        return total_obs, total_rews, terminations, truncations, total_infos


def black_death_v3(env):
    """``env`` (a PettingZoo ParallelEnv) under :class:`BlackDeath`."""
    return BlackDeath(env)

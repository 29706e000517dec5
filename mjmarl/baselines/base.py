"""The common plumbing of scripted policies: allocator, solver timing, episode starts."""

from __future__ import annotations

import numpy as np

from mjmarl.baselines.allocation import METHODS, Allocation, solve

__all__ = ["ScriptedPolicy"]


class ScriptedPolicy:
    """Base of the scripted policies: ``policy(state, obs) -> actions`` for a BatchEnv.

    It checks the allocator, keeps the solver time (``solve_time_s``) and count
    (``n_solves``) that :mod:`mjmarl.evaluate` reports, and says which envs
    start an episode.
    """

    def __init__(self, env, allocator: str = "greedy", seed: int = 0):
        if not (isinstance(allocator, str) and allocator in METHODS):
            raise ValueError(f"unknown allocator {allocator!r}; choose one of {', '.join(METHODS)}")
        self.env = env
        self.task = env.task
        self.cfg = env.task.cfg
        self.allocator = allocator
        self.seed = int(seed)
        self.num_envs = env.num_envs
        self.n_agents = env.n_agents
        self.solve_time_s = 0.0
        self.n_solves = 0

    def solve(self, utility, **kw) -> Allocation:
        """:func:`mjmarl.baselines.allocation.solve` with this policy's method, timed."""
        alloc = solve(utility, self.allocator, **kw)
        self.solve_time_s += alloc.solve_time_s
        self.n_solves += 1
        return alloc

    @staticmethod
    def new_episode(state) -> np.ndarray:
        """(B,) bool: envs at the first step of an episode."""
        return np.asarray(state.t) == 0

    def __call__(self, state, obs) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

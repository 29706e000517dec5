"""Scripted baselines: a centralized hand-written policy per task.

``scripted_policy(env, allocator="greedy", seed=0)`` returns a policy
``policy(state, obs) -> actions`` for a :class:`~mjmarl.engine.BatchEnv` of any
preset (it dispatches on ``env.task.name``):

- :class:`~mjmarl.baselines.picking.PickingPolicy`: robot groups whose summed level
  reaches an item's level are allocated to items, drive there and pick together;
- :class:`~mjmarl.baselines.delivery.DeliveryPolicy`: free robots are allocated to
  requested shelves, fetch them, deliver them to a station and put them back on the
  nearest free slot, loaded robots planning over the aisles;
- :class:`~mjmarl.baselines.coverage.CoveragePolicy`: drone groups of
  ``agents_per_target`` are allocated to known targets, the others sweep the
  unexplored area, and every drone keeps out of the hazards the team knows of.

**Privileged state.**  These are centralized scripted baselines: they read the env
state (``state.task`` arrays and the robots' poses from ``env.qpos(state)``), not
the agents' observations, and one controller decides for the whole team.  What
each one reads is documented in its module; the coverage policy restricts itself
to what the team has seen (``seen_target`` / ``seen_hazard`` / ``known_covered``).

**Batching.**  Control is vectorised over envs and agents (NumPy, shapes
``(B, N, ...)``; no Python loop over envs).  The only per-env host work is the
allocation (:func:`mjmarl.allocation.solve`), and it runs only for the envs whose
allocation problem changed in that step (a new episode, an item collected, a
request served or a robot freed, a target discovered or covered, a drone lost).
The policy accumulates the solver time in ``solve_time_s`` and the number of
solves in ``n_solves`` (read by :mod:`mjmarl.evaluate`).

**Allocators.**  ``allocator`` is the :func:`mjmarl.allocation.solve` method:
``"greedy"``, ``"hungarian"``, ``"lp"`` or ``"milp"``.  ``hungarian`` is the
one-agent-per-task solver: on picking every item gets at most one robot (items
above every single robot's level are then never collected), and it is refused on
coverage presets whose targets need several drones.  The policies are
deterministic; ``seed`` is accepted for the common policy interface and unused.
"""

from __future__ import annotations

import numpy as np

from .. import allocation

__all__ = ["ScriptedPolicy", "scripted_policy"]


class ScriptedPolicy:
    """Common plumbing of the scripted policies (allocator, timing, episode starts)."""

    def __init__(self, env, allocator: str = "greedy", seed: int = 0):
        if not (isinstance(allocator, str) and allocator in allocation.METHODS):
            raise ValueError(
                f"unknown allocator {allocator!r}; choose one of {', '.join(allocation.METHODS)}"
            )
        self.env = env
        self.task = env.task
        self.cfg = env.task.cfg
        self.allocator = allocator
        self.seed = int(seed)
        self.num_envs = env.num_envs
        self.n_agents = env.n_agents
        self.solve_time_s = 0.0
        self.n_solves = 0

    def solve(self, utility, **kw) -> allocation.Allocation:
        """:func:`mjmarl.allocation.solve` with this policy's method, timed."""
        alloc = allocation.solve(utility, self.allocator, **kw)
        self.solve_time_s += alloc.solve_time_s
        self.n_solves += 1
        return alloc

    @staticmethod
    def new_episode(state) -> np.ndarray:
        """(B,) bool: envs at the first step of an episode."""
        return np.asarray(state.t) == 0

    def __call__(self, state, obs) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError


def scripted_policy(env, allocator: str = "greedy", seed: int = 0) -> ScriptedPolicy:
    """The scripted baseline of ``env``'s task (see the module docs)."""
    name = env.task.name
    if name == "picking":
        from .picking import PickingPolicy

        return PickingPolicy(env, allocator, seed)
    if name == "delivery":
        from .delivery import DeliveryPolicy

        return DeliveryPolicy(env, allocator, seed)
    if name == "coverage":
        from .coverage import CoveragePolicy

        return CoveragePolicy(env, allocator, seed)
    raise ValueError(f"no scripted policy for task {name!r}")

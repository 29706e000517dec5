"""Agent groups: teams of agents of different kinds (robots and drones) in one task.

A task's agents form one axis of N agents everywhere in the engine (actions
(B, N, A), observations (B, N, D), rewards (B, N)).  A task with agents of
different kinds declares them as consecutive **groups** along that axis
(:attr:`mjmarl.tasks.Task.groups`): group ``g`` holds agents
``start .. start + count - 1``, named ``f"{name}_{i}"`` with ``i`` counted within
the group (``robot_0, robot_1, drone_0, ...``), each group with its own
observation and action space.

The engine keeps one padded layout, so that every backend, the fused GPU step
and the trainers keep their (B, N, ...) arrays:

- observations: an agent of a group with ``D_g`` observation entries fills
  columns ``0 .. D_g - 1`` of the padded (…, N, D) array, D = max over groups;
  the task writes zeros in the columns beyond;
- continuous actions: a group with ``A_g`` channels reads columns
  ``0 .. A_g - 1`` of the padded (…, N, A) array and ignores the rest;
- discrete actions: a group with ``n_g`` discrete actions takes integers
  ``0 .. n_g - 1`` (the first ``n_g`` rows of the task's ``discrete_table``).

:meth:`mjmarl.engine.BatchEnv.split_obs` / :meth:`~mjmarl.engine.BatchEnv.join_actions`
convert between the padded arrays and per-group ones ((B, N_g, D_g), (B, N_g, A_g)).
A task of one kind has one group (:func:`single_group`) and no padding.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class AgentGroup(NamedTuple):
    """One group of agents of a task (see the module docstring for the layout)."""

    name: str  #: agent names are f"{name}_{i}", i = 0 .. count - 1
    start: int  #: index of the group's first agent on the task's agent axis
    count: int  #: number of agents in the group
    obs_low: np.ndarray  #: (D_g,) float32 lower bounds of the group's observation
    obs_high: np.ndarray  #: (D_g,) float32 upper bounds
    action_low: np.ndarray  #: (A_g,) float32 lower bounds of its continuous actions
    action_high: np.ndarray  #: (A_g,) float32 upper bounds
    n_discrete: int | None = None  #: its number of discrete actions, or None (continuous)

    @property
    def obs_dim(self) -> int:
        return int(self.obs_low.shape[0])

    @property
    def act_dim(self) -> int:
        return int(self.action_low.shape[0])

    @property
    def stop(self) -> int:
        return self.start + self.count

    @property
    def agents(self) -> list[str]:
        return [f"{self.name}_{i}" for i in range(self.count)]


def single_group(task) -> tuple[AgentGroup, ...]:
    """The one group of a task whose agents are all of one kind (``task.agent_prefix``)."""
    table = task.discrete_table
    return (
        AgentGroup(
            task.agent_prefix,
            0,
            task.n_agents,
            task.obs_low,
            task.obs_high,
            task.action_low,
            task.action_high,
            None if table is None else len(table),
        ),
    )


def padded_bounds(groups, attr: str) -> tuple[np.ndarray, np.ndarray]:
    """The task-level (D,) bounds covering every group's ``attr`` (``"obs"`` or
    ``"action"``) bounds: the elementwise min / max over the groups, with 0 as the
    bound of a column a group leaves as padding."""
    lows = [np.asarray(getattr(g, f"{attr}_low"), np.float32) for g in groups]
    highs = [np.asarray(getattr(g, f"{attr}_high"), np.float32) for g in groups]
    width = max(len(x) for x in lows)
    lo = np.full((len(groups), width), np.inf, np.float32)
    hi = np.full((len(groups), width), -np.inf, np.float32)
    for i, (a, b) in enumerate(zip(lows, highs, strict=True)):
        lo[i], hi[i] = 0.0, 0.0
        lo[i, : len(a)], hi[i, : len(b)] = a, b
    return lo.min(0), hi.max(0)


def check_groups(groups, n_agents: int, discrete: bool) -> None:
    """ValueError unless ``groups`` tile agents ``0 .. n_agents - 1`` in order, have
    distinct names and consistent bounds (a task's own declaration error)."""
    if not groups:
        raise ValueError("a task needs at least one agent group")
    names = [g.name for g in groups]
    if len(set(names)) != len(names):
        raise ValueError(f"agent group names must be distinct, got {names}")
    at = 0
    for g in groups:
        if g.start != at or g.count < 1:
            raise ValueError(
                f"agent group {g.name!r} covers agents {g.start}..{g.stop - 1}; groups must "
                f"tile the agent axis in order (next free agent: {at})"
            )
        if g.obs_low.shape != g.obs_high.shape or g.obs_low.ndim != 1:
            raise ValueError(f"agent group {g.name!r}: obs bounds must be two (D_g,) arrays")
        if g.action_low.shape != g.action_high.shape or g.action_low.ndim != 1:
            raise ValueError(f"agent group {g.name!r}: action bounds must be two (A_g,) arrays")
        if discrete != (g.n_discrete is not None):
            raise ValueError(
                f"agent group {g.name!r}: n_discrete must be set exactly when the task's "
                "actions are discrete"
            )
        at = g.stop
    if at != n_agents:
        raise ValueError(f"agent groups cover {at} agents, the task has {n_agents}")


def agent_names(groups) -> list[str]:
    """Every agent's name along the agent axis (``robot_0, ..., drone_0, ...``)."""
    return [a for g in groups for a in g.agents]

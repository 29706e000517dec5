"""Scripted baselines: a centralized hand-written policy per task.

``scripted_policy(env, allocator="greedy", seed=0)`` returns a policy
``policy(state, obs) -> actions`` for a :class:`~mjmarl.engine.BatchEnv` of any
preset: the class that the task's ``scripted_policy`` reference names
(:attr:`mjmarl.tasks.Task.scripted_policy`; a user's task may point to a file of
its own).  The shipped ones:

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
allocation (:func:`mjmarl.baselines.allocation.solve`), and it runs only for the envs whose
allocation problem changed in that step (a new episode, an item collected, a
request served or a robot freed, a target discovered or covered, a drone lost).
The policy accumulates the solver time in ``solve_time_s`` and the number of
solves in ``n_solves`` (read by :mod:`mjmarl.evaluate`).

**Allocators.**  ``allocator`` is the :func:`mjmarl.baselines.allocation.solve` method:
``"greedy"``, ``"hungarian"``, ``"lp"`` or ``"milp"``.  ``hungarian`` is the
one-agent-per-task solver: on picking every item gets at most one robot (items
above every single robot's level are then never collected), and it is refused on
coverage presets whose targets need several drones.  The policies are
deterministic; ``seed`` is accepted for the common policy interface and unused.

Subclass :class:`~mjmarl.baselines.base.ScriptedPolicy` (allocator, timing,
episode starts) for a new one.
"""

from __future__ import annotations

import inspect
from pathlib import Path

from mjmarl.baselines.base import ScriptedPolicy
from mjmarl.engine.registry import load_object

__all__ = ["ScriptedPolicy", "scripted_policy"]


def scripted_policy(env, allocator: str = "greedy", seed: int = 0) -> ScriptedPolicy:
    """The scripted baseline of ``env``'s task (see the module docs).

    Resolves the task's ``scripted_policy`` reference (a ``.py`` path relative to
    the file of the task's class) and calls it with ``(env, allocator, seed)``.
    """
    task = env.task
    ref = getattr(task, "scripted_policy", None)
    if ref is None:
        raise ValueError(
            f"no scripted policy for task {task.name!r}: its class sets no scripted_policy"
        )
    try:
        base_dir = Path(inspect.getfile(type(task))).parent
    except TypeError:  # a class defined interactively
        base_dir = None
    try:
        cls = load_object(ref, base_dir)
    except (ImportError, AttributeError, ValueError) as e:
        raise ValueError(
            f"scripted policy {ref!r} of task {task.name!r} cannot be loaded: {e}"
        ) from e
    return cls(env, allocator, seed)

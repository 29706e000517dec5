"""Scripted scout-and-pick baseline: drones sweep and report, robots pick as in picking.

**What it reads.**  A centralized controller over the task state, restricted to
what the agents know: the robots work on the present items in the union of the
robots' knowledge (:meth:`mjmarl.tasks.scout.ScoutPick.known`: their own sightings,
plus the team map with ``comm`` on), never on an item no robot knows of; the drones
and the robots read their own poses (``env.qpos``), the robots' levels and the
known items' positions and levels.  So with ``comm="none"`` what the drones see
never reaches the robots' plan.

**Drones** sweep the arena with the coverage baseline's frontier split
(:class:`~mjmarl.baselines.coverage.FrontierSweep`, cells of ``explore_cell``,
seen from ``drone_sight``), flying with
:func:`~mjmarl.baselines.control.drone_velocity`; with every cell seen they hover.

**Robots** are allocated to the known items and drive, gather and pick exactly as
:class:`~mjmarl.baselines.picking.PickingPolicy` does (the allocator of the policy,
level requirements, slots around an item); a robot with no known item to work on
explores by its own frontier sweep (cells seen from the robots' ``sight``, and
with ``comm`` on from the drones' too: the shared map tells them where nothing is).
"""

from __future__ import annotations

import numpy as np

from mjmarl.baselines.control import drone_velocity, ground_pose
from mjmarl.baselines.coverage import FrontierSweep
from mjmarl.baselines.picking import PickingPolicy


class ScoutPickPolicy(PickingPolicy):
    """Scripted mixed team for the scout_pick task (see the module docs)."""

    explore_cell = 0.5

    def __init__(self, env, allocator: str = "greedy", seed: int = 0):
        super().__init__(env, allocator, seed)
        cfg, b = self.cfg, self.num_envs
        self.drone_sweep = FrontierSweep(cfg.arena_size, self.explore_cell, cfg.drone_sight, b)
        self.robot_sweep = FrontierSweep(cfg.arena_size, self.explore_cell, cfg.sight, b)

    def __call__(self, state, obs) -> np.ndarray:
        cfg, task = self.cfg, self.task
        ts = state.task
        qpos = self.env.qpos(state)
        xy, yaw = ground_pose(task, qpos)
        dxy = np.asarray(qpos, np.float64)[:, task.drones.qpos[:, :2]]
        b, r, d = self.num_envs, task.n_robots, task.n_drones
        new = self.new_episode(state)
        for sweep in (self.drone_sweep, self.robot_sweep):
            sweep.reset(new)
        self.drone_sweep.mark(dxy, np.ones((b, d), bool))
        self.robot_sweep.mark(xy, np.ones((b, r), bool))
        if cfg.comm != "none":
            self.robot_sweep.seen |= self.drone_sweep.seen
        known_r, _ = _batched_known(task, ts)
        usable = np.asarray(ts.present, bool) & known_r.any(1)
        explore = self.robot_sweep.goals(xy, np.ones((b, r), bool))
        robots = self.lbf_actions(
            new, xy, yaw, ts.item_xy, usable, ts.item_level, ts.agent_level, explore
        )
        goal = self.drone_sweep.goals(dxy, np.ones((b, d), bool))
        v = drone_velocity(dxy, goal, cfg.drone_speed, dt=task.control_dt)
        drones = np.clip(v, -cfg.drone_speed, cfg.drone_speed).astype(np.float32)
        return self.env.join_actions({"robot": robots, "drone": drones})


def _batched_known(task, ts):
    """(B, R, M), (B, D, M) numpy versions of :meth:`ScoutPick.known` for a batch."""
    rs, ds = np.asarray(ts.robot_seen, bool), np.asarray(ts.drone_seen, bool)
    if task.cfg.comm == "none":
        return rs, ds
    team = rs.any(1) | ds.any(1)  # (B, M)
    return (
        np.broadcast_to(team[:, None], rs.shape),
        np.broadcast_to(team[:, None], ds.shape),
    )

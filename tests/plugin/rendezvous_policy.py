"""Scripted rendezvous team: every robot drives to the point (a tiny baseline of its own)."""

from __future__ import annotations

import numpy as np

from mjmarl.baselines.base import ScriptedPolicy
from mjmarl.baselines.control import GroundController, ground_actions, ground_pose


class RendezvousPolicy(ScriptedPolicy):
    """Every robot heads for the point itself and stops within ``tol`` of it; the
    controller's avoidance spreads the team around the point.  (Stopping at the
    edge of ``meet_radius`` instead leaves late robots blocked in crowded corners.)"""

    tol = 0.1

    def __init__(self, env, allocator: str = "greedy", seed: int = 0):
        super().__init__(env, allocator, seed)
        self.ctl = GroundController.for_config(self.cfg)
        self.half = (self.cfg.arena_size[0] / 2, self.cfg.arena_size[1] / 2)

    def __call__(self, state, obs) -> np.ndarray:
        xy, yaw = ground_pose(self.task, self.env.qpos(state))  # (B, N, 2), (B, N)
        goal = np.broadcast_to(np.asarray(state.task.point, np.float64)[:, None, :], xy.shape)
        v, w, alpha = self.ctl(xy, yaw, goal, bounds=self.half, tol=self.tol)
        return ground_actions(self.cfg, v, w, np.zeros_like(v, bool), alpha)[..., :2]

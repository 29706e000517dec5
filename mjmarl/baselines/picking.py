"""Scripted picking baseline: allocate robot groups to items, drive there, pick together.

**Allocation** (per env, host side, only at the start of an episode and whenever an
item was collected): tasks are the present items.  ``utility[a, t] = D - dist(a, t)``
with ``D`` the arena diagonal plus one metre (positive, so the solver prefers using
every robot that can help, then short walks); ``requirement`` is the item's level
with ``levels`` the robots' levels, ``capacity`` ``min(item level, N)`` (no item needs
more robots than its level).  With ``allocator="hungarian"`` the capacity is 1: only
items some single robot can lift are allocated.  Robots the solver leaves idle wait
near the closest present item no group works on (outside the pick radius), or
hold their position when every item is being worked on.

**Approach**: the members of an item's group get distinct *slots* on a circle of
``slot_radius`` around it: centred on the mean bearing of the members as seen from
the item and spread by up to 1.2 rad, in the members' angular order (so nobody has
to cross a teammate); a lone robot approaches straight from where it is.  Slots
stay inside the largest arc of valid angles around the item: 17 cm from the
walls, and farther from every other present item than from their own (a pick
counts for the robot's nearest item); near a wall or a corner the group is
shifted into that arc and squeezed if it does not fit.  Robots drive with
:class:`~mjmarl.baselines.control.GroundController` (potential fields with braking
between robots and walls; every present item is a static obstacle of the item's
ball radius).

**Picking**: a robot sets the pick channel whenever it is within the pick radius of a
present item (picking costs nothing and only adds level to the robot's nearest item
in reach); an item is collected the step the last member of its group is in reach.

Privileged state read: ``PickingState`` (item positions, levels, presence, robot
levels) and the robots' poses; it works in every ``action_mode``.
"""

from __future__ import annotations

import numpy as np

from mjmarl.baselines.base import ScriptedPolicy
from mjmarl.baselines.control import GroundController, ground_actions, ground_pose, wrap_angle

ITEM_RADIUS = 0.1  # the item ball (assets/item.xml)
_ARC_SAMPLES = 48  # slot angles tested around an item


class PickingPolicy(ScriptedPolicy):
    """Scripted LBF team for the picking task (see the module docs)."""

    slot_radius = 0.36
    stage_radius = 0.75

    def __init__(self, env, allocator: str = "greedy", seed: int = 0):
        super().__init__(env, allocator, seed)
        cfg = self.cfg
        b, n, m = self.num_envs, cfg.n_agents, cfg.n_items  # the robots
        self.half = (cfg.arena_size[0] / 2, cfg.arena_size[1] / 2)
        self.big = float(np.hypot(*cfg.arena_size)) + 1.0
        self.ctl = GroundController.for_config(cfg)
        self.assign = np.full((b, n), -1, np.int64)
        self.present = np.zeros((b, m), bool)
        self.solved = np.zeros(b, bool)

    # ------------------------------------------------------------ allocation
    def _allocate(self, env_i, xy, item_xy, present, item_level, agent_level):
        items = np.flatnonzero(present)
        self.assign[env_i] = -1
        if items.size == 0:
            return
        dist = np.linalg.norm(xy[:, None, :] - item_xy[None, items, :], axis=-1)
        req = item_level[items]
        if self.allocator == "hungarian":
            cap = 1
        else:
            cap = np.minimum(req, len(xy))
        alloc = self.solve(self.big - dist, capacity=cap, requirement=req, levels=agent_level)
        at = alloc.agent_task
        self.assign[env_i] = np.where(at >= 0, items[np.maximum(at, 0)], -1)

    # ------------------------------------------------------------ control
    def __call__(self, state, obs) -> np.ndarray:
        ts = state.task
        xy, yaw = ground_pose(self.task, self.env.qpos(state))
        return self.lbf_actions(
            self.new_episode(state), xy, yaw, ts.item_xy, ts.present, ts.item_level, ts.agent_level
        )

    def lbf_actions(
        self, new, xy, yaw, item_xy, present, item_level, agent_level, explore=None
    ) -> np.ndarray:
        """(B, N, 3) robot actions (or (B, N) discrete) of the module docs from the
        robots' poses and the items they may use (``present``: the items to work on).

        Re-allocates the envs that start an episode (``new``) or whose ``present`` set
        changed.  ``explore`` (B, N, 2): goals of the robots left without an item to
        work on or wait at (default: they hold their position)."""
        cfg = self.cfg
        item_xy = np.asarray(item_xy, np.float64)
        present = np.asarray(present, bool)
        item_level, agent_level = np.asarray(item_level), np.asarray(agent_level)
        redo = new | ~self.solved | np.any(present != self.present, -1)
        for e in np.flatnonzero(redo):
            self._allocate(e, xy[e], item_xy[e], present[e], item_level[e], agent_level[e])
        self.present = present.copy()
        self.solved[:] = True
        goal = self._goals(xy, item_xy, present, xy if explore is None else explore)
        v, w, alpha = self.ctl(
            xy,
            yaw,
            goal,
            obstacles=item_xy,
            obstacle_radius=ITEM_RADIUS,
            obstacle_mask=present,
            bounds=self.half,
        )
        d_item = np.linalg.norm(xy[:, :, None, :] - item_xy[:, None, :, :], axis=-1)
        reach = np.any(present[:, None, :] & (d_item <= cfg.pick_radius - 0.01), -1)
        return ground_actions(cfg, v, w, reach, alpha)

    def _arcs(self, item_xy, present):
        """Largest arc of valid slot angles around every item: (full, start, length), (B, M).

        A slot angle is valid when the slot keeps 17 cm from the walls and is farther
        from every other present item than from its own (picks there count for the
        nearest item).  ``full``: every angle is valid.
        """
        s = _ARC_SAMPLES
        theta = np.arange(s) * (2 * np.pi / s)
        ring = self.slot_radius * np.stack([np.cos(theta), np.sin(theta)], -1)  # (S, 2)
        cand = item_xy[:, :, None, :] + ring  # (B, M, S, 2)
        hw, hd = self.half
        margin = 0.17
        ok = (np.abs(cand[..., 0]) <= hw - margin) & (np.abs(cand[..., 1]) <= hd - margin)
        d = np.linalg.norm(cand[:, :, :, None, :] - item_xy[:, None, None, :, :], axis=-1)
        m = item_xy.shape[1]
        other = present[:, None, :] & ~np.eye(m, dtype=bool)[None]  # (B, M, M)
        ok &= np.all(~other[:, :, None, :] | (d > self.slot_radius + 0.06), -1)
        run = np.zeros(ok.shape[:2], np.int64)
        best = np.zeros_like(run)
        end = np.zeros_like(run)
        for j in range(2 * s):  # circular runs of valid samples
            run = np.where(ok[..., j % s], run + 1, 0)
            longer = run > best
            best = np.where(longer, run, best)
            end = np.where(longer, j, end)
        best = np.minimum(best, s)
        full = ok.all(-1)
        start = (end - best + 1) * (2 * np.pi / s)
        length = np.maximum(best - 1, 0) * (2 * np.pi / s)
        return full, start, np.where(best > 0, length, -1.0)

    def _goals(self, xy, item_xy, present, rest):
        """(B, N, 2) goal of every robot: its slot, a staging point, or ``rest``."""
        b, n = xy.shape[:2]
        m = item_xy.shape[1]
        task = self.assign
        has = task >= 0
        tgt = np.take_along_axis(item_xy, np.maximum(task, 0)[..., None], 1)  # (B, N, 2)
        off = xy - tgt
        bearing = np.arctan2(off[..., 1], off[..., 0])
        member = has[..., None] & (task[..., None] == np.arange(m))  # (B, N, M)
        unit = np.stack([np.cos(bearing), np.sin(bearing)], -1)
        mean = np.einsum("bnm,bnk->bmk", member.astype(np.float64), unit)  # (B, M, 2)
        base_item = np.arctan2(mean[..., 1], mean[..., 0])
        base = np.take_along_axis(base_item, np.maximum(task, 0), 1)  # (B, N)
        rel = wrap_angle(bearing - base)
        same = has[:, :, None] & has[:, None, :] & (task[:, :, None] == task[:, None, :])
        idx = np.arange(n)
        before = (rel[:, None, :] < rel[:, :, None]) | (
            (rel[:, None, :] == rel[:, :, None]) & (idx[None, :] < idx[:, None])
        )
        rank = np.sum(same & before, -1)
        k = np.sum(same, -1)
        spread = np.minimum(2 * np.pi / np.maximum(k, 1), 1.2)
        centre = np.where(k > 1, base, bearing)
        # keep the slots inside the largest valid arc around the item (walls, other items)
        full, start, length = (
            np.take_along_axis(a, np.maximum(task, 0), 1) for a in self._arcs(item_xy, present)
        )
        half = (k - 1) / 2 * spread
        fits = length >= 2 * half
        spread = np.where(fits | (k < 2), spread, np.maximum(length, 0) / np.maximum(k - 1, 1))
        half = (k - 1) / 2 * spread
        off = np.mod(centre - start, 2 * np.pi)
        off = np.where(off > length, np.where(off - length < 2 * np.pi - off, length, 0.0), off)
        off = np.clip(off, half, np.maximum(length - half, half))
        inside = np.where(full | (length < 0), centre, start + off)
        angle = inside + (rank - (k - 1) / 2) * spread
        slot = tgt + self.slot_radius * np.stack([np.cos(angle), np.sin(angle)], -1)

        # idle robots: wait near the closest present item nobody works on
        worked = np.any(member, 1)  # (B, M)
        d = np.linalg.norm(xy[:, :, None, :] - item_xy[:, None, :, :], axis=-1)
        free = present & ~worked
        d_free = np.where(free[:, None, :], d, np.inf)
        j = np.argmin(d_free, -1)
        has_free = np.isfinite(np.min(d_free, -1))
        it = np.take_along_axis(item_xy, j[..., None], 1)
        dj = np.take_along_axis(d, j[..., None], -1)[..., 0]
        towards = (xy - it) / np.maximum(dj, 1e-9)[..., None]
        stage = np.where((dj > self.stage_radius)[..., None], it + self.stage_radius * towards, xy)
        idle = np.where(has_free[..., None], stage, rest)
        return np.where(has[..., None], slot, idle)

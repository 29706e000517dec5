"""Scripted coverage baseline: drone groups on known targets, frontier sweep, hazard safety.

**Team knowledge.**  The policy is centralized: it pools the memories of all drones
(a target or hazard is *known* once any drone has seen it: ``seen_target`` /
``seen_hazard`` of the state, union over drones; a target is *known covered* when
``known_covered`` says so for some drone), whatever ``comm`` is.  It never uses
``target_xy`` / ``hazard_xy`` entries nobody has seen, nor the true ``covered``
flags.

**Allocation** (per env, host side, only when the set of known uncovered targets or
of live drones changed: an episode start, a target discovered or covered, a drone
lost): tasks are the known uncovered targets, agents the live drones,
``utility[a, t] = D - dist(a, t)`` (``D`` the arena diagonal plus one metre),
``requirement = capacity = agents_per_target`` (a count).  ``hungarian`` handles
only ``agents_per_target = 1`` (a ``ValueError`` otherwise).

**Goals.**  A lone drone flies to its target.  A group of ``k`` drones takes
distinct points on a circle of ``0.45 * cover_radius`` around the target (in the
members' angular order) and waits there until all ``k`` are within
``cover_radius`` at once.  Goals inside the safety circle of a known hazard are
moved to the safe point of a ring around the target closest to the wanted one.
Drones without a target **explore**: the policy keeps, per env, a grid of
``explore_cell`` cells marked seen when their centre came within ``sight`` (minus
half a cell) of a live drone; each exploring drone flies to the nearest unseen
cell among those it is the closest exploring drone to (a Voronoi split of the
frontier, so drones fan out), or the nearest unseen cell at all.  Unseen cells
inside a known hazard's safety circle are never goals.  With nothing to do a drone
hovers.

**Safety.**  :func:`~mjmarl.baselines.control.drone_velocity` adds repulsion between
drones and then filters every command through the barrier condition of the known
hazards with ``safe_radius = hazard_radius + hazard_margin``: a drone never flies
within the margin of a hazard the team knows of.  Hazards are seen from ``sight``
(1.5 m in the presets) away, far beyond a step's travel, so with the filter no
drone dies in practice; a hazard nobody has seen yet is not avoided (it could only
kill a drone that spawned next to it, which the spawn spacing rules out).

Privileged state read: ``CoverageState`` under the "known" restriction above and
the drones' positions; it works in both action modes (``velocity``; ``discrete``
picks the safe compass move best aligned with the filtered velocity).
"""

from __future__ import annotations

import numpy as np

from mjmarl.baselines.base import ScriptedPolicy
from mjmarl.baselines.control import drone_actions, drone_velocity

_RING = 12  # candidate goal points around a target


class CoveragePolicy(ScriptedPolicy):
    """Scripted drone team for the coverage task (see the module docs)."""

    explore_cell = 0.5
    hazard_margin = 0.2

    def __init__(self, env, allocator: str = "greedy", seed: int = 0):
        super().__init__(env, allocator, seed)
        cfg = self.cfg
        if allocator == "hungarian" and cfg.agents_per_target > 1:
            raise ValueError(
                "allocator 'hungarian' assigns one agent per task, but this coverage preset "
                f"needs agents_per_target={cfg.agents_per_target} drones per target; use "
                "'greedy', 'lp' or 'milp'"
            )
        b, n, t = self.num_envs, self.n_agents, cfg.n_targets
        hw, hd = cfg.arena_size[0] / 2, cfg.arena_size[1] / 2
        self.half = (hw, hd)
        self.big = float(np.hypot(*cfg.arena_size)) + 1.0
        self.safe = cfg.hazard_radius + self.hazard_margin
        self.sweep = FrontierSweep(cfg.arena_size, self.explore_cell, cfg.sight, b)
        self.assign = np.full((b, n), -1, np.int64)
        self.sig_open = np.zeros((b, t), bool)
        self.sig_alive = np.zeros((b, n), bool)
        self.started = np.zeros(b, bool)
        ang = np.linspace(0, 2 * np.pi, _RING, endpoint=False)
        self.ring = np.concatenate(
            [np.zeros((1, 2)), 0.7 * cfg.cover_radius * np.stack([np.cos(ang), np.sin(ang)], -1)]
        )

    # ------------------------------------------------------------ allocation
    def _allocate(self, e, xy, target_xy, alive, open_t):
        self.assign[e] = -1
        drones = np.flatnonzero(alive)
        targets = np.flatnonzero(open_t)
        if drones.size == 0 or targets.size == 0:
            return
        k = self.cfg.agents_per_target
        dist = np.linalg.norm(xy[drones][:, None, :] - target_xy[targets][None], axis=-1)
        alloc = self.solve(self.big - dist, capacity=k, requirement=None if k == 1 else k)
        at = alloc.agent_task
        self.assign[e, drones] = np.where(at >= 0, targets[np.maximum(at, 0)], -1)

    # ------------------------------------------------------------ control
    def __call__(self, state, obs) -> np.ndarray:
        cfg = self.cfg
        ts = state.task
        alive = np.asarray(ts.alive, bool)
        txy = np.asarray(ts.target_xy, np.float64)
        hz = np.asarray(ts.hazard_xy, np.float64)
        known_t = np.asarray(ts.seen_target, bool).any(1)  # (B, T)
        known_cov = np.asarray(ts.known_covered, bool).any(1)
        known_h = np.asarray(ts.seen_hazard, bool).any(1)  # (B, H)
        xy = np.asarray(self.env.qpos(state), np.float64)[:, self.task.drones.qpos[:, :2]]
        b, n = alive.shape

        new = self.new_episode(state) | ~self.started
        self.sweep.reset(new)
        open_t = known_t & ~known_cov
        redo = new | np.any(open_t != self.sig_open, 1) | np.any(alive != self.sig_alive, 1)
        for e in np.flatnonzero(redo):
            self._allocate(e, xy[e], txy[e], alive[e], open_t[e])
        self.sig_open, self.sig_alive = open_t.copy(), alive.copy()
        self.started[:] = True
        # a target that got covered (or a drone that died) since: drop the assignment
        task = np.where(alive & (self.assign >= 0), self.assign, -1)
        task = np.where(np.take_along_axis(open_t, np.maximum(task, 0), 1), task, -1)

        goal = np.where((task >= 0)[..., None], self._target_goals(xy, txy, task, hz, known_h), xy)
        explore = alive & (task < 0)
        if explore.any():
            goal = np.where(
                explore[..., None], self._explore_goals(xy, alive, explore, hz, known_h), goal
            )
        v = drone_velocity(
            xy,
            goal,
            cfg.max_speed,
            active=alive,
            hazards=hz,
            hazard_known=known_h,
            safe_radius=self.safe,
            dt=self.task.control_dt,
        )
        return drone_actions(cfg, v, xy, hz, known_h, safe_radius=self.safe)

    def _target_goals(self, xy, txy, task, hz, known_h):
        """(B, N, 2) cover points of the drones with a target."""
        cfg = self.cfg
        b, n = task.shape
        t = txy.shape[1]
        k = cfg.agents_per_target
        has = task >= 0
        tgt = np.take_along_axis(txy, np.maximum(task, 0)[..., None], 1)  # (B, N, 2)
        want = tgt
        if k > 1:
            off = xy - tgt
            bearing = np.arctan2(off[..., 1], off[..., 0])
            member = has[..., None] & (task[..., None] == np.arange(t))
            unit = np.stack([np.cos(bearing), np.sin(bearing)], -1)
            mean = np.einsum("bnt,bnk->btk", member.astype(np.float64), unit)
            base = np.take_along_axis(
                np.arctan2(mean[..., 1], mean[..., 0]), np.maximum(task, 0), 1
            )
            rel = np.angle(np.exp(1j * (bearing - base)))
            same = has[:, :, None] & has[:, None, :] & (task[:, :, None] == task[:, None, :])
            idx = np.arange(n)
            before = (rel[:, None, :] < rel[:, :, None]) | (
                (rel[:, None, :] == rel[:, :, None]) & (idx[None, :] < idx[:, None])
            )
            rank = np.sum(same & before, -1)
            size = np.maximum(np.sum(same, -1), 1)
            ang = base + 2 * np.pi * (rank - (size - 1) / 2) / size
            r = 0.45 * cfg.cover_radius
            want = tgt + r * np.stack([np.cos(ang), np.sin(ang)], -1)
        if hz.shape[1] == 0:
            return want
        # move goals out of the known hazards' safety circles: the safe ring point
        # around the target closest to the wanted goal
        cand = tgt[:, :, None, :] + self.ring[None, None]  # (B, N, R, 2)
        d_h = np.linalg.norm(cand[:, :, :, None, :] - hz[:, None, None, :, :], axis=-1)
        unsafe = np.any(known_h[:, None, None, :] & (d_h < self.safe + 0.05), -1)
        score = np.linalg.norm(cand - want[:, :, None, :], axis=-1) + 1e3 * unsafe
        best = np.take_along_axis(cand, np.argmin(score, -1)[..., None, None], 2)[:, :, 0]
        d_want = np.linalg.norm(want[:, :, None, :] - hz[:, None, :, :], axis=-1)
        bad = np.any(known_h[:, None, :] & (d_want < self.safe + 0.05), -1)
        return np.where(bad[..., None], best, want)

    def _explore_goals(self, xy, alive, explore, hz, known_h):
        """(B, N, 2) frontier goals of the exploring drones (see the module docs)."""
        self.sweep.mark(xy, alive)
        blocked = None
        if hz.shape[1]:
            dh = np.linalg.norm(self.sweep.cells[None, :, None, :] - hz[:, None, :, :], axis=-1)
            blocked = np.any(known_h[:, None, :] & (dh < self.safe + 0.1), -1)
        return self.sweep.goals(xy, explore, blocked)


class FrontierSweep:
    """Exploration by frontier cells, per env (host side, NumPy).

    The arena is cut into square cells of ``cell`` metres; a cell is *seen* once its
    centre came within ``sight`` minus half a cell of an active observer
    (:meth:`mark`).  Each exploring agent's goal (:meth:`goals`) is the nearest unseen
    cell among those it is the closest exploring agent to (a Voronoi split of the
    frontier, so agents fan out), or else the nearest unseen cell at all; with no
    unseen cell left it stays where it is.
    """

    def __init__(self, arena_size, cell: float, sight: float, num_envs: int):
        hw, hd = arena_size[0] / 2, arena_size[1] / 2
        gx, gy = np.meshgrid(
            np.arange(-hw + cell / 2, hw, cell), np.arange(-hd + cell / 2, hd, cell), indexing="ij"
        )
        self.cells = np.stack([gx.ravel(), gy.ravel()], -1)  # (G, 2)
        self.reach = (sight - cell / 2) ** 2
        self.seen = np.zeros((num_envs, len(self.cells)), bool)

    def reset(self, envs) -> None:
        """Forget what the envs selected by ``envs`` (B,) bool have seen."""
        self.seen[envs] = False

    def mark(self, xy, active) -> None:
        """Mark the cells seen from ``xy`` (B, N, 2) by the ``active`` (B, N) agents."""
        d2 = np.sum((xy[:, :, None, :] - self.cells[None, None]) ** 2, -1)  # (B, N, G)
        self.seen |= np.any(active[..., None] & (d2 <= self.reach), 1)

    def goals(self, xy, explore, blocked=None):
        """(B, N, 2) goals of the ``explore`` (B, N) agents; ``blocked`` (B, G) cells
        are never goals."""
        d2 = np.sum((xy[:, :, None, :] - self.cells[None, None]) ** 2, -1)
        todo = ~self.seen if blocked is None else ~self.seen & ~blocked
        d = np.where(explore[..., None] & todo[:, None, :], d2, np.inf)
        owner = np.argmin(d, 1)  # (B, G) closest exploring agent of each cell
        mine = owner[:, None, :] == np.arange(xy.shape[1])[None, :, None]
        d_own = np.where(mine, d, np.inf)
        pick = np.where(np.isfinite(d_own.min(-1)), np.argmin(d_own, -1), np.argmin(d, -1))
        some = np.isfinite(d.min(-1))
        return np.where(some[..., None], self.cells[pick], xy)

"""Scripted delivery baseline: fetch requested shelves, deliver, put them back.

**Roles** (read every step from ``DeliveryState``): a robot carrying a *requested*
shelf drives to the nearest station (the delivery happens by itself within
``station_radius``); a robot carrying any other shelf (typically the one it just
delivered) returns it to the nearest free slot (by path cost; a slot claimed by
another returning robot is skipped, lower indices claiming first: a loop over the
agents, vectorised over envs, run only when a robot needs a new slot) and unloads
there; a free robot fetches the requested shelf it is allocated to and loads it at
its slot.  Free robots with nothing to fetch park under the nearest stored,
unrequested shelf when they stand in an aisle or on a station (aisles stay clear).

**Allocation** (per env, host side, only when the set of free robots or of
requested stored shelves changed: an episode start, a load, a shelf put back, a
new request): ``utility[a, s] = D - manhattan(a, slot of s)`` (``D`` the grid's
width plus depth plus one metre; unloaded robots drive under the shelves, so the
Manhattan distance on the grid is their path length), capacity 1, no
requirement.  ``hungarian`` is exact here.

**Planning** on the shelf grid (``cell_size`` cells of
:func:`mjmarl.tasks.delivery.make_layout`): every step a cost-to-go field to each
robot's goal cell is computed for all robots of all envs at once (Bellman-Ford
sweeps over the 4-neighbour grid in NumPy, until nothing changes).

- A **loaded** robot may not enter a cell holding a stored shelf (its raised lift
  plate would hit the board), so it is routed over the aisles, the bottom rows and
  free slots; aisles are one cell wide and two-way, conflicts are settled by the
  priorities below.
- An **unloaded** robot may cross every cell, but pays more for aisle (1.5) and
  station (3) cells than for cells under shelves (1), which keeps it out of the
  loaded robots' way.
- **Priorities** settle conflicts: carrying a requested shelf > carrying another >
  free, then the lower index.  Cells other robots hold (where they are and where
  they head) cost extra: 6 when that robot has priority, 1 otherwise.  The next
  ``horizon`` cells of every robot's route are *reserved* against lower-priority
  robots: those do not enter them (they wait, or take another way), and one that
  stands in them steps aside to a neighbour off the route, or, where it cannot (a
  one-cell aisle), moves ahead of the coming robot until it can.  A robot that made
  no progress for ``stuck_steps`` steps takes a random allowed move (a generator
  seeded by ``seed``), which breaks the rare remaining standoffs.

Robots follow the field from cell centre to cell centre: a robot commits to its
next cell at a cell centre (and keeps it until it gets there, unless a robot with
priority takes it), aims up to three cells ahead along straight runs and turns in
place at corners, so a loaded robot stays within a few centimetres of the aisle's
centre line; the planar robot drives backwards to a cell behind it (the wheeled
robot's caster makes reversing unstable, it always turns).  Motion is
:class:`~mjmarl.baselines.control.GroundController` without the potential field (it
would push robots off their lanes) but with its braking, which stops a robot
behind another one.

Privileged state read: ``DeliveryState`` (where every shelf is, which are carried
and requested) and the robots' poses; it works in every ``action_mode``.
"""

from __future__ import annotations

import numpy as np

from mjmarl.baselines.base import ScriptedPolicy
from mjmarl.baselines.control import GroundController, ground_actions, ground_pose

INF = np.inf
#: moves (d col, d row) in the order of :attr:`Grid.nb`: north, south, west, east
MOVES = ((0, -1), (0, 1), (-1, 0), (1, 0))


class Grid:
    """The delivery layout as a grid of cells (static NumPy arrays).

    Cell ``k = row * w + col`` (row 0 at the top wall, the stations in the bottom
    row); index ``n`` (one past the last cell) stands for "outside the grid".
    """

    def __init__(self, task):
        cfg = task.cfg
        lay = task.layout
        self.w, self.h = cfg.grid_shape
        self.c = float(cfg.cell_size)
        self.n = self.w * self.h
        cols, rows = np.meshgrid(np.arange(self.w), np.arange(self.h), indexing="xy")
        self.col, self.row = cols.ravel(), rows.ravel()
        self.centers = np.stack(
            [(self.col - (self.w - 1) / 2) * self.c, ((self.h - 1) / 2 - self.row) * self.c], -1
        )
        self.slot_cell = self.cell_of(lay.slots)
        self.station_cell = self.cell_of(lay.stations)
        self.is_slot = np.zeros(self.n, bool)
        self.is_slot[self.slot_cell] = True
        self.is_station = np.zeros(self.n, bool)
        self.is_station[self.station_cell] = True
        nb = np.full((self.n + 1, 4), self.n, np.int64)
        for k, (dc, dr) in enumerate(MOVES):
            c2, r2 = self.col + dc, self.row + dr
            ok = (c2 >= 0) & (c2 < self.w) & (r2 >= 0) & (r2 < self.h)
            nb[: self.n][ok, k] = (r2 * self.w + c2)[ok]
        self.nb = nb  # (n + 1, 4) neighbours; the outside's are the outside
        self.adjacent = np.zeros((self.n + 1, self.n + 1), bool)
        self.adjacent[np.arange(self.n)[:, None], nb[: self.n]] = True
        self.adjacent[:, self.n] = False

    def cell_of(self, xy):
        """Cell index of points ``xy`` (..., 2) (clipped to the grid)."""
        xy = np.asarray(xy, np.float64)
        col = np.clip(np.rint(xy[..., 0] / self.c + (self.w - 1) / 2), 0, self.w - 1)
        row = np.clip(np.rint((self.h - 1) / 2 - xy[..., 1] / self.c), 0, self.h - 1)
        return (row * self.w + col).astype(np.int64)

    def manhattan(self, a, b):
        """Grid distance in metres between cells ``a`` and ``b`` (broadcast)."""
        return (np.abs(self.col[a] - self.col[b]) + np.abs(self.row[a] - self.row[b])) * self.c

    def _split(self, edge):
        """(4, K, h, w) contiguous move costs from (K, n + 1, 4)."""
        kk = edge.shape[0]
        return np.ascontiguousarray(
            np.moveaxis(edge[:, : self.n].reshape(kk, self.h, self.w, 4), -1, 0)
        )

    @staticmethod
    def _shift(a, dc, dr):
        """``s[..., r, c] = a[..., r + dr, c + dc]`` (inf outside the grid)."""
        out = np.full_like(a, INF)
        h, w = a.shape[-2:]
        out[..., max(0, -dr) : h - max(0, dr), max(0, -dc) : w - max(0, dc)] = a[
            ..., max(0, dr) : h - max(0, -dr), max(0, dc) : w - max(0, -dc)
        ]
        return out

    def _sweeps(self, d, step):
        for _ in range(self.n):
            new = step(d)
            if np.array_equal(new, d):
                break
            d = new
        out = np.full((d.shape[0], self.n + 1), INF)
        out[:, : self.n] = d.reshape(d.shape[0], -1)
        return out

    def cost_to_go(self, goal, edge):
        """(K, n + 1) cost from every cell to ``goal`` (K,).

        ``edge[k, c, m]`` (K, n + 1, 4) is the cost of move ``m`` out of cell ``c``
        (inf: not allowed).  Bellman-Ford sweeps on the grid (shifted arrays,
        vectorised over K) until no value changes.
        """
        kk = goal.shape[0]
        e = self._split(edge)
        d = np.full((kk, self.n), INF)
        d[np.arange(kk), goal] = 0.0
        d = d.reshape(kk, self.h, self.w)

        def step(d):
            new = d
            for m, (dc, dr) in enumerate(MOVES):
                new = np.minimum(new, e[m] + self._shift(d, dc, dr))
            return new

        return self._sweeps(d, step)

    def cost_from(self, source, edge):
        """(K, n + 1) cost of reaching every cell from ``source`` (K,)."""
        kk = source.shape[0]
        e = self._split(edge)
        d = np.full((kk, self.n), INF)
        d[np.arange(kk), source] = 0.0
        d = d.reshape(kk, self.h, self.w)

        def step(d):
            new = d
            for m, (dc, dr) in enumerate(MOVES):
                new = np.minimum(new, self._shift(d + e[m], -dc, -dr))
            return new

        return self._sweeps(d, step)


class DeliveryPolicy(ScriptedPolicy):
    """Scripted warehouse team for the delivery task (see the module docs)."""

    lookahead = 3
    at_center = 0.1  # a robot this close to a cell centre is "at" the cell
    press_radius = 0.12  # load / unload this close to the slot centre
    stuck_steps = 40
    horizon = 8  # cells of a robot's coming path that lower-priority robots keep out of
    wait_cost = 1.0  # staying one step costs as much as one move

    def __init__(self, env, allocator: str = "greedy", seed: int = 0):
        super().__init__(env, allocator, seed)
        task = self.task
        self.grid = Grid(task)
        b, n = self.num_envs, self.n_agents
        s = task.n_slots
        # the wheeled robot's caster makes driving backwards unstable: forward only
        reverse = getattr(self.cfg, "robot", "planar") == "planar"
        kw = dict(repulsion=0.0, tol=0.03, reverse=reverse, k_heading=8.0)
        self.ctl = GroundController.for_config(self.cfg, **kw)
        self.ctl_loaded = GroundController.for_config(self.cfg, turn_in_place=0.25, **kw)
        self.big = self.grid.c * (self.grid.w + self.grid.h) + 1.0
        self.rng = np.random.default_rng(seed)
        self.fetch = np.full((b, n), -1, np.int64)  # shelf to fetch, -1 none
        self.ret_slot = np.full((b, n), -1, np.int64)  # slot to return a shelf to
        self.ref = np.zeros((b, n), np.int64)  # last cell centre reached
        self.wp = np.zeros((b, n), np.int64)  # committed next cell
        self.since = np.zeros((b, n), np.int64)  # steps since ref last changed
        self.sig_free = np.zeros((b, n), bool)
        self.sig_task = np.zeros((b, s), bool)
        self.started = np.zeros(b, bool)

    # ------------------------------------------------------------ allocation
    def _allocate(self, e, cell, free, tasks, shelf_slot):
        self.fetch[e] = -1
        robots = np.flatnonzero(free)
        shelves = np.flatnonzero(tasks)
        if robots.size == 0 or shelves.size == 0:
            return
        slot_cells = self.grid.slot_cell[shelf_slot[shelves]]
        dist = self.grid.manhattan(cell[robots][:, None], slot_cells[None, :])
        alloc = self.solve(self.big - dist, capacity=1)
        at = alloc.agent_task
        self.fetch[e, robots] = np.where(at >= 0, shelves[np.maximum(at, 0)], -1)

    # ------------------------------------------------------------ control
    def __call__(self, state, obs) -> np.ndarray:
        g = self.grid
        ts = state.task
        shelf_slot = np.asarray(ts.shelf_slot)
        carried = np.asarray(ts.carried)
        requested = np.asarray(ts.requested, bool)
        b, n = carried.shape
        bi, ni = np.arange(b)[:, None], np.arange(n)[None, :]
        xy, yaw = ground_pose(self.task, self.env.qpos(state))
        cell = g.cell_of(xy)

        # where the shelves are
        occupied = np.zeros((b, g.n + 1), bool)  # cells holding a stored shelf
        stored = shelf_slot >= 0
        occupied[np.nonzero(stored)[0], g.slot_cell[shelf_slot[stored]]] = True
        req_cell = np.zeros((b, g.n + 1), bool)
        rs = stored & requested
        req_cell[np.nonzero(rs)[0], g.slot_cell[shelf_slot[rs]]] = True
        loaded = carried >= 0
        creq = loaded & np.take_along_axis(requested, np.maximum(carried, 0), 1)
        returning = loaded & ~creq

        # allocation of free robots to requested stored shelves
        free = ~loaded
        tasks = requested & stored
        new = self.new_episode(state) | ~self.started
        redo = new | np.any(free != self.sig_free, 1) | np.any(tasks != self.sig_task, 1)
        for e in np.flatnonzero(redo):
            self._allocate(e, cell[e], free[e], tasks[e], shelf_slot[e])
        self.sig_free, self.sig_task = free.copy(), tasks.copy()
        self.started[:] = True
        fetch = np.where(free & (self.fetch >= 0), self.fetch, -1)
        fetch = np.where(tasks[bi, np.maximum(fetch, 0)], fetch, -1)

        new_ep = np.broadcast_to(new[:, None], (b, n))
        self.ref = np.where(new_ep, cell, self.ref)
        self.wp = np.where(new_ep, cell, self.wp)
        self.ret_slot = np.where(new_ep, -1, self.ret_slot)
        self.since = np.where(new_ep, 0, self.since)

        # priority: carrying a requested shelf > carrying another > free; lower index first
        prio = (2 * creq + returning) * n + (n - 1 - ni)
        higher = prio[:, None, :] > prio[:, :, None]  # higher[b, i, j]: j outranks i
        edge, blocked = self._edges(cell, loaded, occupied, higher)

        goal = self._goals(xy, cell, fetch, shelf_slot, creq, returning, occupied, req_cell, edge)
        # the goal is always enterable (penalties of robots standing there dropped)
        gi = goal[..., None, None]
        land = g.nb[None, None] == gi  # (B, N, n + 1, 4) moves that land on the goal
        edge = np.where(land & np.isfinite(edge), np.minimum(edge, 1.0), edge)
        field = g.cost_to_go(goal.ravel(), edge.reshape(b * n, g.n + 1, 4)).reshape(b, n, g.n + 1)

        # reference cell and the committed next cell
        near_cur = np.linalg.norm(xy - g.centers[cell], axis=-1) < self.at_center
        strayed = (cell != self.ref) & ~g.adjacent[self.ref, cell]
        moved = (near_cur | strayed) & (cell != self.ref)
        self.ref = np.where(near_cur | strayed, cell, self.ref)
        self.since = np.where(moved, 0, self.since + 1)
        at_ref = np.linalg.norm(xy - g.centers[self.ref], axis=-1) < self.at_center
        here = field[bi, ni, self.ref]
        wp_ok = g.adjacent[self.ref, self.wp] | (self.wp == self.ref)
        wp_ok &= ~blocked[bi, ni, self.wp]
        reached = self.wp == self.ref
        wp_hit = (cell[:, None, :] == self.wp[:, :, None]) | (
            self.wp[:, None, :] == self.wp[:, :, None]
        )
        taken = np.any(higher & wp_hit, -1)
        recommit = (at_ref & (reached | taken)) | ~wp_ok | new_ep
        # first pass without reservations: where everybody would go next
        none = np.full((b, n, g.n + 1), self.horizon + 1)
        first = self._choose(field, edge, none)
        wp0 = np.where(recommit, first, self.wp)
        # res[b, i, c]: the earliest of the next ``horizon`` cells at which a robot
        # outranking i passes c (horizon + 1 = none); lower robots keep out of them
        res = self._reservations(self._path(wp0, field, edge), higher)
        best = self._choose(field, edge, res)
        # stuck: a random allowed move
        stuck = (self.since > self.stuck_steps) & (here > 0)
        if stuck.any():
            out = edge[bi, ni, self.ref]
            noise = self.rng.random(out.shape)
            pick = np.argmax(np.where(np.isfinite(out), noise, -1.0), -1)
            rand = np.take_along_axis(g.nb[self.ref], pick[..., None], -1)[..., 0]
            best = np.where(stuck & np.isfinite(out.min(-1)), rand, best)
            self.since = np.where(stuck, 0, self.since)
        self.wp = np.where(recommit | stuck, best, self.wp)
        # evasion: a robot standing in (or heading into) the coming path of a robot
        # with priority steps aside, or moves ahead of it when it cannot
        t_ref = res[bi, ni, self.ref]
        t_wp = res[bi, ni, self.wp]
        toward = (self.wp != self.ref) & (t_wp <= t_ref) & (t_wp <= self.horizon)
        self.wp = np.where(toward & ~at_ref, self.ref, self.wp)  # back to the cell centre
        threatened = (t_ref <= self.horizon) & at_ref & ((self.wp == self.ref) | toward)
        if threatened.any():
            nbr = g.nb[self.ref]
            out = edge[bi, ni, self.ref]
            t_nb = np.where(np.isfinite(out), np.take_along_axis(res, nbr, -1), -1)
            prog = out + np.take_along_axis(field, nbr, -1)
            prog = np.where(np.isfinite(prog), prog, 1e6)
            k = np.argmax(t_nb * 1e7 - prog, -1)
            dodge = np.take_along_axis(nbr, k[..., None], -1)[..., 0]
            better = np.take_along_axis(t_nb, k[..., None], -1)[..., 0] > t_ref
            self.wp = np.where(threatened & better, dodge, self.wp)
        target = self._lookahead(field, edge)
        goal_xy = g.centers[target]

        at_goal = (self.wp == goal) | (self.ref == goal)
        d_goal = np.linalg.norm(xy - g.centers[goal], axis=-1)
        press = ((fetch >= 0) | returning) & at_goal & (d_goal < self.press_radius)
        v, w, alpha = self.ctl(xy, yaw, goal_xy)
        vl, wl, al = self.ctl_loaded(xy, yaw, goal_xy)
        v = np.where(loaded, vl, v)
        w = np.where(loaded, wl, w)
        alpha = np.where(loaded, al, alpha)
        v = np.where(press, 0.0, v)
        return ground_actions(self.cfg, v, w, press, alpha)

    def _edges(self, cell, loaded, occupied, higher):
        """(B, N, n + 1, 4) move costs of every robot, and (B, N, n + 1) cells it may not enter."""
        g = self.grid
        b, n = loaded.shape
        bi, ni = np.arange(b)[:, None], np.arange(n)[None, :]
        base = np.where(g.is_slot, 1.0, 1.5) + np.where(g.is_station, 1.5, 0.0)
        base = np.append(base, INF)
        enter = np.where(loaded[..., None], np.append(np.ones(g.n), INF), base)  # (B, N, n+1)
        blocked = loaded[..., None] & occupied[:, None, :]
        enter = np.where(blocked, INF, enter)
        # cells other robots hold (where they are, where they are heading)
        hot = np.zeros((b, n, g.n + 1))
        hot[bi, ni, cell] = 1.0
        hot[bi, ni, self.wp] = 1.0
        pen = np.where(higher, 6.0, 1.0) * ~np.eye(n, dtype=bool)
        held = np.minimum(np.einsum("bij,bjc->bic", pen, hot), 8.0)
        enter = enter + held
        edge = enter[:, :, g.nb]  # (B, N, n + 1, 4)
        return edge, blocked

    def _goals(self, xy, cell, fetch, shelf_slot, creq, returning, occupied, req_cell, edge):
        """(B, N) goal cell of every robot for its role (see the module docs)."""
        g = self.grid
        b, n = cell.shape
        bi = np.arange(b)[:, None]
        goal = np.where(fetch >= 0, g.slot_cell[shelf_slot[bi, np.maximum(fetch, 0)]], cell)
        d_st = np.linalg.norm(xy[:, :, None, :] - g.centers[g.station_cell][None, None], axis=-1)
        goal = np.where(creq, g.station_cell[np.argmin(d_st, -1)], goal)
        slot_occ = occupied[:, g.slot_cell]
        valid = (self.ret_slot >= 0) & ~np.take_along_axis(
            slot_occ, np.maximum(self.ret_slot, 0), 1
        )
        self.ret_slot = np.where(returning & valid, self.ret_slot, -1)
        need = returning & (self.ret_slot < 0)
        if need.any():
            kk = np.flatnonzero(need.ravel())
            dist = g.cost_from(cell.ravel()[kk], edge.reshape(b * n, g.n + 1, 4)[kk])
            dist = np.where(slot_occ[kk // n], INF, dist[:, g.slot_cell])
            full = np.full((b * n, g.slot_cell.size), INF)
            full[kk] = dist
            full = full.reshape(b, n, -1)
            for i in range(n):  # lower indices claim first (vectorised over envs)
                claimed = np.zeros((b, g.slot_cell.size + 1), bool)
                claimed[bi, np.where(self.ret_slot >= 0, self.ret_slot, -1)] = True
                di = np.where(claimed[:, :-1], INF, full[:, i])
                ok = need[:, i] & np.isfinite(di.min(-1))
                self.ret_slot[:, i] = np.where(ok, np.argmin(di, -1), self.ret_slot[:, i])
        goal = np.where(returning & (self.ret_slot >= 0), g.slot_cell[self.ret_slot], goal)
        # idle free robots in an aisle or on a station park under a stored shelf
        idle = (fetch < 0) & ~creq & ~returning
        exposed = idle & ~occupied[bi, cell]
        if exposed.any():
            taken = np.zeros((b, g.n + 1), bool)
            taken[bi, cell] = True
            park = (occupied & ~req_cell & ~taken)[:, g.slot_cell]  # (B, slots)
            dpark = g.manhattan(cell[..., None], g.slot_cell[None, None, :])
            dpark = np.where(park[:, None, :], dpark, INF)
            has = np.isfinite(dpark.min(-1))
            goal = np.where(exposed & has, g.slot_cell[np.argmin(dpark, -1)], goal)
        return goal

    def _choose(self, field, edge, res):
        """(B, N) next cell from ``ref``: the best move by cost-to-go, avoiding cells
        reserved (``res`` <= horizon) by robots with priority; staying put when every
        move is worse than waiting one step (or at the goal)."""
        g = self.grid
        b, n = self.ref.shape
        bi, ni = np.arange(b)[:, None], np.arange(n)[None, :]
        nbr = g.nb[self.ref]
        reserved = np.take_along_axis(res, nbr, -1) <= self.horizon
        score = edge[bi, ni, self.ref] + np.take_along_axis(field, nbr, -1) + 20.0 * reserved
        here = field[bi, ni, self.ref]
        k = np.argmin(score, -1)
        best = np.take_along_axis(nbr, k[..., None], -1)[..., 0]
        stay = (here == 0) | ~(score.min(-1) < here + self.wait_cost)
        return np.where(stay, self.ref, best)

    def _path(self, wp, field, edge):
        """(B, N, horizon) the next cells of every robot: ``wp`` then down the field
        (``n`` = none, for a robot that stays or is at its goal)."""
        g = self.grid
        b, n = wp.shape
        bi, ni = np.arange(b)[:, None], np.arange(n)[None, :]
        cells = [np.where(wp != self.ref, wp, g.n)]
        cur = cells[0]
        for _ in range(self.horizon - 1):
            c = np.minimum(cur, g.n - 1)
            nbr = g.nb[c]
            score = edge[bi, ni, c] + np.take_along_axis(field, nbr, -1)
            nxt = np.take_along_axis(nbr, np.argmin(score, -1)[..., None], -1)[..., 0]
            ok = (cur < g.n) & (field[bi, ni, c] > 0) & np.isfinite(score.min(-1))
            cur = np.where(ok, nxt, g.n)
            cells.append(cur)
        return np.stack(cells, -1)

    def _reservations(self, path, higher):
        """(B, N, n + 1): for robot i and cell c, the first step (1-based) at which a
        robot outranking i is due at c within its path; horizon + 1 if none."""
        g = self.grid
        horizon = path.shape[-1]
        t = np.arange(1, horizon + 1)
        hot = path[..., None] == np.arange(g.n + 1)  # (B, N, H, n + 1)
        when = np.where(hot, t[:, None], horizon + 1).min(2)  # (B, N, n + 1)
        when[..., g.n] = horizon + 1
        res = np.where(higher[..., None], when[:, None, :, :], horizon + 1).min(2)
        return res

    def _lookahead(self, field, edge):
        """Up to ``lookahead`` cells beyond ``ref`` along the straight run through ``wp``."""
        g = self.grid
        b, n = self.ref.shape
        bi, ni = np.arange(b)[:, None], np.arange(n)[None, :]
        wp = np.minimum(self.wp, g.n - 1)
        step = (g.col[wp] - g.col[self.ref], g.row[wp] - g.row[self.ref])
        target = self.wp.copy()
        cur = self.wp.copy()
        going = self.wp != self.ref
        for _ in range(self.lookahead - 1):
            nbr = g.nb[cur]
            score = edge[bi, ni, cur] + np.take_along_axis(field, nbr, -1)
            nxt = np.take_along_axis(nbr, np.argmin(score, -1)[..., None], -1)[..., 0]
            ok = going & (field[bi, ni, cur] > 0) & np.isfinite(score.min(-1)) & (nxt < g.n)
            nx = np.minimum(nxt, g.n - 1)
            ok &= (g.col[nx] - g.col[cur] == step[0]) & (g.row[nx] - g.row[cur] == step[1])
            cur = np.where(ok, nxt, cur)
            target = np.where(ok, nxt, target)
            going = ok
        return target

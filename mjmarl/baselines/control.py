"""Low-level control shared by the scripted baselines: go-to-goal and collision avoidance.

Everything here works on batched NumPy arrays with leading axes ``(B, N)`` (envs,
agents): no Python loop over envs or agents.

Ground robots (differential drive)
----------------------------------
:class:`GroundController` turns goal points into unicycle commands ``(v, w)``:

- **Go-to-goal** (pose/heading control): the heading error ``alpha`` to the desired
  direction gives ``w = k_heading * alpha`` (clipped to ``max_yaw_rate``); the speed
  is ``v = v_pref * cos(alpha)`` with the braking profile ``v_pref = min(max_speed,
  sqrt(2 decel dist), k_approach dist)`` (constant deceleration into the goal, then
  a linear approach); the robot turns in place (``v = 0``) while ``|alpha| >
  turn_in_place`` and stops within ``tol`` of the goal.  Commands never exceed the
  config's limits (``max_speed``, ``max_yaw_rate``).  With ``reverse=True`` a goal
  more than 90 degrees off the heading is reached driving backwards (``alpha`` is
  then the error of the robot's rear), which saves the turn.
- **Collision avoidance** between robots: *potential fields with a right-hand rule,
  plus braking*.  A robot closer than ``influence`` (centre to centre) pushes back
  (quadratically as the gap closes); when it is ahead, a tangential term (growing
  linearly, so it acts first) pushes the robot to its right, so two robots meeting
  head-on (or a crowd crossing) turn the same way and pass each other like a
  roundabout instead of deadlocking in the symmetric minimum of a plain potential
  field.  Static obstacles (e.g. picking items) repel the same way within
  ``obstacle_influence`` of contact.  The field fades within ``near_goal`` of the
  goal and is off for a robot at its goal (others go around it).  On top,
  **braking** caps the forward speed by the gap to the nearest robot inside a +-60
  degree cone along the direction of travel (zero at ``brake_gap[0]``, full speed at
  ``brake_gap[1]``): this is what keeps robots from touching; the field makes them
  turn away before they stall.  Walls (``bounds``) brake a robot heading into them
  as well: a robot pushing into a wall cannot turn (contact friction holds it).
  ``repulsion=0`` disables the field and keeps the braking (delivery robots in
  one-cell aisles must stay on their lane).

:func:`ground_actions` maps ``(v, w)`` plus the task flag (pick / load) to the
action of every ``action_mode``: ``"unicycle"`` as is; ``"wheels"`` through the
inverse of :func:`mjmarl.scene.robots.motion_to_twist` (both wheel speeds scaled down
together when one exceeds ``max_wheel_speed``, which keeps the path's curvature);
``"discrete"`` by choosing from :data:`mjmarl.tasks.base.GROUND_DISCRETE`: ``task``
when the flag is set (it stands still), a rotation while the heading error exceeds
``discrete_turn``, ``forward`` / ``backward`` while there is speed to make, else
``noop``.

Drones (holonomic)
------------------
:func:`drone_velocity` gives ``(vx, vy)`` towards goals with the same kind of
repulsion between drones, then a **hazard safety filter** (a discrete-time control
barrier function): for every hazard the caller marks as known, with ``h = |p - c| -
safe_radius``, the velocity must satisfy ``n . v >= -gamma * h / dt`` (``n`` the
outward unit normal), i.e. a drone may approach a safety circle only ever more
slowly and never cross it.  Violating velocities are projected onto the constraint
(keeping the tangential part, plus a small tangential push so that a drone heading
straight at a hazard slides around it), a few Gauss-Seidel sweeps over the hazards;
if a constraint is still violated the drone gets the outward normal of the worst
hazard (when inside a safety circle) or stops (stopping satisfies every constraint
outside them).  :func:`drone_actions` maps velocities to the action mode:
``"velocity"`` as is; ``"discrete"`` picks the compass move (or no-op) best aligned
with the filtered velocity among those whose position ``lookahead`` ahead stays
outside every known safety circle.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from mjmarl.scene.robots import ROBOT_RADIUS

__all__ = [
    "GroundController",
    "drone_actions",
    "drone_velocity",
    "ground_actions",
    "ground_pose",
    "wrap_angle",
]


def wrap_angle(a):
    """Angles wrapped to (-pi, pi]."""
    return np.arctan2(np.sin(a), np.cos(a))


def ground_pose(task, qpos) -> tuple[np.ndarray, np.ndarray]:
    """(B, N, 2) positions and (B, N) headings of a ground task's robots.

    ``qpos`` is the batched ``(B, nq)`` array of :meth:`mjmarl.engine.BatchEnv.qpos`;
    works for the planar robot (x, y, yaw joints) and the wheeled one (free joint).
    """
    q = np.asarray(qpos, np.float64)[:, task.robots.qpos]
    if q.shape[-1] == 3:
        return q[..., :2], q[..., 2]
    w, x, y, z = q[..., 3], q[..., 4], q[..., 5], q[..., 6]
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return q[..., :2], yaw


def approach_speed(dist, max_speed: float, decel: float, k_approach: float):
    """Speed at ``dist`` from a goal: ``min(max_speed, sqrt(2 decel dist), k_approach dist)``."""
    dist = np.maximum(dist, 0.0)
    return np.minimum(np.minimum(max_speed, np.sqrt(2 * decel * dist)), k_approach * dist)


@dataclasses.dataclass(frozen=True)
class GroundController:
    """Go-to-goal unicycle controller with local avoidance (see the module docs).

    ``max_speed`` / ``max_yaw_rate`` are the command limits (take them from the task
    config); the other fields are gains and distances in metres / radians.
    """

    max_speed: float
    max_yaw_rate: float
    k_heading: float = 4.0
    decel: float = 4.0
    k_approach: float = 6.0
    tol: float = 0.04
    turn_in_place: float = 0.7
    radius: float = ROBOT_RADIUS
    influence: float = 0.6
    repulsion: float = 1.5
    tangential: float = 1.0
    brake_gap: tuple[float, float] = (0.04, 0.3)
    brake_cone: float = 0.5  # cos of the half-angle of the braking cone (60 degrees)
    obstacle_influence: float = 0.12  # gap (m) beyond contact at which obstacles repel
    near_goal: float = 0.3  # the field fades linearly within this distance of the goal
    reverse: bool = False  # drive backwards to goals behind the robot
    wall_cone: float = 0.05  # walls brake a robot heading into them by more than this (cos)

    @classmethod
    def for_config(cls, cfg, **kw) -> GroundController:
        """A controller using ``cfg.max_speed`` / ``cfg.max_yaw_rate``."""
        return cls(float(cfg.max_speed), float(cfg.max_yaw_rate), **kw)

    def __call__(
        self,
        xy,
        yaw,
        goal,
        *,
        active=None,
        speed=None,
        obstacles=None,
        obstacle_radius=0.0,
        obstacle_mask=None,
        bounds=None,
        tol=None,
    ):
        """Commands ``(v, w, alpha)``, each (B, N), driving robots at ``xy`` to ``goal``.

        Args:
            xy, yaw: (B, N, 2) positions and (B, N) headings.
            goal: (B, N, 2) goal points.
            active: (B, N) bool, robots that move and take part in avoidance (default
                all); inactive ones get zero commands and are ignored by the others.
            speed: optional (B, N) speed caps (m/s), e.g. 0 for robots that must wait.
            obstacles: optional (B, M, 2) static obstacle centres with radius
                ``obstacle_radius``; ``obstacle_mask`` (B, M) or (B, N, M) selects them.
            bounds: optional (half_width, half_depth) of the walled arena: goals are
                clipped inside it and a wall ahead brakes like a robot (a robot pushing
                into a wall cannot turn).
            tol: per-call override of the goal tolerance (scalar or (B, N) array).

        ``alpha`` is the remaining heading error (used by the discrete mapping).
        """
        xy = np.asarray(xy, np.float64)
        yaw = np.asarray(yaw, np.float64)
        goal = np.asarray(goal, np.float64)
        b, n = yaw.shape
        active = np.ones((b, n), bool) if active is None else np.asarray(active, bool)
        tol = self.tol if tol is None else tol
        if bounds is not None:
            hw, hd = bounds
            m = self.radius + 0.01
            goal = np.stack(
                [np.clip(goal[..., 0], -hw + m, hw - m), np.clip(goal[..., 1], -hd + m, hd - m)], -1
            )
        to_goal = goal - xy
        dist = np.linalg.norm(to_goal, axis=-1)
        arrived = dist <= tol
        unit = to_goal / np.maximum(dist, 1e-9)[..., None]
        v_pref = approach_speed(dist, self.max_speed, self.decel, self.k_approach)
        v_pref = np.where(arrived, 0.0, v_pref)
        if speed is not None:
            v_pref = np.minimum(v_pref, speed)
        desired = unit * v_pref[..., None]
        heading = np.stack([np.cos(yaw), np.sin(yaw)], -1)

        # pairwise robot geometry: d[b, i, j] = xy_j - xy_i
        d = xy[:, None, :, :] - xy[:, :, None, :]
        r = np.linalg.norm(d, axis=-1)
        other = active[:, None, :] & active[:, :, None] & ~np.eye(n, dtype=bool)[None]
        push = np.zeros_like(desired)
        if self.repulsion > 0:
            contact = 2 * self.radius
            push += self._field(d, r, other, heading, desired, contact, self.influence)
            if obstacles is not None:
                obs = np.asarray(obstacles, np.float64)
                do = obs[:, None, :, :] - xy[:, :, None, :]  # (B, N, M, 2)
                ro = np.linalg.norm(do, axis=-1)
                om = np.ones(ro.shape, bool)
                if obstacle_mask is not None:
                    mk = np.asarray(obstacle_mask, bool)
                    om = om & (mk[:, None, :] if mk.ndim == 2 else mk)
                contact = self.radius + obstacle_radius
                push += self._field(
                    do, ro, om, heading, desired, contact, contact + self.obstacle_influence
                )
            # near its goal a robot cares less about the field (so that robots can stand
            # side by side at close goals, the braking still keeps them apart), and a
            # robot at its goal holds it: the others go around
            fade = np.clip(dist / self.near_goal, 0.0, 1.0)
            push = np.where(arrived[..., None], 0.0, push * fade[..., None])
        command = desired + push * self.max_speed
        mag = np.linalg.norm(command, axis=-1)
        v_cmd = np.minimum(mag, self.max_speed)
        want = np.arctan2(command[..., 1], command[..., 0])
        alpha = wrap_angle(want - yaw)
        alpha = np.where(mag > 1e-6, alpha, 0.0)
        # reversing: a goal behind the robot is reached driving backwards
        back = (np.abs(alpha) > np.pi / 2) & self.reverse
        alpha = np.where(back, wrap_angle(alpha + np.pi), alpha)
        sign = np.where(back, -1.0, 1.0)
        w = np.clip(self.k_heading * alpha, -self.max_yaw_rate, self.max_yaw_rate)
        v = v_cmd * np.maximum(np.cos(alpha), 0.0)
        v = np.where(np.abs(alpha) > self.turn_in_place, 0.0, v)

        # braking: the gap to the nearest robot in the cone ahead (of the direction of
        # travel) caps the speed
        travel = heading * sign[..., None]
        ahead = np.sum(d * travel[:, :, None, :], -1) > self.brake_cone * r
        gap = np.where(other & ahead, r - 2 * self.radius, np.inf).min(-1)
        g0, g1 = self.brake_gap
        v = np.minimum(v, self.max_speed * np.clip((gap - g0) / (g1 - g0), 0.0, 1.0))
        if bounds is not None:
            # a robot pushing into a wall cannot turn (friction): brake for walls ahead
            hw, hd = bounds
            normals = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
            gaps = (
                np.stack([hw - xy[..., 0], hw + xy[..., 0], hd - xy[..., 1], hd + xy[..., 1]], -1)
                - self.radius
            )
            facing = np.einsum("bnk,wk->bnw", travel, normals) > self.wall_cone
            wall_gap = np.where(facing, gaps, np.inf).min(-1)
            v = np.minimum(v, self.max_speed * np.clip((wall_gap - 0.01) / 0.1, 0.0, 1.0))
        v = v * sign
        v = np.where(active, v, 0.0)
        w = np.where(active & (mag > 1e-6), w, 0.0)
        return v, w, np.where(active, alpha, 0.0)

    def _field(self, d, r, mask, heading, desired, contact, infl):
        """Repulsion (+ right-hand tangential term) from entities at offsets ``d``."""
        near = mask & (r < infl)
        ramp = np.clip((infl - r) / np.maximum(infl - contact, 1e-9), 0.0, 1.0) * near
        away = -d / np.maximum(r, 1e-9)[..., None]
        # rotate the push to the robot's right (counter-clockwise rotation of "away")
        # for entities ahead of where the robot wants to go (or is heading when idle);
        # the sidestep grows linearly, earlier than the quadratic push back
        ref = np.where(np.linalg.norm(desired, axis=-1, keepdims=True) > 1e-6, desired, heading)
        front = np.sum(d * ref[:, :, None, :], -1) > 0
        tang = np.stack([-away[..., 1], away[..., 0]], -1) * (front * ramp)[..., None]
        f = self.repulsion * away * (ramp**2)[..., None] + self.tangential * tang
        return f.sum(-2)


def ground_actions(cfg, v, w, flag, alpha=None, *, discrete_turn: float = 0.2) -> np.ndarray:
    """Actions of ``cfg.action_mode`` from unicycle commands and a task flag.

    ``v``, ``w``, ``flag`` (pick / load) and ``alpha`` (heading error, for the
    discrete mode) are (B, N).  Returns float32 (B, N, 3) for ``unicycle`` /
    ``wheels`` (task channel +1 / -1) or int32 (B, N) indices of
    :data:`mjmarl.tasks.base.GROUND_DISCRETE` for ``discrete``.
    """
    v = np.clip(np.asarray(v, np.float64), -cfg.max_speed, cfg.max_speed)
    w = np.clip(np.asarray(w, np.float64), -cfg.max_yaw_rate, cfg.max_yaw_rate)
    flag = np.asarray(flag, bool)
    mode = cfg.action_mode
    if mode == "discrete":
        alpha = np.zeros_like(v) if alpha is None else np.asarray(alpha)
        # 0 noop, 1 forward, 2 backward, 3 rotate left, 4 rotate right, 5 task
        a = np.zeros(v.shape, np.int32)
        a = np.where(v > 0.05 * cfg.max_speed, 1, a)
        a = np.where(v < -0.05 * cfg.max_speed, 2, a)
        turn = (np.abs(alpha) > discrete_turn) & (np.abs(w) > 1e-6)
        a = np.where(turn, np.where(alpha > 0, 3, 4), a)
        return np.where(flag, 5, a).astype(np.int32)
    if mode == "unicycle":
        m0, m1 = v, w
    elif mode == "wheels":
        r, half = cfg.wheel_radius, cfg.track_width / 2
        wl, wr = (v - w * half) / r, (v + w * half) / r
        lim = cfg.max_speed / cfg.wheel_radius
        scale = np.minimum(1.0, lim / np.maximum(np.maximum(np.abs(wl), np.abs(wr)), 1e-9))
        m0, m1 = wl * scale, wr * scale
    else:
        raise ValueError(f"unknown ground action_mode {mode!r}")
    return np.stack([m0, m1, np.where(flag, 1.0, -1.0)], -1).astype(np.float32)


def drone_velocity(
    xy,
    goal,
    max_speed: float,
    *,
    active=None,
    speed=None,
    decel: float = 4.0,
    k_approach: float = 6.0,
    tol: float = 0.03,
    radius: float = 0.12,
    influence: float = 0.45,
    repulsion: float = 1.0,
    hazards=None,
    hazard_known=None,
    safe_radius: float = 0.45,
    gamma: float = 0.25,
    dt: float = 0.05,
    sweeps: int = 3,
) -> np.ndarray:
    """(B, N, 2) velocity commands of holonomic drones (see the module docs).

    Args:
        xy, goal: (B, N, 2) drone positions and goals.
        active: (B, N) live drones (others get 0 and are ignored).
        speed: optional (B, N) speed caps.
        hazards: (B, H, 2) hazard centres; ``hazard_known`` (B, H) or (B, N, H) says
            which ones the filter respects (only known hazards are avoided).
        safe_radius: the drones keep their centres this far from known hazards.
        gamma, dt: barrier rate and control step (s).
    """
    xy = np.asarray(xy, np.float64)
    goal = np.asarray(goal, np.float64)
    b, n = xy.shape[:2]
    active = np.ones((b, n), bool) if active is None else np.asarray(active, bool)
    to_goal = goal - xy
    dist = np.linalg.norm(to_goal, axis=-1)
    unit = to_goal / np.maximum(dist, 1e-9)[..., None]
    v_pref = approach_speed(dist, max_speed, decel, k_approach)
    v_pref = np.where(dist <= tol, 0.0, v_pref)
    if speed is not None:
        v_pref = np.minimum(v_pref, speed)
    v = unit * v_pref[..., None]
    # repulsion between live drones, with the same right-hand rule as the robots
    d = xy[:, None, :, :] - xy[:, :, None, :]
    r = np.linalg.norm(d, axis=-1)
    other = active[:, None, :] & active[:, :, None] & ~np.eye(n, dtype=bool)[None]
    contact = 2 * radius
    near = other & (r < influence)
    s = np.clip((influence - r) / (influence - contact), 0.0, 1.0) ** 2
    away = -d / np.maximum(r, 1e-9)[..., None]
    front = np.sum(d * v[:, :, None, :], -1) > 0
    tang = np.stack([-away[..., 1], away[..., 0]], -1) * front[..., None]
    v = v + max_speed * repulsion * ((away + tang) * (s * near)[..., None]).sum(-2)
    mag = np.linalg.norm(v, axis=-1, keepdims=True)
    v = v * np.minimum(1.0, max_speed / np.maximum(mag, 1e-9))
    if hazards is not None and np.asarray(hazards).shape[1] > 0:
        v = hazard_filter(xy, v, hazards, hazard_known, max_speed, safe_radius, gamma, dt, sweeps)
    return np.where(active[..., None], v, 0.0)


def _hazard_geometry(xy, hazards, known, safe_radius):
    hz = np.asarray(hazards, np.float64)
    off = xy[:, :, None, :] - hz[:, None, :, :]  # (B, N, H, 2) hazard -> drone
    dist = np.linalg.norm(off, axis=-1)
    normal = off / np.maximum(dist, 1e-9)[..., None]
    if known is None:
        known = np.ones(dist.shape, bool)
    known = np.asarray(known, bool)
    if known.ndim == 2:
        known = np.broadcast_to(known[:, None, :], dist.shape)
    return normal, dist - safe_radius, known


def hazard_filter(xy, v, hazards, known, max_speed, safe_radius, gamma=0.25, dt=0.05, sweeps=3):
    """``v`` (B, N, 2) projected onto the barrier constraints of the known hazards."""
    xy = np.asarray(xy, np.float64)
    normal, h, known = _hazard_geometry(xy, hazards, known, safe_radius)
    bound = -gamma * h / dt  # (B, N, H): n . v >= bound
    # only hazards that could matter within a step or two
    relevant = known & (h < 2 * max_speed * dt + 0.2)
    v = np.array(v, np.float64)
    nh = normal.shape[2]
    for _ in range(sweeps):
        for k in range(nh):
            nk = normal[:, :, k]
            vr = np.sum(v * nk, -1)
            short = relevant[:, :, k] & (vr < bound[:, :, k])
            # slide: keep the tangential part, add a small push along the tangent
            tangent = np.stack([-nk[..., 1], nk[..., 0]], -1)
            side = np.sign(np.sum(v * tangent, -1))
            side = np.where(side == 0, 1.0, side)
            fix = (bound[:, :, k] - vr)[..., None] * nk + 0.1 * max_speed * (
                side[..., None] * tangent
            ) * (vr < 0)[..., None]
            v = np.where(short[..., None], v + fix, v)
    mag = np.linalg.norm(v, axis=-1, keepdims=True)
    v = v * np.minimum(1.0, max_speed / np.maximum(mag, 1e-9))
    vr = np.sum(v[:, :, None, :] * normal, -1)
    bad = relevant & (vr < bound - 1e-9)
    if bad.any():
        inside = relevant & (h < 0)
        worst = np.argmin(np.where(relevant, h, np.inf), axis=-1)
        out = np.take_along_axis(normal, worst[..., None, None], 2)[:, :, 0]
        escape = (
            out * np.minimum(max_speed, -gamma * np.minimum(h.min(-1), 0) / dt + 0.1)[..., None]
        )
        any_bad = bad.any(-1)
        v = np.where((any_bad & inside.any(-1))[..., None], escape, v)
        v = np.where((any_bad & ~inside.any(-1))[..., None], 0.0, v)
    return v


#: velocity direction of the coverage task's Discrete(5) actions
DRONE_COMPASS = np.array([[0, 0], [0, 1], [0, -1], [1, 0], [-1, 0]], np.float64)


def drone_actions(
    cfg,
    v,
    xy=None,
    hazards=None,
    hazard_known=None,
    *,
    safe_radius: float = 0.45,
    lookahead: float = 0.15,
) -> np.ndarray:
    """Actions of the coverage ``action_mode`` from (B, N, 2) velocities.

    ``"velocity"``: float32 (B, N, 2) clipped to ``max_speed``.  ``"discrete"``: int32
    (B, N): the compass move best aligned with ``v`` (no-op when ``v`` is small) among
    the moves whose position ``lookahead`` metres ahead stays outside the
    ``safe_radius`` of every known hazard (or moves away from a hazard it is inside).
    """
    v = np.asarray(v, np.float64)
    if cfg.action_mode != "discrete":
        return np.clip(v, -cfg.max_speed, cfg.max_speed).astype(np.float32)
    score = np.einsum("bnk,mk->bnm", v, DRONE_COMPASS)  # (B, N, 5)
    score[..., 0] = 0.3 * cfg.max_speed  # no-op unless a move makes real progress
    if xy is not None and hazards is not None and np.asarray(hazards).shape[1] > 0:
        xy = np.asarray(xy, np.float64)
        normal, h, known = _hazard_geometry(xy, hazards, hazard_known, safe_radius)
        nxt = xy[:, :, None, :] + lookahead * DRONE_COMPASS[None, None, :, :]  # (B, N, 5, 2)
        hz = np.asarray(hazards, np.float64)
        dn = np.linalg.norm(nxt[:, :, :, None, :] - hz[:, None, None, :, :], axis=-1)  # B,N,5,H
        hn = dn - safe_radius
        ok = (hn >= 0) | (hn > h[:, :, None, :])  # outside, or leaving the circle
        ok = np.all(ok | ~known[:, :, None, :], axis=-1)
        ok[..., 0] = True
        score = np.where(ok, score, -np.inf)
    return np.argmax(score, axis=-1).astype(np.int32)

"""Picking: level-based foraging in continuous space, with real robot physics.

``n_agents`` differential-drive robots and ``n_items`` items share a walled
arena.  Every robot and item has a level.  An item is **collected** when the
robots that *pick* this step within ``pick_radius`` of it have summed level
>= the item's level (each picking robot contributes to its nearest uncollected
item within reach).  Collected items leave the arena (their mocap bodies are
parked below the floor).

**Actions** (per agent, ``Box(3)``, float32): ``[motion0, motion1, pick]``.
Motion is (v [m/s], w [rad/s]) in ``unicycle`` mode or (left, right) wheel
speeds [rad/s] in ``wheels`` mode (see :mod:`mjmarl.scene.robots`); ``pick > 0``
means "try to pick".  Values outside the box are clipped.

**Observations** (per agent, float32, layout in order):

==========================  =====  ===========================================
slice                       size   content
==========================  =====  ===========================================
own                         7      x, y (m), cos yaw, sin yaw, forward speed
                                   (m/s, clipped to +-2 max_speed), yaw rate
                                   (rad/s, clipped to +-2 max_yaw_rate), level
items (``obs_items`` slots) 4 each relative x, y in the robot frame (m), level,
                                   mask (1 = an uncollected item within
                                   ``sight``; nearest first; 0s otherwise)
teammates (``obs_agents``)  6 each relative x, y in the robot frame, cos/sin of
                                   relative heading, level, mask (within sight)
agent id (``agent_id_obs``) N      one-hot
lidar (``lidar_rays`` R)    R      ranges / ``lidar_range`` (1 = nothing within
                                   range), ray 0 first (see
                                   :mod:`mjmarl.sensors.lidar` for the angles)
lidar classes               R      with ``lidar_classes``: what each ray hit,
                                   0 nothing, 1 wall, 2 robot, 3 item
==========================  =====  ===========================================

With ``obs="sensors"`` the item and teammate slots are left out (own state,
agent id and lidar only); with ``obs="state+sensors"`` every slice is there.
The lidar rays lie at ``lidar_height`` (default 0.15 m, the chassis centre) and
see the walls, the other robots' chassis and the uncollected items (an item
collected in a step is still seen in that step's reading: the lidar reads the
physics pose of the step, see :mod:`mjmarl.sensors.lidar`).

**Global state** (``global_state``): per robot x, y, cos, sin, vx, vy, yaw
rate, level (8 N values), then per item x, y, level, present (4 M values).

**Rewards** (LBF): a robot that helps collect item j gets
``level_j * level_i / (sum of collecting levels * total item level of the
episode)``, so the team's return over an episode is at most 1.0 (reached by
collecting everything).  ``reward="shared"`` gives every robot the team's sum
of these.  ``step_penalty`` is subtracted from every robot every step.  The
terms are in ``info["reward_terms"]`` (``collect``, ``step_penalty``) and sum
to the reward.

**Episode end**: terminated (every agent) when all items are collected;
truncated after ``max_steps`` control steps.

**Levels**: robot levels are uniform in ``[1, max_agent_level]``; item levels
uniform in ``[1, min(max_item_level, team level sum)]`` so every item is
collectable by the team.  With ``force_coop`` every item's level exceeds the
highest robot level, so no robot can pick an item alone.

With ``camera`` on (``SensorConfig``), observations are dicts: the observation vector above as
``"state"`` and each agent's camera images (:mod:`mjmarl.sensors.camera`;
segmentation classes: the lidar's, then no others).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjmarl.config import field
from mjmarl.scene.arena import PARK_Z, WALL_GEOMS, attach, load_part
from mjmarl.scene.robots import GROUND_CAMERA, ITEM_BIT, make_robot
from mjmarl.tasks.base import (
    ArenaConfig,
    GroundConfig,
    Phys,
    Progress,
    SpawnGrid,
    Task,
    Update,
    add_cameras,
    ground_action_bounds,
    ground_discrete_table,
    make_camera,
    make_lidar,
    mocap_ids,
    nearest,
    relative,
    scene_spec,
    sq_dist,
    zero_ctrl,
)
from mjmarl.tasks.visual import Visual, disc, level_rgba
from mjmarl.util.arrays import any_along, sum_along

ITEM_Z = 0.0


@dataclasses.dataclass(frozen=True)
class PickingConfig(GroundConfig, ArenaConfig):
    """Configuration of the picking task (all fields validated)."""

    n_items: int = field(4, "Number of items.", ge=1, le=64)
    max_agent_level: int = field(2, "Robot levels are drawn from 1..max_agent_level.", ge=1)
    max_item_level: int = field(
        3, "Item levels are drawn from 1..min(max_item_level, team level sum).", ge=1
    )
    force_coop: bool = field(False, "Every item needs at least two robots.")
    sight: float = field(2.0, "Radius (m) within which items and teammates are observed.", gt=0.0)
    pick_radius: float = field(
        0.45, "A robot within this distance (m, centre to centre) of an item can pick it.", gt=0.25
    )
    reward: str = field("individual", "Reward sharing.", choices=("individual", "shared"))
    step_penalty: float = field(0.0, "Subtracted from every robot's reward each step.", ge=0.0)
    obs_items: int = field(4, "Item slots in each observation (nearest first).", ge=0)
    obs_agents: int = field(3, "Teammate slots in each observation (nearest first).", ge=0)

    def validate(self) -> None:
        self.validate_sensors()
        if self.force_coop and self.n_agents < 2:
            raise ValueError("PickingConfig.force_coop needs n_agents >= 2 (an item needs a team)")
        if self.force_coop and self.max_item_level <= self.max_agent_level:
            raise ValueError(
                "PickingConfig.force_coop needs max_item_level > max_agent_level "
                f"(got {self.max_item_level} <= {self.max_agent_level})"
            )
        grid = SpawnGrid.make(self.arena_size, self.spawn_clearance)
        need = self.n_agents + self.n_items
        if need > grid.size:
            raise ValueError(
                f"PickingConfig: {self.n_agents} agents + {self.n_items} items need {need} "
                f"spawn cells but arena_size={self.arena_size} with spawn_clearance="
                f"{self.spawn_clearance} fits only {grid.size}; enlarge the arena or "
                "lower the counts"
            )


class PickingState(NamedTuple):
    """Task arrays of one picking env."""

    item_xy: jax.Array  # (M, 2) float32 spawn positions
    item_level: jax.Array  # (M,) int32
    present: jax.Array  # (M,) bool, not yet collected
    agent_level: jax.Array  # (N,) int32
    total_level: jax.Array  # () float32, sum of item levels this episode


class Picking(Task):
    """Level-based foraging with differential-drive robots (see module docs)."""

    name = "picking"
    Config = PickingConfig
    description = "level-based foraging: robots with levels collect items together"
    event_text = {
        "collected": (("item",), "item {0} collected"),
        "collectors": (("agent", "item"), "{agent} picked item {1}"),
    }
    scripted_policy = "mjmarl.baselines.picking:PickingPolicy"

    def __init__(self, cfg: PickingConfig):
        self.cfg = cfg
        n, m = cfg.n_agents, cfg.n_items
        self.n_agents = n
        self.k_items = min(cfg.obs_items, m) if cfg.state_slots else 0
        self.k_agents = min(cfg.obs_agents, n - 1) if cfg.state_slots else 0
        self.grid = SpawnGrid.make(cfg.arena_size, cfg.spawn_clearance)
        self.model = self._build()
        self.robots = self.robot_kind.resolve(
            self.model, [f"robot{i}/" for i in range(n)], cfg.limits
        )
        self.item_mocap = mocap_ids(self.model, [f"item{j}/item" for j in range(m)])
        self.item_geom = self.geom_ids([f"item{j}/ball" for j in range(m)])
        seen = [
            ("wall", self.geom_ids(WALL_GEOMS)),
            ("robot", self.geom_ids([f"robot{i}/chassis" for i in range(n)])),
            ("item", self.item_geom),
        ]
        self.lidar = make_lidar(cfg, self.model, self.robots.body, seen, height=cfg.lidar_height)
        self.camera = make_camera(cfg, self.model, n, seen)
        self.nmocap = int(self.model.nmocap)
        self.qpos0 = np.asarray(self.model.qpos0, np.float32)
        self.act_dim = 3
        self.action_low, self.action_high = ground_action_bounds(cfg, 1)
        self.discrete_table = ground_discrete_table(cfg)
        self._bounds()

    def progress(self) -> Progress:
        """Complete when every item is collected (the episode then terminates)."""
        m = self.cfg.n_items
        return Progress("collected", m, {"collected_fraction": ("collected", m)})

    def max_return(self) -> float:
        """1.0 (LBF normalisation: every item collected); ``n_agents`` with
        ``reward="shared"``; step penalties ignored."""
        return float(self.cfg.n_agents) if self.cfg.reward == "shared" else 1.0

    # ------------------------------------------------------------ scene
    def _build(self) -> mujoco.MjModel:
        cfg = self.cfg
        spec = scene_spec(cfg, cfg.arena_size)
        for i in range(cfg.n_agents):
            robot_spec, self.robot_kind = make_robot(cfg, i)
            attach(spec, robot_spec, f"robot{i}/")
        add_cameras(spec, cfg, [f"robot{i}/base" for i in range(cfg.n_agents)], GROUND_CAMERA)
        attach_items(spec, cfg.n_items)
        return spec.compile()

    def _bounds(self) -> None:
        cfg = self.cfg
        hw, hd = cfg.arena_size[0] / 2, cfg.arena_size[1] / 2
        vmax, wmax = 2 * cfg.max_speed, 2 * cfg.max_yaw_rate
        lmax = float(cfg.max_agent_level)
        imax = float(cfg.max_item_level)
        s = cfg.sight
        own_lo = [-hw, -hd, -1, -1, -vmax, -wmax, 0]
        own_hi = [hw, hd, 1, 1, vmax, wmax, lmax]
        lo = own_lo + [-s, -s, 0, 0] * self.k_items + [-s, -s, -1, -1, 0, 0] * self.k_agents
        hi = own_hi + [s, s, imax, 1] * self.k_items + [s, s, 1, 1, lmax, 1] * self.k_agents
        if cfg.agent_id_obs:
            lo += [0] * self.n_agents
            hi += [1] * self.n_agents
        if self.lidar is not None:
            lo += list(self.lidar.low)
            hi += list(self.lidar.high)
        self.obs_low, self.obs_high = np.array(lo, np.float32), np.array(hi, np.float32)
        n, m = cfg.n_agents, cfg.n_items
        rob_lo = [-hw, -hd, -1, -1, -vmax, -vmax, -wmax, 0] * n
        rob_hi = [hw, hd, 1, 1, vmax, vmax, wmax, lmax] * n
        item_lo = [-hw, -hd, 0, 0] * m
        item_hi = [hw, hd, imax, 1] * m
        self.state_low = np.array(rob_lo + item_lo, np.float32)
        self.state_high = np.array(rob_hi + item_hi, np.float32)

    # ------------------------------------------------------------ logic
    def init(self, key):
        cfg = self.cfg
        n, m = cfg.n_agents, cfg.n_items
        k_pos, k_yaw, k_al, k_il = jax.random.split(key, 4)
        xy = self.grid.sample(k_pos, n + m)
        yaw = jax.random.uniform(k_yaw, (n,), minval=-jnp.pi, maxval=jnp.pi)
        agent_level, item_level = lbf_levels(k_al, k_il, n, m, cfg)
        state = PickingState(
            item_xy=xy[n:],
            item_level=item_level,
            present=jnp.ones((m,), bool),
            agent_level=agent_level,
            total_level=jnp.sum(item_level).astype(jnp.float32),
        )
        qpos = self.robots.write_pose(jnp.asarray(self.qpos0), xy[:n], yaw)
        return state, qpos, self._mocap(state)

    def _mocap(self, state: PickingState):
        return item_mocap(self.nmocap, self.item_mocap, state.item_xy, state.present)

    def act(self, state, action):
        return self.robots.command(self.cfg, zero_ctrl(self.model, action), action[..., :2])

    def collect(self, state: PickingState, xy, pick):
        """Which items are collected and by whom, given positions and pick flags
        (:func:`lbf_collect`)."""
        return lbf_collect(state, xy, pick, self.cfg.pick_radius)

    def update(self, state: PickingState, action, phys: Phys) -> Update:
        cfg = self.cfg
        xy, _ = self.robots.pose(phys.qpos)
        pick = action[:, 2] > 0
        collected, collector, lsum = self.collect(state, xy, pick)
        r = lbf_rewards(state, collected, collector, lsum)
        if cfg.reward == "shared":
            r = jnp.full_like(r, jnp.sum(r))
        n = cfg.n_agents
        terms = {
            "collect": r.astype(jnp.float32),
            "step_penalty": jnp.full((n,), -cfg.step_penalty, jnp.float32),
        }
        state = state._replace(present=state.present & ~collected)
        done = ~jnp.any(state.present)
        events = {"collected": collected, "collectors": collector}
        return Update(state, terms, events, jnp.full((n,), done), self._mocap(state))

    def visual(self, state: PickingState, qpos) -> Visual:
        """Items coloured by level (yellow 1, orange 2, red 3, ...) on a floor ring whose
        radius grows with the level; a level-coloured disc on top of each robot."""
        rgba = self.model.geom_rgba.copy()
        rgba[self.item_geom] = level_rgba(state.item_level)
        xy, _ = self.robots.pose(np.asarray(qpos))
        return Visual(rgba, lbf_markers(state, np.asarray(xy)))

    def _slots(self, state: PickingState, xy, cos, sin, lvl):
        """The item and teammate slots of the observation (see the module docs)."""
        sight2 = self.cfg.sight**2
        n = self.cfg.n_agents
        return robot_slots(
            xy,
            cos,
            sin,
            lvl,
            state.item_xy,
            state.item_level,
            lambda d2: state.present[None, :] & (d2 <= sight2),
            lambda d2: (d2 <= sight2) & ~jnp.eye(n, dtype=bool),
            (self.k_items, self.k_agents),
            self.cfg.sight,
        )

    def observe(self, state: PickingState, phys: Phys):
        cfg = self.cfg
        n = cfg.n_agents
        xy, cos, sin, fwd, wz_c, vclip = self.robots.kinematics(cfg, phys)
        hw, hd = cfg.arena_size[0] / 2, cfg.arena_size[1] / 2
        pos = jnp.clip(xy, jnp.array([-hw, -hd]), jnp.array([hw, hd]))
        lvl = state.agent_level.astype(jnp.float32)
        own = jnp.stack([pos[:, 0], pos[:, 1], cos, sin, fwd, wz_c, lvl], -1)
        parts = [own]

        if cfg.state_slots:
            parts += self._slots(state, xy, cos, sin, lvl)
        if cfg.agent_id_obs:
            parts.append(jnp.eye(n, dtype=jnp.float32))
        if self.lidar is not None:
            parts.append(phys.lidar)
        obs = jnp.concatenate(parts, -1).astype(jnp.float32)

        robots = jnp.concatenate(
            [pos, cos[:, None], sin[:, None], vclip, wz_c[:, None], lvl[:, None]], -1
        )
        items = jnp.concatenate(
            [
                state.item_xy,
                state.item_level.astype(jnp.float32)[:, None],
                state.present[:, None].astype(jnp.float32),
            ],
            -1,
        )
        gs = jnp.concatenate([robots.reshape(-1), items.reshape(-1)]).astype(jnp.float32)
        return obs, gs


# ------------------------------------------------------------ LBF rules, shared
# with the tasks that collect items the same way (mjmarl.tasks.scout)


def lbf_levels(key_agent, key_item, n: int, m: int, cfg, min_agent_level: int = 1):
    """(n,) robot levels uniform in ``[min_agent_level, cfg.max_agent_level]`` and (m,)
    item levels uniform in ``[lo, min(cfg.max_item_level, team level sum)]``, ``lo``
    1 or, with ``cfg.force_coop``, one above the highest robot level (int32)."""
    agent_level = jax.random.randint(key_agent, (n,), min_agent_level, cfg.max_agent_level + 1)
    team = jnp.sum(agent_level)
    hi = jnp.minimum(cfg.max_item_level, team)
    lo = jnp.max(agent_level) + 1 if cfg.force_coop else 1
    u = jax.random.uniform(key_item, (m,))
    item_level = (lo + jnp.floor(u * (hi - lo + 1))).astype(jnp.int32)
    return agent_level.astype(jnp.int32), jnp.clip(item_level, lo, hi)


def lbf_collect(state, xy, pick, pick_radius: float):
    """Which items are collected and by whom (the LBF rule of the module docs).

    ``state`` has ``item_xy`` (M, 2), ``present`` (M,), ``item_level`` (M,) and
    ``agent_level`` (N,); ``xy`` (N, 2) and ``pick`` (N,) are the robots' positions
    and pick flags.  Returns (collected (M,) bool, collector (N, M) bool, level
    sums (M,)).
    """
    d2 = sq_dist(xy, state.item_xy)
    reach = state.present[None, :] & (d2 <= pick_radius**2)
    target = jnp.argmin(jnp.where(reach, d2, jnp.inf), axis=1)
    active = pick & any_along(reach, 1)
    m = state.item_xy.shape[0]
    contrib = jax.nn.one_hot(target, m, dtype=bool) & active[:, None]
    lsum = sum_along(contrib * state.agent_level[:, None], 0)
    collected = state.present & (lsum > 0) & (lsum >= state.item_level)
    return collected, contrib & collected[None, :], lsum


def lbf_rewards(state, collected, collector, lsum):
    """(N,) LBF collect rewards: a robot helping collect item j gets
    ``level_j * level_i / (lsum_j * total_level)`` (module docs)."""
    share = jnp.where(collected, state.item_level / jnp.maximum(lsum, 1), 0.0)
    share = share / state.total_level
    return sum_along(collector * share[None, :], 1) * state.agent_level


def item_mocap(nmocap: int, ids, item_xy, present):
    """(nmocap, 3) mocap positions with the items (mocap ``ids``) on the floor, or
    parked under the middle of the floor once collected (out of every camera's view)."""
    m = item_xy.shape[0]
    park = jnp.stack([jnp.zeros(m), jnp.zeros(m), jnp.full(m, PARK_Z)], -1)
    here = jnp.concatenate([item_xy, jnp.full((m, 1), ITEM_Z)], -1)
    pos = jnp.where(present[:, None], here, park)
    return jnp.zeros((nmocap, 3), jnp.float32).at[ids].set(pos.astype(jnp.float32))


def lbf_markers(state, robot_xy) -> tuple:
    """Level discs (numpy, one env): on top of each robot at ``robot_xy`` (N, 2), and
    on the floor under each present item, their radius growing with the level."""
    markers = [
        disc(f"robot{i}/level", robot_xy[i], 0.32, 0.05 + 0.02 * lv, level_rgba(lv))
        for i, lv in enumerate(state.agent_level)
    ]
    markers += [
        disc(f"item{j}/level", state.item_xy[j], 0.006, 0.12 + 0.04 * lv, level_rgba(lv), ok)
        for j, (lv, ok) in enumerate(zip(state.item_level, state.present, strict=True))
    ]
    return tuple(markers)


def attach_items(spec, m: int) -> None:
    """Attach ``m`` item mocap bodies (``item{j}/``), parked below the floor."""
    item = load_part("item")
    for j in range(m):
        attach(spec, item, f"item{j}/", (0.0, 0.0, PARK_Z))
    assert item.geom("ball").conaffinity == ITEM_BIT


def robot_slots(xy, cos, sin, lvl, item_xy, item_level, item_vis, mate_vis, k, reach):
    """The item and teammate slots of ground robots' observations (module docs).

    Items: relative x, y in the robot frame (clipped to +-``reach``), level, mask;
    teammates: relative x, y, cos/sin of relative heading, level, mask; nearest
    first.  ``item_vis`` / ``mate_vis`` map the (N, M) / (N, N) squared distances
    to which entities may fill a slot; ``k`` = (item slots, teammate slots).
    Returns the two (N, k * width) blocks."""
    n = xy.shape[0]
    rel, d2 = relative(xy, cos, sin, item_xy)
    rel = jnp.clip(rel, -reach, reach)
    ones = jnp.ones_like(d2)
    ilvl = item_level.astype(jnp.float32)
    feats = jnp.stack([rel[..., 0], rel[..., 1], ones * ilvl[None, :], ones], -1)
    items, _ = nearest(d2, item_vis(d2), feats, k[0])

    rel, d2 = relative(xy, cos, sin, xy)
    rel = jnp.clip(rel, -reach, reach)
    c_rel = cos[None, :] * cos[:, None] + sin[None, :] * sin[:, None]
    s_rel = sin[None, :] * cos[:, None] - cos[None, :] * sin[:, None]
    ones = jnp.ones_like(d2)
    feats = jnp.stack([rel[..., 0], rel[..., 1], c_rel, s_rel, ones * lvl[None, :], ones], -1)
    mates, _ = nearest(d2, mate_vis(d2), feats, k[1])
    return [items.reshape(n, -1), mates.reshape(n, -1)]

"""Scout-and-pick: drones find items from the air, ground robots pick them (LBF).

One walled arena holds ``n_agents`` differential-drive **robots**, ``n_drones``
holonomic **drones** flying at ``drone_altitude`` (they never touch the robots)
and ``n_items`` items on the floor.  The agents form two groups on one agent
axis (:mod:`mjmarl.tasks.groups`): ``robot`` (agents ``0 .. n_agents - 1``,
named ``robot_0, ...``) first, then ``drone`` (``drone_0, ...``).

- Robots **pick** by the rules of :mod:`mjmarl.tasks.picking` (level-based
  foraging): an item is collected when the robots that pick this step within
  ``pick_radius`` of it have summed level >= the item's level.  They see items
  and teammates only within ``sight`` (small).
- Drones **cannot pick**; they see items and robots within ``drone_sight`` (wide).

Every agent remembers the positions of the items it has seen.  What reaches the
robots beyond their own sight depends on ``comm``:

- ``"none"``: an agent knows only the items it has seen itself (the drones
  cannot help the robots).
- ``"map"``: the team shares one map: every agent knows every item that any
  drone or robot has seen.
- ``"positions"``: the map, and the positions of all teammates: teammate (and,
  for drones, robot) slots are filled beyond sight too.

A collected item leaves every memory (each slot shows present items only).

**Heterogeneous robots**: levels are uniform in ``[min_agent_level,
max_agent_level]`` and always observed.  With ``speed_range = (lo, hi)`` each
robot also gets its own forward-speed limit, uniform in ``[lo, hi]`` at reset,
enforced on its commands and observed as one extra ``own`` entry; the default
``(0, 0)`` gives every robot ``max_speed`` and no such entry.

**Actions** (padded ``Box(3)``, float32): a robot reads ``[motion0, motion1,
pick]`` as in picking (``unicycle`` (v, w) or ``wheels`` (left, right);
``pick > 0`` tries to pick); a drone reads ``[vx, vy]`` (m/s, world frame,
clipped to ``drone_speed``) and ignores channel 2.  Discrete actions are not
offered.

**Observations** (float32; a drone's row is padded with zeros to the robots'
width, see :mod:`mjmarl.tasks.groups`).  Robots, in order:

==============================  ======  =========================================
slice                           size    content
==============================  ======  =========================================
own                             7 (+1)  x, y (m), cos yaw, sin yaw, forward speed
                                        (m/s, clipped to +-2 max_speed), yaw rate
                                        (clipped to +-2 max_yaw_rate), level, (its
                                        speed limit, with ``speed_range``)
items (``obs_items`` slots)     7 each  relative x, y in the robot frame (m),
                                        level, mask, then (``item_bearing``, on by
                                        default) distance (m) and cos / sin of the
                                        bearing in the robot frame (4 each without):
                                        known present items, nearest first
robots (``obs_robots`` slots)   6 each  relative x, y in the robot frame, cos/sin
                                        of relative heading, level, mask (within
                                        sight; all with comm=positions)
agent id (``agent_id_obs``)     R       one-hot among the robots
==============================  ======  =========================================

Drones:

==============================  ======  =========================================
own                             5       x, y (m), vx, vy (m/s, clipped to +-2
                                        drone_speed), fraction of the items it knows
items (``obs_items`` slots)     4 each  offset x, y (world frame), level, mask:
                                        known present items, nearest first
robots (``obs_robots`` slots)   4 each  offset x, y, level, mask (within
                                        drone_sight; all with comm=positions)
drones (``obs_drones`` slots)   3 each  offset x, y, mask (likewise)
agent id (``agent_id_obs``)     D       one-hot among the drones
==============================  ======  =========================================

**Global state**: per robot x, y, cos, sin, vx, vy, yaw rate, level, speed limit
(9 R), per drone x, y, vx, vy (4 D), per item x, y, level, present, known to the
robots (any), seen by a drone (6 M).

**Rewards** (cooperative; terms in ``info["reward_terms"]``): ``collect``: every
agent, robot or drone, gets the team's LBF collect reward of the step (picking's
``level_j * level_i / (lsum_j * total item level)`` summed over the collecting
robots), so a team that collects everything earns 1.0 per agent over the
episode; drones earn it only through what they tell the robots.  ``spot``
(shaping, off by default): ``spot_reward`` to every drone for each item first
seen by a drone this step.  ``step_penalty``: subtracted from every agent each step.

**Episode end**: every agent is terminated when all items are collected;
truncated after ``max_steps``.

**Spawns**: robots and items in distinct cells of the spawn grid, drones in
distinct cells of their own draw (they fly above everything).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjmarl.config import field
from mjmarl.scene.arena import attach
from mjmarl.scene.robots import DroneIds, drone_spec, make_robot
from mjmarl.tasks.base import (
    ArenaConfig,
    GroundConfig,
    Phys,
    Progress,
    SpawnGrid,
    Task,
    Update,
    clipped_concat,
    ground_action_bounds,
    mocap_ids,
    nearest_index,
    offset_slots,
    scene_spec,
    sq_dist,
    warp_contact_slots,
    zero_ctrl,
)
from mjmarl.tasks.groups import AgentGroup, padded_bounds
from mjmarl.tasks.picking import (
    attach_items,
    item_mocap,
    lbf_collect,
    lbf_levels,
    lbf_markers,
    lbf_rewards,
    robot_slots,
)
from mjmarl.tasks.visual import Visual, disc, level_rgba
from mjmarl.util.arrays import array_namespace, clip, set_last

#: group colours: every robot's body blue, every drone's rotor disc teal
ROBOT_RGBA = (0.20, 0.35, 0.90, 1.0)
DRONE_RGBA = (0.10, 0.85, 0.75, 0.7)
#: the floor ring of an item the robots know of, the floor disc under a drone's sight
KNOWN_RGBA = (0.10, 0.85, 0.75, 0.9)
SIGHT_RGBA = (0.10, 0.85, 0.75, 0.12)

COMM = ("none", "map", "positions")


@dataclasses.dataclass(frozen=True)
class ScoutPickConfig(GroundConfig, ArenaConfig):
    """Configuration of the scout-and-pick task (all fields validated).

    Robot fields (``robot``, ``action_mode``, ``max_speed``, ...) are those of the
    ground tasks; the lidar and camera fields must stay off (this task has neither)."""

    n_agents: int = field(
        4, "Number of ground robots (agents 0 .. n_agents - 1, group 'robot').", ge=1, le=32
    )
    n_drones: int = field(
        2, "Number of drones (the agents after the robots, group 'drone').", ge=1, le=32
    )
    n_items: int = field(4, "Number of items.", ge=1, le=64)
    min_agent_level: int = field(1, "Robot levels are drawn from min..max_agent_level.", ge=1)
    max_agent_level: int = field(2, "Robot levels are drawn from min..max_agent_level.", ge=1)
    max_item_level: int = field(
        3, "Item levels are drawn from 1..min(max_item_level, team level sum).", ge=1
    )
    force_coop: bool = field(False, "Every item's level exceeds the highest robot level.")
    speed_range: tuple[float, float] = field(
        (0.0, 0.0),
        "(lo, hi): each robot's forward-speed limit is drawn uniformly from it at reset "
        "and observed; (0, 0) = every robot max_speed, not observed.",
        ge=0.0,
    )
    sight: float = field(1.0, "Radius (m) within which a robot sees items and robots.", gt=0.0)
    pick_radius: float = field(
        0.45, "A robot within this distance (m, centre to centre) of an item can pick it.", gt=0.25
    )
    drone_sight: float = field(
        1.5, "Radius (m, horizontal) within which a drone sees items, robots, drones.", gt=0.0
    )
    drone_speed: float = field(1.0, "Drone horizontal speed limit in m/s.", gt=0.0, le=5.0)
    drone_altitude: float = field(1.5, "Flight altitude (m) of the drones.", gt=0.6, le=3.0)
    comm: str = field(
        "map",
        '"none" (own sightings only), "map" (one shared item map) or "positions" '
        "(the map and every teammate's position).",
        choices=COMM,
    )
    spot_reward: float = field(
        0.0,
        "Shaping: to every drone for each item first seen by a drone.",
        ge=0.0,
        shaping=True,
    )
    step_penalty: float = field(0.0, "Subtracted from every agent's reward each step.", ge=0.0)
    obs_items: int = field(4, "Item slots in each observation (nearest first).", ge=0)
    obs_robots: int = field(3, "Robot slots in each observation (teammates for robots).", ge=0)
    obs_drones: int = field(1, "Drone-teammate slots in each drone's observation.", ge=0)
    item_bearing: bool = field(
        True,
        "Each robot item slot also holds the item's distance (m) and the cos / sin of "
        "its bearing in the robot frame (7 entries per slot; False: the 4 of picking). "
        "Known items may lie across the arena: learners homing in on them need the "
        "bearing, which raw offsets of metres give them only through a hard-to-fit "
        "atan2 (MAPPO on scout-pick-2d4r: 3.49 with it, 1.81 without; docs/results.md).",
    )

    def validate(self) -> None:
        name = "ScoutPickConfig"
        if self.lidar_rays or self.obs != "state":
            raise ValueError(f'{name} has no lidar: keep lidar_rays=0 and obs="state"')
        if self.camera != "none" or self.camera_segmentation:
            raise ValueError(
                f"{name} has no camera: cameras are not offered on a task of mixed agent "
                f'groups (robots and drones) yet; keep camera="none"'
            )
        if self.action_mode == "discrete":
            raise ValueError(f'{name}.action_mode="discrete" is not offered; use unicycle/wheels')
        if self.min_agent_level > self.max_agent_level:
            raise ValueError(
                f"{name}.min_agent_level={self.min_agent_level} > max_agent_level="
                f"{self.max_agent_level}"
            )
        if self.force_coop and self.n_agents < 2:
            raise ValueError(f"{name}.force_coop needs n_agents >= 2 (an item needs a team)")
        if self.force_coop and self.max_item_level <= self.max_agent_level:
            raise ValueError(
                f"{name}.force_coop needs max_item_level > max_agent_level "
                f"(got {self.max_item_level} <= {self.max_agent_level})"
            )
        lo, hi = self.speed_range
        if (lo, hi) != (0.0, 0.0) and not (0.0 < lo <= hi <= self.max_speed):
            raise ValueError(
                f"{name}.speed_range={self.speed_range} must be (0, 0) or 0 < lo <= hi <= "
                f"max_speed={self.max_speed}"
            )
        if self.sight < self.pick_radius:
            raise ValueError(
                f"{name}.sight={self.sight} < pick_radius={self.pick_radius}: a robot must see "
                "the items it can pick"
            )
        grid = SpawnGrid.make(self.arena_size, self.spawn_clearance)
        need = max(self.n_agents + self.n_items, self.n_drones)
        if need > grid.size:
            raise ValueError(
                f"{name}: {self.n_agents} robots + {self.n_items} items (or {self.n_drones} "
                f"drones) need {need} spawn cells but arena_size={self.arena_size} with "
                f"spawn_clearance={self.spawn_clearance} fits only {grid.size}"
            )

    @property
    def hetero_speed(self) -> bool:
        """Whether robots get per-robot speed limits (``speed_range`` set)."""
        return tuple(self.speed_range) != (0.0, 0.0)


class ScoutPickState(NamedTuple):
    """Task arrays of one scout-and-pick env (``agent_level`` etc. are the robots')."""

    item_xy: jax.Array  # (M, 2) float32
    item_level: jax.Array  # (M,) int32
    present: jax.Array  # (M,) bool, not yet collected
    agent_level: jax.Array  # (R,) int32
    total_level: jax.Array  # () float32, sum of item levels this episode
    speed: jax.Array  # (R,) float32 forward-speed limit of each robot
    robot_seen: jax.Array  # (R, M) bool: items each robot has seen itself
    drone_seen: jax.Array  # (D, M) bool: items each drone has seen itself


class ScoutPick(Task):
    """Drones scout, ground robots pick with LBF levels (see the module docs)."""

    name = "scout_pick"
    Config = ScoutPickConfig
    description = "mixed team: drones find items from the air, level-based robots pick them"
    event_text = {
        "collected": (("item",), "item {0} collected"),
        "collectors": (("agent", "item"), "{agent} picked item {1}"),
        "spotted": (("item",), "item {0} spotted by a drone"),
    }
    scripted_policy = "mjmarl.baselines.scout:ScoutPickPolicy"

    def __init__(self, cfg: ScoutPickConfig):
        self.cfg = cfg
        r, d, m = cfg.n_agents, cfg.n_drones, cfg.n_items
        self.n_robots, self.n_drones = r, d
        self.n_agents = r + d
        self.k_items = min(cfg.obs_items, m)
        self.k_mates = min(cfg.obs_robots, r - 1)
        self.k_robots = min(cfg.obs_robots, r)
        self.k_drones = min(cfg.obs_drones, d - 1)
        #: entries per robot item slot (x, y, level, mask [, distance, cos, sin bearing])
        self.item_slot = 7 if cfg.item_bearing else 4
        self.grid = SpawnGrid.make(cfg.arena_size, cfg.spawn_clearance)
        self.model = self._build()
        self.robots = self.robot_kind.resolve(
            self.model, [f"robot{i}/" for i in range(r)], cfg.limits
        )
        self.drones = DroneIds.resolve(self.model, [f"drone{i}/" for i in range(d)])
        self.item_mocap = mocap_ids(self.model, [f"item{j}/item" for j in range(m)])
        self.item_geom = self.geom_ids([f"item{j}/ball" for j in range(m)])
        self.nmocap = int(self.model.nmocap)
        self.qpos0 = np.asarray(self.model.qpos0, np.float32)
        self.act_dim = 3
        self.shaping_terms = ("spot",) if cfg.spot_reward > 0 else ()
        self._bounds()

    @property
    def agent_bodies(self) -> np.ndarray:
        return np.concatenate([self.robots.body, self.drones.body])

    @property
    def warp_contacts(self) -> int:
        return warp_contact_slots(self._all_agents)

    @property
    def _all_agents(self) -> ScoutPickConfig:
        """The config with ``n_agents`` counting the drones too (contact buffer sizes)."""
        return dataclasses.replace(self.cfg, n_agents=self.n_agents)

    def progress(self) -> Progress:
        """Complete when every item is collected; ``spotted_fraction``: the items a
        drone saw first during the episode (those in a drone's sight at reset do not
        count)."""
        m = self.cfg.n_items
        return Progress(
            "collected",
            m,
            {"collected_fraction": ("collected", m), "spotted_fraction": ("spotted", m)},
        )

    def max_return(self) -> float:
        """``n_agents + n_drones``: every agent gets the team's collect reward, 1.0
        over an episode that collects everything (shaping and penalties ignored)."""
        return float(self.n_agents)

    # ------------------------------------------------------------ scene
    def _build(self) -> mujoco.MjModel:
        cfg = self.cfg
        spec = scene_spec(self._all_agents, cfg.arena_size, wall_height=cfg.drone_altitude + 0.6)
        for i in range(cfg.n_agents):
            robot_spec, self.robot_kind = make_robot(cfg, i, rgba=ROBOT_RGBA)
            attach(spec, robot_spec, f"robot{i}/")
        for i in range(cfg.n_drones):
            attach(spec, drone_spec(cfg.drone_speed, cfg.drone_altitude, DRONE_RGBA), f"drone{i}/")
        attach_items(spec, cfg.n_items)
        return spec.compile()

    def _bounds(self) -> None:
        cfg = self.cfg
        r, d, m = self.n_robots, self.n_drones, cfg.n_items
        hw, hd = cfg.arena_size[0] / 2, cfg.arena_size[1] / 2
        w, dp = 2 * hw, 2 * hd
        diag = float(np.hypot(w, dp))
        vmax, wmax, v2 = 2 * cfg.max_speed, 2 * cfg.max_yaw_rate, 2 * cfg.drone_speed
        lmax, imax = float(cfg.max_agent_level), float(cfg.max_item_level)
        own_lo = [-hw, -hd, -1, -1, -vmax, -wmax, 0] + [0] * cfg.hetero_speed
        own_hi = [hw, hd, 1, 1, vmax, wmax, lmax] + [cfg.max_speed] * cfg.hetero_speed
        ilo, ihi = [-diag, -diag, 0, 0], [diag, diag, imax, 1]
        if cfg.item_bearing:
            ilo, ihi = ilo + [0, -1, -1], ihi + [diag, 1, 1]
        lo = own_lo + ilo * self.k_items + [-diag, -diag, -1, -1, 0, 0] * self.k_mates
        hi = own_hi + ihi * self.k_items + [diag, diag, 1, 1, lmax, 1] * self.k_mates
        lo += [0] * (r * cfg.agent_id_obs)
        hi += [1] * (r * cfg.agent_id_obs)
        dlo = [-hw, -hd, -v2, -v2, 0] + [-w, -dp, 0, 0] * self.k_items
        dhi = [hw, hd, v2, v2, 1] + [w, dp, imax, 1] * self.k_items
        dlo += [-w, -dp, 0, 0] * self.k_robots + [-w, -dp, 0] * self.k_drones
        dhi += [w, dp, lmax, 1] * self.k_robots + [w, dp, 1] * self.k_drones
        dlo += [0] * (d * cfg.agent_id_obs)
        dhi += [1] * (d * cfg.agent_id_obs)
        f32 = np.float32
        r_act = ground_action_bounds(cfg, 1)
        d_act = np.full(2, -cfg.drone_speed, f32), np.full(2, cfg.drone_speed, f32)
        self.groups = (
            AgentGroup("robot", 0, r, np.array(lo, f32), np.array(hi, f32), *r_act),
            AgentGroup("drone", r, d, np.array(dlo, f32), np.array(dhi, f32), *d_act),
        )
        self.obs_low, self.obs_high = padded_bounds(self.groups, "obs")
        self.action_low, self.action_high = padded_bounds(self.groups, "action")
        s_lo = [-hw, -hd, -1, -1, -vmax, -vmax, -wmax, 0, 0] * r + [-hw, -hd, -v2, -v2] * d
        s_hi = [hw, hd, 1, 1, vmax, vmax, wmax, lmax, cfg.max_speed] * r + [hw, hd, v2, v2] * d
        self.state_low = np.array(s_lo + [-hw, -hd, 0, 0, 0, 0] * m, f32)
        self.state_high = np.array(s_hi + [hw, hd, imax, 1, 1, 1] * m, f32)

    # ------------------------------------------------------------ logic
    def init(self, key):
        cfg = self.cfg
        r, d, m = self.n_robots, self.n_drones, cfg.n_items
        k_pos, k_yaw, k_lvl, k_item, k_drone, k_speed = jax.random.split(key, 6)
        xy = self.grid.sample(k_pos, r + m)
        dxy = self.grid.sample(k_drone, d)
        yaw = jax.random.uniform(k_yaw, (r,), minval=-jnp.pi, maxval=jnp.pi)
        agent_level, item_level = lbf_levels(k_lvl, k_item, r, m, cfg, cfg.min_agent_level)
        if cfg.hetero_speed:
            lo, hi = cfg.speed_range
            speed = jax.random.uniform(k_speed, (r,), minval=lo, maxval=hi)
        else:
            speed = jnp.full((r,), cfg.max_speed)
        state = ScoutPickState(
            item_xy=xy[r:],
            item_level=item_level,
            present=jnp.ones((m,), bool),
            agent_level=agent_level,
            total_level=jnp.sum(item_level).astype(jnp.float32),
            speed=speed.astype(jnp.float32),
            robot_seen=jnp.zeros((r, m), bool),
            drone_seen=jnp.zeros((d, m), bool),
        )
        state = self._perceive(state, xy[:r], dxy)
        qpos = self.robots.write_pose(jnp.asarray(self.qpos0), xy[:r], yaw)
        z = jnp.full((d, 1), cfg.drone_altitude)
        qpos = self.drones.write_position(qpos, jnp.concatenate([dxy, z], -1))
        return state, qpos, self._mocap(state)

    def _mocap(self, state: ScoutPickState):
        return item_mocap(self.nmocap, self.item_mocap, state.item_xy, state.present)

    def _perceive(self, state: ScoutPickState, rxy, dxy) -> ScoutPickState:
        """The agents' memories after what they see at these positions."""
        cfg = self.cfg
        rs = state.robot_seen | (sq_dist(rxy, state.item_xy) <= cfg.sight**2)
        ds = state.drone_seen | (sq_dist(dxy, state.item_xy) <= cfg.drone_sight**2)
        return state._replace(robot_seen=rs, drone_seen=ds)

    def known(self, state: ScoutPickState):
        """(R, M) and (D, M) bool: the items each robot / drone knows of (module docs)."""
        if self.cfg.comm == "none":
            return state.robot_seen, state.drone_seen
        team = jnp.any(state.robot_seen, 0) | jnp.any(state.drone_seen, 0)
        r, d = self.n_robots, self.n_drones
        return jnp.broadcast_to(team, (r,) + team.shape), jnp.broadcast_to(team, (d,) + team.shape)

    def act(self, state: ScoutPickState, action):
        cfg = self.cfg
        r = self.n_robots
        ctrl = zero_ctrl(self.model, action)
        motion = action[..., :r, :2]
        if cfg.hetero_speed:
            xp = array_namespace(action)
            v, w = self.robots.twist(cfg, motion)
            speed = xp.asarray(state.speed)
            ctrl = self.robots.write_ctrl(ctrl, clip(v, -speed, speed), w)
        else:
            ctrl = self.robots.command(cfg, ctrl, motion)
        vmax = np.float32(cfg.drone_speed)
        ctrl = set_last(ctrl, self.drones.ctrl[:, :2], clip(action[..., r:, :2], -vmax, vmax))
        z = np.full(self.n_drones, cfg.drone_altitude, np.float32)
        return set_last(ctrl, self.drones.ctrl[:, 2], z)

    def update(self, state: ScoutPickState, action, phys: Phys) -> Update:
        cfg = self.cfg
        r, n = self.n_robots, self.n_agents
        rxy, _ = self.robots.pose(phys.qpos)
        dxy = self.drones.position(phys.qpos)[:, :2]
        collected, collector, lsum = lbf_collect(state, rxy, action[:r, 2] > 0, cfg.pick_radius)
        team = jnp.sum(lbf_rewards(state, collected, collector, lsum))
        spotted_before = jnp.any(state.drone_seen, 0)
        state = self._perceive(state._replace(present=state.present & ~collected), rxy, dxy)
        spotted = ~spotted_before & jnp.any(state.drone_seen, 0)
        is_drone = jnp.arange(n) >= r
        terms = {
            "collect": jnp.full((n,), team, jnp.float32),
            "spot": jnp.where(is_drone, cfg.spot_reward * jnp.sum(spotted), 0.0).astype(
                jnp.float32
            ),
            "step_penalty": jnp.full((n,), -cfg.step_penalty, jnp.float32),
        }
        done = ~jnp.any(state.present)
        collectors = jnp.zeros((n, cfg.n_items), bool).at[:r].set(collector)
        events = {"collected": collected, "collectors": collectors, "spotted": spotted}
        return Update(state, terms, events, jnp.full((n,), done), self._mocap(state))

    def observe(self, state: ScoutPickState, phys: Phys):
        cfg = self.cfg
        r, d = self.n_robots, self.n_drones
        known_r, known_d = self.known(state)
        positions = cfg.comm == "positions"
        hw, hd = cfg.arena_size[0] / 2, cfg.arena_size[1] / 2
        half = jnp.array([hw, hd])

        # robots
        xy, cos, sin, fwd, wz, vclip = self.robots.kinematics(cfg, phys)
        pos = jnp.clip(xy, -half, half)
        lvl = state.agent_level.astype(jnp.float32)
        ilvl = state.item_level.astype(jnp.float32)
        own = [pos[:, 0], pos[:, 1], cos, sin, fwd, wz, lvl]
        own += [state.speed] if cfg.hetero_speed else []
        parts = [jnp.stack(own, -1)]
        diag = float(np.hypot(*cfg.arena_size))
        sight2 = cfg.sight**2
        parts += robot_slots(
            xy,
            cos,
            sin,
            lvl,
            state.item_xy,
            state.item_level,
            lambda d2: known_r & state.present[None, :],
            lambda d2: ~jnp.eye(r, dtype=bool) & ((d2 <= sight2) | positions),
            (self.k_items, self.k_mates),
            diag,
        )
        if cfg.item_bearing:
            parts[1] = _with_bearing(parts[1], r, self.k_items)
        if cfg.agent_id_obs:
            parts.append(jnp.eye(r, dtype=jnp.float32))
        g_r, g_d = self.groups
        obs_r = clipped_concat(parts, g_r.obs_low, g_r.obs_high)

        # drones
        dxy = self.drones.position(phys.qpos)[:, :2]
        dpos = jnp.clip(dxy, -half, half)
        dv = jnp.clip(
            self.drones.velocity(phys.qvel)[:, :2], -2 * cfg.drone_speed, 2 * cfg.drone_speed
        )
        frac = jnp.sum(known_d, 1, dtype=jnp.float32) / cfg.n_items
        parts = [jnp.concatenate([dpos, dv, frac[:, None]], -1)]
        idx, ok = nearest_index(
            sq_dist(dxy, state.item_xy), known_d & state.present[None, :], self.k_items
        )
        parts.append(offset_slots(dxy, state.item_xy[idx], ok, ilvl[idx]))
        d2 = sq_dist(dxy, xy)
        idx, ok = nearest_index(d2, (d2 <= cfg.drone_sight**2) | positions, self.k_robots)
        parts.append(offset_slots(dxy, xy[idx], ok, lvl[idx]))
        d2 = sq_dist(dxy, dxy)
        vis = ~jnp.eye(d, dtype=bool) & ((d2 <= cfg.drone_sight**2) | positions)
        idx, ok = nearest_index(d2, vis, self.k_drones)
        parts.append(offset_slots(dxy, dxy[idx], ok))
        if cfg.agent_id_obs:
            parts.append(jnp.eye(d, dtype=jnp.float32))
        obs_d = clipped_concat(parts, g_d.obs_low, g_d.obs_high)
        width = self.obs_dim
        obs = jnp.concatenate(
            [
                jnp.pad(obs_r, ((0, 0), (0, width - g_r.obs_dim))),
                jnp.pad(obs_d, ((0, 0), (0, width - g_d.obs_dim))),
            ]
        )

        robots = jnp.concatenate(
            [
                pos,
                cos[:, None],
                sin[:, None],
                vclip,
                wz[:, None],
                lvl[:, None],
                state.speed[:, None],
            ],
            -1,
        )
        drones = jnp.concatenate([dpos, dv], -1)
        items = jnp.stack(
            [
                state.item_xy[:, 0],
                state.item_xy[:, 1],
                ilvl,
                state.present.astype(jnp.float32),
                jnp.any(known_r, 0).astype(jnp.float32),
                jnp.any(state.drone_seen, 0).astype(jnp.float32),
            ],
            -1,
        )
        gs = jnp.concatenate([robots.reshape(-1), drones.reshape(-1), items.reshape(-1)])
        return obs, gs.astype(jnp.float32)

    def visual(self, state: ScoutPickState, qpos) -> Visual:
        """Robots blue, drones teal (their sight as a faint floor disc); items and
        level discs as in picking; a teal ring under each present item the robots
        know of."""
        rgba = self.model.geom_rgba.copy()
        rgba[self.item_geom] = level_rgba(state.item_level)
        qpos = np.asarray(qpos)
        rxy, _ = self.robots.pose(qpos)
        dxy = np.asarray(self.drones.position(qpos))[:, :2]
        known = np.asarray(self.known(state)[0]).any(0) & np.asarray(state.present)
        markers = lbf_markers(state, np.asarray(rxy))
        markers += tuple(
            disc(f"item{j}/known", state.item_xy[j], 0.003, 0.26, KNOWN_RGBA, bool(ok))
            for j, ok in enumerate(known)
        )
        markers += tuple(
            disc(f"drone{i}/sight", dxy[i], 0.002, self.cfg.drone_sight, SIGHT_RGBA)
            for i in range(self.n_drones)
        )
        return Visual(rgba, markers)


def _with_bearing(items, r: int, k: int):
    """(R, k * 4) item slots (x, y, level, mask) -> (R, k * 7) with the distance and the
    cos / sin of the bearing after each slot's four (zeros in empty slots)."""
    slots = items.reshape(r, k, 4)
    xy, mask = slots[..., :2], slots[..., 3:]
    d = jnp.sqrt(jnp.sum(xy * xy, -1, keepdims=True))
    unit = jnp.where(d > 1e-6, xy / jnp.maximum(d, 1e-6), jnp.array([1.0, 0.0]))
    return jnp.concatenate([slots, d, unit * mask], -1).reshape(r, k * 7)

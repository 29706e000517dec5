"""Delivery: a multi-robot warehouse (RWARE-like) in continuous 3D physics.

The floor is a grid of ``cell_size`` cells: blocks of shelves (2 shelves wide,
``column_height`` deep; ``shelf_rows`` x ``shelf_columns`` blocks) separated by
one-cell aisles, and a row at the bottom wall with ``n_stations`` delivery
stations.  Every shelf cell is a *slot* and starts with a shelf in it.

Each shelf is a table-like mocap body whose board sits above the robot chassis:
an **unloaded robot drives under stored shelves**; a robot that carries a
shelf raises its lift plate into the board's layer and **is stopped by stored
shelves** through MuJoCo contacts (no grid check), so loaded robots must use
the aisles.  A carried shelf rides above its robot.

**Actions** (``Box(3)``): ``[motion0, motion1, load]`` (motion as in
:mod:`mjmarl.scene.robots`); or ``Discrete(6)`` with ``action_mode="discrete"`` (the
task action is load/unload).  ``load > 0`` means:

- not carrying: **load** the stored shelf whose centre is within
  ``load_radius`` of the robot (the nearest one); otherwise nothing happens;
- carrying: **unload** onto the free slot within ``load_radius`` (the nearest);
  otherwise nothing happens (e.g. at a station or in an aisle).

When several robots reach for the same shelf or slot in one step, the lowest
robot index wins and the others do nothing.

**Requests**: ``request_queue_size`` shelves (default ``n_agents``) are
requested at any time.  A robot carrying a requested shelf within
``station_radius`` of a station **delivers** it: the shelf is no longer
requested, a new request is drawn uniformly from the stored, unrequested
shelves (from the env's key by :func:`~mjmarl.tasks.base.step_uniform`, so the
same seed and actions give the same requests), and the robot keeps carrying the
shelf until it unloads it on a free slot.

**Rewards** (terms ``deliver``, ``return``): ``individual``: +1 to the
delivering robot; ``global``: +1 to every robot per delivery; ``two_stage``
(RWARE): +0.5 to the deliverer and +0.5 to the robot that puts a delivered
shelf back on a free slot.

**Shaping** (opt-in, term ``progress``, only present when ``shaping > 0``):
deliveries are sparse, and random exploration almost never finds one.  With
``shaping = w`` every robot also gets ``w`` per metre it moved towards its goal
this step (negative when it moved away): the nearest slot holding a requested
shelf while it carries nothing, the nearest station while it carries a requested
shelf, the nearest free slot while it carries any other.  The goal is taken from
the state before the step and both distances use it, so moving back and forth
earns nothing; a step gains at most ``w * max_speed * dt`` (``dt`` the control
step).  It changes the objective, so it is for training only: every preset has
it off, and the trainers' evaluations and recordings reset it to 0
(:func:`mjmarl.engine.registry.evaluation_overrides`).

**Observations** (per robot, float32, in order):

===========================  ======  ==========================================
slice                        size    content
===========================  ======  ==========================================
own                          8       x, y, cos, sin, forward speed, yaw rate
                                     (clipped to +-2x limits), carrying, carried
                                     shelf requested
stations                     2 each  offset x, y in the robot frame
slots (``obs_slots``)        5 each  offset x, y (robot frame), occupied,
                                     requested (the shelf on it), mask; slots
                                     within ``sight``, nearest first
robots (``obs_agents``)      6 each  offset x, y, cos/sin of relative heading,
                                     carrying, mask (within sight)
agent id (``agent_id_obs``)  N       one-hot
lidar (``lidar_rays`` R)     R       ranges / ``lidar_range`` (1 = nothing
                                     within range), ray 0 first (angles:
                                     :mod:`mjmarl.sensors.lidar`)
lidar classes                R       with ``lidar_classes``: what each ray hit,
                                     0 nothing, 1 wall, 2 robot, 3 shelf
===========================  ======  ==========================================

With ``obs="sensors"`` the slot and robot entries are left out: own state, the
stations (the fixed map), agent id and lidar; ``obs="state+sensors"`` keeps
every slice.  The lidar sees the walls, the other robots (chassis and lift
plate) and the shelf boards where its plane (``lidar_height``) cuts them: at
the default 0.15 m robots and walls; at 0.45 m the boards (0.40-0.50 m) and
raised lift plates, but not the 0.3 m walls.

**Global state**: per robot x, y, cos, sin, vx, vy, yaw rate, carrying, carried
requested (9 N); per slot occupied, requested (2 S).

**Episode end**: truncated after ``max_steps``; never terminated.

With ``camera`` on (``SensorConfig``), observations are dicts: the observation vector above as
``"state"`` and each agent's camera images (:mod:`mjmarl.sensors.camera`;
segmentation classes: the lidar's, then 4 station).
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
from mjmarl.scene.robots import GROUND_CAMERA, make_robot
from mjmarl.tasks.base import (
    GroundConfig,
    Phys,
    Progress,
    Task,
    Update,
    add_cameras,
    clipped_concat,
    ground_action_bounds,
    ground_discrete_table,
    make_camera,
    make_lidar,
    mocap_ids,
    nearest,
    relative,
    scene_spec,
    sq_dist,
    step_uniform,
    zero_ctrl,
)
from mjmarl.tasks.visual import Visual
from mjmarl.util.arrays import any_along, min_along, set_last, sum_along

#: lift plate height when carrying (m), and how high a carried shelf rides
LIFT_UP = 0.30
_LIFT_UP32 = np.float32(LIFT_UP)  # (one NumPy scalar, not one per host act)
CARRY_Z = 0.22


@dataclasses.dataclass(frozen=True)
class DeliveryConfig(GroundConfig):
    """Configuration of the delivery task (all fields validated)."""

    shelf_rows: int = field(1, "Rows of shelf blocks.", ge=1, le=8)
    shelf_columns: int = field(1, "Columns of shelf blocks (each 2 shelves wide).", ge=1, le=8)
    column_height: int = field(4, "Shelves along a block column.", ge=1, le=16)
    cell_size: float = field(0.5, "Grid cell size (m); aisles are one cell wide.", ge=0.45, le=1.0)
    n_stations: int = field(1, "Delivery stations along the bottom wall.", ge=1, le=8)
    station_radius: float = field(
        0.3, "A robot within this distance of a station delivers.", gt=0.0
    )
    request_queue_size: int | None = field(
        None, "Requested shelves at any time (None: n_agents, as in RWARE).", ge=1
    )
    load_radius: float = field(
        0.2, "Load/unload only within this distance of a shelf or slot.", gt=0.0, le=0.5
    )
    reward: str = field(
        "individual", "Reward scheme.", choices=("individual", "global", "two_stage")
    )
    sight: float = field(1.5, "Radius (m) within which slots and robots are observed.", gt=0.0)
    obs_slots: int = field(6, "Slot entries in each observation (nearest first).", ge=0)
    obs_agents: int = field(3, "Robot entries in each observation (nearest first).", ge=0)
    shaping: float = field(
        0.0,
        "Weight of the dense 'progress' reward term: reward per metre a robot moves "
        "towards its goal of the step (see the module docs).  Changes the objective; "
        "0 (off) in every preset, and evaluations run with it off.",
        ge=0.0,
        shaping=True,
    )

    @property
    def queue(self) -> int:
        return self.n_agents if self.request_queue_size is None else self.request_queue_size

    @property
    def grid_shape(self) -> tuple[int, int]:
        """(columns, rows) of grid cells."""
        return 3 * self.shelf_columns + 1, 1 + self.shelf_rows * (self.column_height + 1) + 1

    @property
    def n_shelves(self) -> int:
        return 2 * self.shelf_columns * self.shelf_rows * self.column_height

    def validate(self) -> None:
        self.validate_sensors()
        w, h = self.grid_shape
        free = w * h - self.n_shelves - self.n_stations
        if self.n_stations > w:
            raise ValueError(f"DeliveryConfig.n_stations={self.n_stations} > {w} bottom cells")
        if self.n_agents > free:
            raise ValueError(
                f"DeliveryConfig: {self.n_agents} robots do not fit the {free} free cells of a "
                f"{w}x{h} layout; add shelf blocks or lower n_agents"
            )
        if self.queue > self.n_shelves - self.n_agents:
            raise ValueError(
                f"DeliveryConfig.request_queue_size={self.queue} must be <= shelves - robots = "
                f"{self.n_shelves} - {self.n_agents}, or a new request could not always be drawn"
            )


class Layout(NamedTuple):
    slots: np.ndarray  # (S, 2) shelf slot centres
    stations: np.ndarray  # (G, 2)
    free: np.ndarray  # (F, 2) spawn cells (aisles, not stations)
    size: tuple[float, float]  # arena (width, depth)


def make_layout(cfg: DeliveryConfig) -> Layout:
    w, h = cfg.grid_shape
    c = cfg.cell_size

    def centre(col, row):
        return ((col - (w - 1) / 2) * c, ((h - 1) / 2 - row) * c)

    shelf = np.zeros((w, h), bool)
    for br in range(cfg.shelf_rows):
        top = 1 + br * (cfg.column_height + 1)
        for bc in range(cfg.shelf_columns):
            left = 1 + 3 * bc
            shelf[left : left + 2, top : top + cfg.column_height] = True
    station_cols = np.round(np.linspace(0, w - 1, cfg.n_stations + 2)[1:-1]).astype(int)
    station = np.zeros((w, h), bool)
    station[station_cols, h - 1] = True
    cells = [(x, y) for y in range(h) for x in range(w)]
    slots = np.array([centre(x, y) for x, y in cells if shelf[x, y]], np.float32)
    stations = np.array([centre(x, y) for x, y in cells if station[x, y]], np.float32)
    free = np.array(
        [centre(x, y) for x, y in cells if not shelf[x, y] and not station[x, y]], np.float32
    )
    return Layout(slots, stations, free, (w * c, h * c))


SHELF_REQUESTED_RGBA = (0.9, 0.15, 0.15, 1.0)
SHELF_DELIVERED_RGBA = (0.55, 0.55, 0.55, 1.0)
SHELF_CARRIED_RGBA = (0.2, 0.75, 0.3, 1.0)


class DeliveryState(NamedTuple):
    """Task arrays of one delivery env (shelf j is stored at slot shelf_slot[j] or carried)."""

    shelf_slot: jax.Array  # (S,) int32 slot of each shelf, -1 while carried
    carried: jax.Array  # (N,) int32 shelf carried by each robot, -1 if none
    requested: jax.Array  # (S,) bool per shelf
    delivered: jax.Array  # (S,) bool: delivered, not yet put back (two_stage)
    key: jax.Array  # (2,) uint32 for drawing new requests
    xy: jax.Array  # (N, 2) float32 robot positions after the last step (for shaping)


class Delivery(Task):
    """Multi-robot warehouse delivery (see module docs)."""

    name = "delivery"
    Config = DeliveryConfig
    description = "warehouse: fetch requested shelves, deliver them, put them back"
    event_text = {
        "delivered": (("agent",), "{agent} delivered a requested shelf"),
        "loaded": (("agent",), "{agent} loaded a shelf"),
        "unloaded": (("agent",), "{agent} unloaded a shelf"),
        "returned": (("agent",), "{agent} returned a delivered shelf"),
    }
    scripted_policy = "mjmarl.baselines.delivery:DeliveryPolicy"

    def progress(self) -> Progress:
        """Complete once the team delivered ``n_agents`` shelves (one per agent on
        average: the episode never terminates, so this is the milestone)."""
        n = self.cfg.n_agents
        metrics = {"deliveries_per_agent": ("delivered", n), "returns_per_agent": ("returned", n)}
        return Progress("delivered", n, metrics)

    # no max_return: the return grows with the episode's length

    def __init__(self, cfg: DeliveryConfig):
        self.cfg = cfg
        self.n_agents = n = cfg.n_agents
        self.layout = make_layout(cfg)
        self.n_slots = len(self.layout.slots)
        self.k_s = min(cfg.obs_slots, self.n_slots) if cfg.state_slots else 0
        self.k_a = min(cfg.obs_agents, n - 1) if cfg.state_slots else 0
        self.model = self._build()
        self.robots = self.robot_kind.resolve(
            self.model, [f"robot{i}/" for i in range(n)], cfg.limits
        )
        # a carried shelf rides CARRY_Z above the robot's base (the wheeled base sits
        # on its wheels, 5 cm up: a fixed height would press its lift into the board)
        self.carry_z = CARRY_Z + float(self.model.body("robot0/base").pos[2])
        self.lift_ctrl = np.array(
            [self.model.actuator(f"robot{i}/lift/lift").id for i in range(n)], np.int32
        )
        self.shelf_mocap = mocap_ids(self.model, [f"shelf{j}/shelf" for j in range(self.n_slots)])
        self.board_geom = self.geom_ids([f"shelf{j}/board" for j in range(self.n_slots)])
        self.crate_geom = self.geom_ids([f"shelf{j}/crate" for j in range(self.n_slots)])
        robot_geoms = [f"robot{i}/{g}" for i in range(n) for g in ("chassis", "lift/plate")]
        seen = [
            ("wall", self.geom_ids(WALL_GEOMS)),
            ("robot", self.geom_ids(robot_geoms)),
            ("shelf", self.board_geom),
        ]
        self.lidar = make_lidar(cfg, self.model, self.robots.body, seen, height=cfg.lidar_height)
        stations = [f"station{g}" for g in range(len(self.layout.stations))]
        self.camera = make_camera(cfg, self.model, n, seen + [("station", self.geom_ids(stations))])
        self.nmocap = int(self.model.nmocap)
        self.qpos0 = np.asarray(self.model.qpos0, np.float32)
        self.act_dim = 3
        self.action_low, self.action_high = ground_action_bounds(cfg, 1)
        self.discrete_table = ground_discrete_table(cfg)
        self.shaping_terms = ("progress",) if cfg.shaping > 0 else ()
        self._bounds()

    def _build(self) -> mujoco.MjModel:
        cfg = self.cfg
        spec = scene_spec(cfg, self.layout.size)
        lift = load_part("lift")
        for i in range(cfg.n_agents):
            robot_spec, self.robot_kind = make_robot(cfg, i)
            robot_spec.copy_during_attach = True
            frame = robot_spec.body("base").add_frame()
            robot_spec.attach(lift, prefix="lift/", frame=frame)
            attach(spec, robot_spec, f"robot{i}/")
        add_cameras(spec, cfg, [f"robot{i}/base" for i in range(cfg.n_agents)], GROUND_CAMERA)
        shelf = load_part("shelf")
        for j in range(len(self.layout.slots)):
            attach(spec, shelf, f"shelf{j}/", (0.0, 0.0, PARK_Z))
        for g, (x, y) in enumerate(self.layout.stations):
            spec.worldbody.add_geom(
                name=f"station{g}",
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=[cfg.cell_size * 0.45, cfg.cell_size * 0.45, 0.004],
                pos=[x, y, 0.004],
                rgba=[0.15, 0.6, 0.9, 1],
                contype=0,
                conaffinity=0,
                group=1,
            )
        return spec.compile()

    def _bounds(self) -> None:
        cfg = self.cfg
        hw, hd = self.layout.size[0] / 2, self.layout.size[1] / 2
        vmax, wmax = 2 * cfg.max_speed, 2 * cfg.max_yaw_rate
        big = float(np.hypot(2 * hw, 2 * hd))
        s = cfg.sight
        g = len(self.layout.stations)
        lo = [-hw, -hd, -1, -1, -vmax, -wmax, 0, 0] + [-big, -big] * g
        hi = [hw, hd, 1, 1, vmax, wmax, 1, 1] + [big, big] * g
        lo += [-s, -s, 0, 0, 0] * self.k_s + [-s, -s, -1, -1, 0, 0] * self.k_a
        hi += [s, s, 1, 1, 1] * self.k_s + [s, s, 1, 1, 1, 1] * self.k_a
        if cfg.agent_id_obs:
            lo += [0] * self.n_agents
            hi += [1] * self.n_agents
        if self.lidar is not None:
            lo += list(self.lidar.low)
            hi += list(self.lidar.high)
        self.obs_low, self.obs_high = np.array(lo, np.float32), np.array(hi, np.float32)
        n, S = cfg.n_agents, self.n_slots
        self.state_low = np.array(
            [-hw, -hd, -1, -1, -vmax, -vmax, -wmax, 0, 0] * n + [0, 0] * S, np.float32
        )
        self.state_high = np.array(
            [hw, hd, 1, 1, vmax, vmax, wmax, 1, 1] * n + [1, 1] * S, np.float32
        )

    # ------------------------------------------------------------ logic
    def init(self, key):
        cfg = self.cfg
        n, S = cfg.n_agents, self.n_slots
        k_cells, k_yaw, k_req, k_next = jax.random.split(key, 4)
        _, cells = jax.lax.top_k(jax.random.uniform(k_cells, (len(self.layout.free),)), n)
        xy = jnp.asarray(self.layout.free)[cells]
        yaw = jax.random.uniform(k_yaw, (n,), minval=-jnp.pi, maxval=jnp.pi)
        _, req = jax.lax.top_k(jax.random.uniform(k_req, (S,)), cfg.queue)
        state = DeliveryState(
            shelf_slot=jnp.arange(S, dtype=jnp.int32),
            carried=jnp.full((n,), -1, jnp.int32),
            requested=jnp.zeros((S,), bool).at[req].set(True),
            delivered=jnp.zeros((S,), bool),
            key=k_next,
            xy=xy.astype(jnp.float32),
        )
        qpos = self.robots.write_pose(jnp.asarray(self.qpos0), xy, yaw)
        return state, qpos, self._mocap(state, xy)

    def _mocap(self, state: DeliveryState, robot_xy):
        slots = jnp.asarray(self.layout.slots)
        stored = jnp.concatenate(
            [slots[jnp.maximum(state.shelf_slot, 0)], jnp.zeros((self.n_slots, 1))], -1
        )
        # carried shelves ride above their robot
        onehot = state.carried[:, None] == jnp.arange(self.n_slots)[None, :]  # (N, S)
        carrier_xy = sum_along(onehot[..., None] * robot_xy[:, None, :], 0)
        carried = jnp.concatenate([carrier_xy, jnp.full((self.n_slots, 1), self.carry_z)], -1)
        pos = jnp.where((state.shelf_slot >= 0)[:, None], stored, carried)
        return (
            jnp.zeros((self.nmocap, 3), jnp.float32)
            .at[self.shelf_mocap]
            .set(pos.astype(jnp.float32))
        )

    def act(self, state: DeliveryState, action):
        ctrl = self.robots.command(self.cfg, zero_ctrl(self.model, action), action[..., :2])
        # a bool times a float32 is that float32 or 0 (faster than where under NumPy)
        return set_last(ctrl, self.lift_ctrl, (state.carried >= 0) * _LIFT_UP32)

    @staticmethod
    def _first_claims(target, valid, size):
        """(N,) bool: robot i gets ``target[i]`` (lowest index wins each target)."""
        n = target.shape[0]
        earlier = jnp.tril(jnp.ones((n, n), bool), -1)  # earlier[i, j]: j < i
        rival = earlier & valid[None, :] & (target[None, :] == target[:, None])  # (N, N)
        return valid & (target >= 0) & (target < size) & ~any_along(rival, 1)

    def _placement(self, state: DeliveryState):
        """(S shelves, S slots) one-hot of where stored shelves are, and slot occupancy.

        One-hot matrices instead of scatters: XLA:CPU runs these small boolean
        products much faster, and a carried shelf (slot -1) matches no slot.
        """
        at = state.shelf_slot[:, None] == jnp.arange(self.n_slots)[None, :]
        return at, any_along(at, 0)

    def update(self, state: DeliveryState, action, phys: Phys) -> Update:
        cfg = self.cfg
        n, S = cfg.n_agents, self.n_slots
        ids = jnp.arange(S)
        xy, _ = self.robots.pose(phys.qpos)
        press = action[:, 2] > 0
        carrying = state.carried >= 0
        carry = state.carried[:, None] == ids[None, :]  # (N, S shelves)
        at, occupied = self._placement(state)
        earlier = jnp.tril(jnp.ones((n, n), bool), -1)

        # 1. deliveries: a carried requested shelf near a station
        d2_st = sq_dist(xy, jnp.asarray(self.layout.stations))
        at_station = any_along(d2_st <= cfg.station_radius**2, 1)
        deliver = any_along(carry & state.requested[None, :], 1) & at_station
        delivered_shelves = any_along(carry & deliver[:, None], 0)
        requested = state.requested & ~delivered_shelves
        # new requests: one random score per shelf; the k-th delivering robot (by
        # index) requests the k-th best-scoring stored, unrequested shelf -- a
        # uniform draw without replacement, one random vector per step
        key, u = step_uniform(state.key, S)  # not jax.random: see step_uniform
        cand = (state.shelf_slot >= 0) & ~requested
        sc = jnp.where(cand, u, -1.0)
        better = (sc[None, :] > sc[:, None]) | ((sc[None, :] == sc[:, None]) & (ids < ids[:, None]))
        rank = sum_along(better, 1)  # (S,) 0 = best
        order = sum_along(earlier & deliver[None, :], 1)  # deliverers before robot i
        pick = deliver[:, None] & cand[None, :] & (rank[None, :] == order[:, None])
        requested = requested | any_along(pick, 0)
        delivered = state.delivered | delivered_shelves

        # 2. unload onto the nearest free slot within load_radius
        d2 = sq_dist(xy, jnp.asarray(self.layout.slots))  # (N, S slots)
        r2 = cfg.load_radius**2
        free_near = ~occupied[None, :] & (d2 <= r2)
        slot_t = jnp.argmin(jnp.where(free_near, d2, jnp.inf), axis=1)
        unload = carrying & press & any_along(free_near, 1)
        unload = unload & self._first_claims(slot_t, unload, S)
        put = carry & unload[:, None]  # (N, S shelves): shelf put down by robot i
        new_slot = sum_along(put * slot_t[:, None], 0).astype(jnp.int32)
        shelf_slot = jnp.where(any_along(put, 0), new_slot, state.shelf_slot)
        returned = unload & any_along(carry & delivered[None, :], 1)
        delivered = delivered & ~any_along(put, 0)

        # 3. load the nearest stored shelf within load_radius (robots not carrying)
        stored_near = occupied[None, :] & (d2 <= r2)  # slots holding a shelf (before unloads)
        load_slot = jnp.argmin(jnp.where(stored_near, d2, jnp.inf), axis=1)
        load = ~carrying & press & any_along(stored_near, 1)
        load = load & self._first_claims(load_slot, load, S)
        # (N, S shelves): the shelf stored on the slot robot i loads from
        taken = load[:, None] & (state.shelf_slot[None, :] == load_slot[:, None])
        new_shelf = sum_along(taken * ids[None, :], 1).astype(jnp.int32)
        carried = jnp.where(unload, -1, state.carried)
        carried = jnp.where(load, new_shelf, carried)
        shelf_slot = jnp.where(any_along(taken, 0), -1, shelf_slot)

        # rewards
        f32 = jnp.float32
        if cfg.reward == "individual":
            r_del, r_ret = deliver.astype(f32), jnp.zeros((n,), f32)
        elif cfg.reward == "global":
            r_del, r_ret = jnp.full((n,), jnp.sum(deliver), f32), jnp.zeros((n,), f32)
        else:
            r_del, r_ret = 0.5 * deliver.astype(f32), 0.5 * returned.astype(f32)
        new = DeliveryState(shelf_slot, carried, requested, delivered, key, xy.astype(f32))
        events = {"delivered": deliver, "loaded": load, "unloaded": unload, "returned": returned}
        terms = {"deliver": r_del, "return": r_ret}
        if cfg.shaping > 0:
            terms["progress"] = cfg.shaping * self._progress(state, xy, at, occupied, carry)
        return Update(new, terms, events, jnp.zeros((n,), bool), self._mocap(new, xy))

    def _progress(self, state: DeliveryState, xy, at, occupied, carry):
        """(N,) metres each robot moved towards its goal of the step (``at``,
        ``occupied``: :meth:`_placement` of ``state``; ``carry``: (N, S) one-hot of
        the shelf each robot carries).

        The goal comes from the state *before* the step: the nearest slot holding a
        requested shelf for a free robot, the nearest station for one carrying a
        requested shelf, the nearest free slot for one carrying another.  Both
        distances use the same goal set, so along any path with a fixed goal the
        term sums to the distance gained (no reward for going back and forth).
        """
        slots = jnp.asarray(self.layout.slots)
        req_slot = any_along(at & state.requested[:, None], 0)  # (S slots,)
        carrying = state.carried >= 0
        creq = any_along(carry & state.requested[None, :], 1)
        slot_ok = jnp.where(carrying[:, None], ~occupied[None, :], req_slot[None, :])  # (N, S)

        def dist(p):
            ds = jnp.sqrt(sq_dist(p, slots))
            d_slot = min_along(jnp.where(slot_ok, ds, jnp.inf), 1)
            d_st = min_along(jnp.sqrt(sq_dist(p, jnp.asarray(self.layout.stations))), 1)
            return jnp.where(creq, d_st, d_slot)

        gain = dist(state.xy) - dist(xy)
        return jnp.where(jnp.isfinite(gain), gain, 0.0).astype(jnp.float32)

    def visual(self, state: DeliveryState, qpos) -> Visual:
        """Crates: red = requested, grey = delivered and waiting to be put back,
        default tan = stored; the board of a carried shelf turns green."""
        rgba = self.model.geom_rgba.copy()
        crate = rgba[self.crate_geom]
        crate[np.asarray(state.requested)] = SHELF_REQUESTED_RGBA
        crate[np.asarray(state.delivered)] = SHELF_DELIVERED_RGBA
        rgba[self.crate_geom] = crate
        board = rgba[self.board_geom]
        board[np.asarray(state.shelf_slot) < 0] = SHELF_CARRIED_RGBA
        rgba[self.board_geom] = board
        return Visual(rgba)

    def _slots(self, xy, cos, sin, carrying, occupied, req_slot):
        """The slot and robot entries of the observation (see the module docs)."""
        cfg = self.cfg
        n = cfg.n_agents
        parts = []
        rel, d2 = relative(xy, cos, sin, jnp.asarray(self.layout.slots))
        rel = jnp.clip(rel, -cfg.sight, cfg.sight)
        ones = jnp.ones_like(d2)
        feats = jnp.stack(
            [rel[..., 0], rel[..., 1], ones * occupied[None, :], ones * req_slot[None, :], ones], -1
        )
        slots, _ = nearest(d2, d2 <= cfg.sight**2, feats, self.k_s)
        parts.append(slots.reshape(n, -1))

        rel, d2 = relative(xy, cos, sin, xy)
        rel = jnp.clip(rel, -cfg.sight, cfg.sight)
        c_rel = cos[None, :] * cos[:, None] + sin[None, :] * sin[:, None]
        s_rel = sin[None, :] * cos[:, None] - cos[None, :] * sin[:, None]
        ones = jnp.ones_like(d2)
        feats = jnp.stack(
            [rel[..., 0], rel[..., 1], c_rel, s_rel, ones * carrying[None, :], ones], -1
        )
        vis = (d2 <= cfg.sight**2) & ~jnp.eye(n, dtype=bool)
        mates, _ = nearest(d2, vis, feats, self.k_a)
        parts.append(mates.reshape(n, -1))
        return parts

    def observe(self, state: DeliveryState, phys: Phys):
        cfg = self.cfg
        n, S = cfg.n_agents, self.n_slots
        xy, cos, sin, fwd, wz, vel = self.robots.kinematics(cfg, phys)
        hw, hd = self.layout.size[0] / 2, self.layout.size[1] / 2
        pos = jnp.clip(xy, jnp.array([-hw, -hd]), jnp.array([hw, hd]))
        carrying = (state.carried >= 0).astype(jnp.float32)
        carry = state.carried[:, None] == jnp.arange(S)[None, :]
        creq = any_along(carry & state.requested[None, :], 1).astype(jnp.float32)
        parts = [jnp.stack([pos[:, 0], pos[:, 1], cos, sin, fwd, wz, carrying, creq], -1)]
        rel_st, _ = relative(xy, cos, sin, jnp.asarray(self.layout.stations))
        parts.append(rel_st.reshape(n, -1))

        at, occupied = self._placement(state)
        req_slot = any_along(at & state.requested[:, None], 0)
        if cfg.state_slots:
            parts += self._slots(xy, cos, sin, carrying, occupied, req_slot)
        if cfg.agent_id_obs:
            parts.append(jnp.eye(n, dtype=jnp.float32))
        if self.lidar is not None:
            parts.append(phys.lidar)
        obs = clipped_concat(parts, self.obs_low, self.obs_high)

        robots = jnp.concatenate(
            [pos, cos[:, None], sin[:, None], vel, wz[:, None], carrying[:, None], creq[:, None]],
            -1,
        )
        gs = jnp.concatenate(
            [robots.reshape(-1), occupied.astype(jnp.float32), req_slot.astype(jnp.float32)]
        )
        return obs.astype(jnp.float32), gs.astype(jnp.float32)

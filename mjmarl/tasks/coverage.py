"""Coverage: a drone swarm visits targets, avoids hazards that kill, may communicate.

``n_agents`` holonomic drones fly at ``cruise_altitude`` over a walled arena
with ``n_targets`` targets and ``n_hazards`` hazard zones on the floor.  A
target is **covered** when ``agents_per_target`` live drones are within
``cover_radius`` (horizontal distance) of it *at the same time*; it then stays
covered (its marker turns green).  A drone that flies over a hazard (within
``hazard_radius``) **dies**: it is terminated, falls out of the arena, its
observation is zeroed, its reward is 0 and its actions are ignored until the
env resets.

Targets and hazards are unknown until a drone comes within ``sight`` of them;
each drone remembers what it has seen (and the covered state it last saw).

**Communication** (``comm``):

- ``"none"``: a drone knows only what it has seen itself.
- ``"covered"``: the swarm shares its set of covered targets: every drone knows
  the position and covered state of every covered target.
- ``"positions"``: also the positions of all live teammates: teammate slots are
  filled beyond ``sight`` too, with positions rounded to ``comm_resolution``
  metres (0 = exact); teammates within sight are always exact.

The layout is the same at every level; the levels change only the *content* of
the target slots, the ``known covered`` fraction and the teammate slots.

**Actions**: ``action_mode="velocity"``: ``Box(2)`` = (vx, vy) in m/s, clipped
to ``max_speed``.  ``"discrete"``: ``Discrete(5)`` = no-op, north (+y), south,
east (+x), west, each at ``max_speed`` for one control step.

**Observations** (per drone, float32, in order):

==============================  ======  =========================================
slice                           size    content
==============================  ======  =========================================
own                             5       x, y (m), vx, vy (m/s, clipped to +-2
                                        max_speed), known covered fraction
targets (``obs_targets`` slots) 4 each  offset x, y (world frame, m), covered
                                        (as known), mask; known targets only,
                                        uncovered ones first, nearest first
hazards (``obs_hazards``)       3 each  offset x, y, mask (known hazards, nearest)
teammates (``obs_agents``)      3 each  offset x, y, mask (live teammates within
                                        sight; all live ones with comm=positions)
agent id (``agent_id_obs``)     N       one-hot
lidar (``lidar_rays`` R)        R       ranges / ``lidar_range`` (1 = nothing
                                        within range), ray 0 first (angles:
                                        :mod:`mjmarl.sensors.lidar`; a drone
                                        faces world +x)
lidar classes                   R       with ``lidar_classes``: what each ray
                                        hit, 0 nothing, 1 wall, 2 drone
==============================  ======  =========================================

A dead drone's observation (the state vector) is all zeros; with a camera its
images are still rendered, from where it fell (its ``terminated`` flag says it is
dead; the SB3 VecEnv zeroes them after the death step).  With ``obs="sensors"`` the target,
hazard and teammate slots are left out (own state, agent id and lidar); with
``obs="state+sensors"`` every slice is there.  The lidar lies in the drone's
flight plane: it sees the walls (``cruise_altitude + 0.6`` m tall) and the other
live drones, not the floor markers.

**Global state**: per drone x, y, vx, vy, alive (5 N), per target x, y,
covered (3 T), per hazard x, y (2 H).

**Rewards** (terms in ``info["reward_terms"]``): ``cover``: +1 per newly
covered target to every live drone (``cover_reward="shared"``) or split evenly
among the drones covering it (``"split"``); ``death``: ``-death_penalty`` on the
step a drone dies; ``step_penalty``: ``-step_penalty`` per live drone per step.

**Episode end**: every drone is terminated when all targets are covered or all
drones are dead; truncated after ``max_steps``.

With ``camera`` on (``SensorConfig``), observations are dicts: the observation vector above as
``"state"`` and each agent's camera images (:mod:`mjmarl.sensors.camera`;
segmentation classes: the lidar's, then 3 target, 4 covered, 5 hazard).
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
from mjmarl.scene.robots import DRONE_CAMERA, DRONE_PARK_Z, DroneIds, drone_spec
from mjmarl.tasks.base import (
    ArenaConfig,
    CommonConfig,
    Phys,
    Progress,
    SensorConfig,
    SpawnGrid,
    Task,
    Update,
    add_cameras,
    clipped_concat,
    make_camera,
    make_lidar,
    mocap_ids,
    nearest_index,
    nearest_scored,
    offset_slots,
    scene_spec,
    sq_dist,
    zero_ctrl,
)
from mjmarl.tasks.visual import Visual, disc
from mjmarl.util.arrays import any_along, array_namespace, clip, set_last, sum_along

_DRONE_COLOURS = [
    (0.20, 0.50, 0.95, 0.6),
    (0.95, 0.55, 0.10, 0.6),
    (0.20, 0.75, 0.30, 0.6),
    (0.65, 0.30, 0.85, 0.6),
]
TARGET_RGBA = (0.95, 0.6, 0.1, 1)
COVERED_RGBA = (0.15, 0.8, 0.25, 1)
HAZARD_RGBA = (0.25, 0.05, 0.3, 1)
DEAD_RGBA = (0.05, 0.05, 0.05, 1)


@dataclasses.dataclass(frozen=True)
class CoverageConfig(CommonConfig, ArenaConfig, SensorConfig):
    """Configuration of the coverage task (all fields validated)."""

    arena_size: tuple[float, float] = field(
        (5.0, 5.0), "Arena (width, depth) in metres, walls around it.", gt=0.5
    )
    n_targets: int = field(6, "Number of targets on the floor.", ge=1, le=128)
    agents_per_target: int = field(
        1, "Drones needed within cover_radius at the same time to cover a target.", ge=1
    )
    cover_radius: float = field(0.5, "Horizontal distance (m) at which a drone covers.", gt=0.0)
    n_hazards: int = field(0, "Number of hazard zones; a drone over one dies.", ge=0, le=64)
    hazard_radius: float = field(0.25, "Radius (m) of a hazard zone.", gt=0.0)
    sight: float = field(
        1.5, "Radius (m) within which targets, hazards, teammates are seen.", gt=0.0
    )
    comm: str = field("none", "Communication level.", choices=("none", "covered", "positions"))
    comm_resolution: float = field(
        0.0, "Grid (m) to which communicated teammate positions are rounded; 0 = exact.", ge=0.0
    )
    cover_reward: str = field(
        "shared",
        "+1 per covered target to every live drone, or split among the coverers.",
        choices=("shared", "split"),
    )
    death_penalty: float = field(1.0, "Subtracted from a drone's reward when it dies.", ge=0.0)
    step_penalty: float = field(0.0, "Subtracted from every live drone each step.", ge=0.0)
    action_mode: str = field(
        "velocity",
        "(vx, vy) velocity commands or Discrete(5) compass moves.",
        choices=("velocity", "discrete"),
    )
    max_speed: float = field(1.0, "Horizontal speed limit in m/s.", gt=0.0, le=5.0)
    cruise_altitude: float = field(1.0, "Flight altitude (m) held by the drones.", gt=0.3, le=3.0)
    obs_targets: int = field(4, "Target slots in each observation.", ge=0)
    obs_hazards: int = field(2, "Hazard slots in each observation.", ge=0)
    obs_agents: int = field(3, "Teammate slots in each observation.", ge=0)

    def validate(self) -> None:
        self.validate_sensors()
        if self.agents_per_target > self.n_agents:
            raise ValueError(
                f"CoverageConfig.agents_per_target={self.agents_per_target} > n_agents="
                f"{self.n_agents}: no target could ever be covered"
            )
        grid = SpawnGrid.make(self.arena_size, self.spawn_clearance)
        need = self.n_agents + self.n_targets + self.n_hazards
        if need > grid.size:
            raise ValueError(
                f"CoverageConfig: {self.n_agents} drones + {self.n_targets} targets + "
                f"{self.n_hazards} hazards need {need} spawn cells but arena_size="
                f"{self.arena_size} with spawn_clearance={self.spawn_clearance} fits only "
                f"{grid.size}"
            )
        spacing = self.spawn_clearance - 2 * grid.jitter
        if self.n_hazards and self.hazard_radius >= spacing:
            raise ValueError(
                f"CoverageConfig.hazard_radius={self.hazard_radius} >= the guaranteed spacing "
                f"{spacing:.2f} m of spawns: hazards and drone spawns would overlap; raise "
                "spawn_clearance or shrink hazard_radius"
            )


class CoverageState(NamedTuple):
    """Task arrays of one coverage env."""

    target_xy: jax.Array  # (T, 2)
    covered: jax.Array  # (T,) bool
    hazard_xy: jax.Array  # (H, 2)
    alive: jax.Array  # (N,) bool
    seen_target: jax.Array  # (N, T) bool: position known
    known_covered: jax.Array  # (N, T) bool: known to be covered
    seen_hazard: jax.Array  # (N, H) bool


class Coverage(Task):
    """Drone coverage with hazards and communication levels (see module docs)."""

    name = "coverage"
    Config = CoverageConfig
    description = "drone swarm covers targets (k at a time), avoids hazards, communicates"
    event_text = {
        "covered": (("target",), "target {0} covered"),
        "died": (("agent",), "{agent} died"),
    }
    scripted_policy = "mjmarl.baselines.coverage:CoveragePolicy"
    agent_prefix = "drone"

    def progress(self) -> Progress:
        """Complete when every target is covered; ``deaths`` counts lost drones."""
        t = self.cfg.n_targets
        return Progress("covered", t, {"covered_fraction": ("covered", t), "deaths": ("died", 1)})

    def max_return(self) -> float:
        """``n_targets * n_agents`` (``cover_reward="shared"``, no drone lost) or
        ``n_targets`` (``"split"``)."""
        per = self.cfg.n_agents if self.cfg.cover_reward == "shared" else 1
        return float(self.cfg.n_targets * per)

    def __init__(self, cfg: CoverageConfig):
        self.cfg = cfg
        n = cfg.n_agents
        self.n_agents = n
        slots = cfg.state_slots
        self.k_t = min(cfg.obs_targets, cfg.n_targets) if slots else 0
        self.k_h = min(cfg.obs_hazards, cfg.n_hazards) if slots else 0
        self.k_a = min(cfg.obs_agents, n - 1) if slots else 0
        self.grid = SpawnGrid.make(cfg.arena_size, cfg.spawn_clearance)
        self.model = self._build()
        self.drones = DroneIds.resolve(self.model, [f"drone{i}/" for i in range(n)])
        seen = [
            ("wall", self.geom_ids(WALL_GEOMS)),
            ("drone", self.geom_ids([f"drone{i}/hull" for i in range(n)])),
        ]
        self.lidar = make_lidar(cfg, self.model, self.drones.body, seen)
        markers = [
            (kind, self.geom_ids([f"{kind}{j}/disc" for j in range(count)]))
            for kind, count in (
                ("target", cfg.n_targets),
                ("covered", cfg.n_targets),
                ("hazard", cfg.n_hazards),
            )
        ]
        self.camera = make_camera(cfg, self.model, n, seen + markers)

        def mids(prefix, count):
            return mocap_ids(self.model, [f"{prefix}{j}/marker" for j in range(count)])

        self.target_mocap = mids("target", cfg.n_targets)
        self.covered_mocap = mids("covered", cfg.n_targets)
        self.hazard_mocap = mids("hazard", cfg.n_hazards)
        self.nmocap = int(self.model.nmocap)
        self.qpos0 = np.asarray(self.model.qpos0, np.float32)
        if cfg.action_mode == "discrete":
            v = cfg.max_speed
            self.discrete_table = np.array([[0, 0], [0, v], [0, -v], [v, 0], [-v, 0]], np.float32)
        self.act_dim = 2
        self.action_low = np.full(2, -cfg.max_speed, np.float32)
        self.action_high = np.full(2, cfg.max_speed, np.float32)
        self._bounds()

    def _build(self) -> mujoco.MjModel:
        cfg = self.cfg
        spec = scene_spec(cfg, cfg.arena_size, wall_height=cfg.cruise_altitude + 0.6)
        for i in range(cfg.n_agents):
            rgba = _DRONE_COLOURS[i % len(_DRONE_COLOURS)]
            attach(spec, drone_spec(cfg.max_speed, cfg.cruise_altitude, rgba), f"drone{i}/")
        add_cameras(spec, cfg, [f"drone{i}/base" for i in range(cfg.n_agents)], DRONE_CAMERA)
        marker = load_part("marker")
        for prefix, count, radius, rgba in (
            ("target", cfg.n_targets, cfg.cover_radius * 0.4, TARGET_RGBA),
            ("covered", cfg.n_targets, cfg.cover_radius * 0.45, COVERED_RGBA),
            ("hazard", cfg.n_hazards, cfg.hazard_radius, HAZARD_RGBA),
        ):
            for j in range(count):
                attach(spec, marker, f"{prefix}{j}/", (0.0, 0.0, PARK_Z))
                geom = spec.geom(f"{prefix}{j}/disc")
                geom.size = [radius, 0.005 if prefix != "covered" else 0.007, 0]
                geom.rgba = rgba
        return spec.compile()

    def _bounds(self) -> None:
        cfg = self.cfg
        hw, hd = cfg.arena_size[0] / 2, cfg.arena_size[1] / 2
        v2 = 2 * cfg.max_speed
        W, D = 2 * hw, 2 * hd
        lo = [-hw, -hd, -v2, -v2, 0] + [-W, -D, 0, 0] * self.k_t + [-W, -D, 0] * self.k_h
        hi = [hw, hd, v2, v2, 1] + [W, D, 1, 1] * self.k_t + [W, D, 1] * self.k_h
        lo += [-W, -D, 0] * self.k_a
        hi += [W, D, 1] * self.k_a
        if cfg.agent_id_obs:
            lo += [0] * self.n_agents
            hi += [1] * self.n_agents
        if self.lidar is not None:
            lo += list(self.lidar.low)
            hi += list(self.lidar.high)
        self.obs_low, self.obs_high = np.array(lo, np.float32), np.array(hi, np.float32)
        n, t, h = cfg.n_agents, cfg.n_targets, cfg.n_hazards
        self.state_low = np.array(
            [-hw, -hd, -v2, -v2, 0] * n + [-hw, -hd, 0] * t + [-hw, -hd] * h, np.float32
        )
        self.state_high = np.array(
            [hw, hd, v2, v2, 1] * n + [hw, hd, 1] * t + [hw, hd] * h, np.float32
        )

    # ------------------------------------------------------------ logic
    def init(self, key):
        cfg = self.cfg
        n, t, h = cfg.n_agents, cfg.n_targets, cfg.n_hazards
        xy = self.grid.sample(key, n + t + h)
        z = jnp.full((n, 1), cfg.cruise_altitude)
        qpos = self.drones.write_position(jnp.asarray(self.qpos0), jnp.concatenate([xy[:n], z], -1))
        state = CoverageState(
            target_xy=xy[n : n + t],
            covered=jnp.zeros((t,), bool),
            hazard_xy=xy[n + t :],
            alive=jnp.ones((n,), bool),
            seen_target=jnp.zeros((n, t), bool),
            known_covered=jnp.zeros((n, t), bool),
            seen_hazard=jnp.zeros((n, h), bool),
        )
        state = self._perceive(state, xy[:n])
        return state, qpos, self._mocap(state)

    def _perceive(self, state: CoverageState, xy) -> CoverageState:
        """Update the drones' memories from what they see now (and share, per comm)."""
        cfg = self.cfg
        s2 = cfg.sight**2
        alive = state.alive[:, None]
        d2t = sq_dist(xy, state.target_xy)
        see_t = alive & (d2t <= s2)
        seen_t = state.seen_target | see_t
        known = jnp.where(see_t, state.covered[None, :], state.known_covered)
        if cfg.comm != "none":
            seen_t = seen_t | state.covered[None, :]
            known = known | state.covered[None, :]
        d2h = sq_dist(xy, state.hazard_xy)
        seen_h = state.seen_hazard | (alive & (d2h <= s2))
        return state._replace(seen_target=seen_t, known_covered=known, seen_hazard=seen_h)

    def _mocap(self, state: CoverageState):
        t = self.cfg.n_targets
        # parked markers wait under the middle of the floor, out of every camera's view
        park = jnp.stack([jnp.zeros(t), jnp.zeros(t), jnp.full(t, PARK_Z)], -1)
        ground = jnp.concatenate([state.target_xy, jnp.full((t, 1), 0.005)], -1)
        covered = jnp.where(state.covered[:, None], ground + jnp.array([0, 0, 0.004]), park)
        hz = jnp.concatenate([state.hazard_xy, jnp.full((self.cfg.n_hazards, 1), 0.005)], -1)
        pos = jnp.zeros((self.nmocap, 3), jnp.float32)
        f = pos.dtype  # (under jax_enable_x64 the constants above are float64)
        pos = pos.at[self.target_mocap].set(ground.astype(f))
        pos = pos.at[self.covered_mocap].set(covered.astype(f))
        return pos.at[self.hazard_mocap].set(hz.astype(f))

    def act(self, state: CoverageState, action):
        xp = array_namespace(action)
        vmax = np.float32(self.cfg.max_speed)
        alive = state.alive
        v = clip(action, -vmax, vmax) * alive[..., None]  # (..., N, 2)
        z = xp.where(alive, np.float32(self.cfg.cruise_altitude), np.float32(DRONE_PARK_Z))
        ctrl = set_last(zero_ctrl(self.model, action), self.drones.ctrl[:, :2], v)
        return set_last(ctrl, self.drones.ctrl[:, 2], z)

    def update(self, state: CoverageState, action, phys: Phys) -> Update:
        cfg = self.cfg
        xy = self.drones.position(phys.qpos)[:, :2]
        was_alive = state.alive
        d2h = sq_dist(xy, state.hazard_xy)
        died = was_alive & any_along(d2h < cfg.hazard_radius**2, 1)
        alive = was_alive & ~died
        d2t = sq_dist(xy, state.target_xy)
        near = alive[:, None] & (d2t <= cfg.cover_radius**2)  # (N, T)
        count = sum_along(near, 0)
        new = ~state.covered & (count >= cfg.agents_per_target)
        covered = state.covered | new
        if cfg.cover_reward == "shared":
            cover = jnp.sum(new).astype(jnp.float32) * alive
        else:
            share = jnp.where(new, 1.0 / jnp.maximum(count, 1), 0.0)
            cover = sum_along(near * share[None, :], 1)
        known = state.known_covered | (near & new[None, :])
        state = state._replace(covered=covered, alive=alive, known_covered=known)
        state = self._perceive(state, xy)
        terms = {
            "cover": cover.astype(jnp.float32),
            "death": jnp.where(died, -cfg.death_penalty, 0.0).astype(jnp.float32),
            "step_penalty": jnp.where(was_alive, -cfg.step_penalty, 0.0).astype(jnp.float32),
        }
        done = jnp.all(covered) | ~jnp.any(alive)
        terminated = ~alive | done
        events = {"covered": new, "died": died}
        return Update(state, terms, events, terminated, self._mocap(state))

    @property
    def agent_bodies(self) -> np.ndarray:
        return self.drones.body

    def visual(self, state: CoverageState, qpos) -> Visual:
        """Targets show as discs (a larger green one once covered, by the mocap markers);
        hazards red; a dead drone leaves a dark disc on the floor where it fell."""
        xy = np.asarray(self.drones.position(np.asarray(qpos)))[:, :2]
        markers = tuple(
            disc(f"drone{i}/dead", xy[i], 0.012, 0.12, DEAD_RGBA, not ok)
            for i, ok in enumerate(state.alive)
        )
        return Visual(self.model.geom_rgba.copy(), markers)

    def observe(self, state: CoverageState, phys: Phys):
        cfg = self.cfg
        n, t = cfg.n_agents, cfg.n_targets
        p = self.drones.position(phys.qpos)
        xy = p[:, :2]
        v = jnp.clip(self.drones.velocity(phys.qvel)[:, :2], -2 * cfg.max_speed, 2 * cfg.max_speed)
        hw, hd = cfg.arena_size[0] / 2, cfg.arena_size[1] / 2
        pos = jnp.clip(xy, jnp.array([-hw, -hd]), jnp.array([hw, hd]))
        frac = jnp.sum(state.known_covered, axis=1, dtype=jnp.float32) / t
        parts = [jnp.concatenate([pos, v, frac[:, None]], -1)]

        if cfg.state_slots:
            # select the nearest entities first, then build the features of the k picked
            # ones only (not of all M, which cost more than the selection at 64 drones)
            def picked(picked_xy, ok, *flags):
                return offset_slots(xy, picked_xy, ok, *flags)

            # uncovered targets rank first: a known-covered one's score is offset by
            # more than the arena's squared diagonal (drones and targets stay inside
            # the walls), so the picked scores also tell which picked targets are
            # known to be covered.  Gathering those flags instead cost 11 % of the
            # task logic of coverage-64ag at B = 1024.
            d2t = sq_dist(xy, state.target_xy)
            diag2 = 4.0 * (hw * hw + hd * hd)
            big = diag2 + 1.0
            kc = state.known_covered.astype(jnp.float32)
            idx, ok, score = nearest_scored(d2t + big * kc, state.seen_target, self.k_t)
            parts.append(
                picked(state.target_xy[idx], ok, (score > diag2 + 0.5).astype(jnp.float32))
            )

            d2h = sq_dist(xy, state.hazard_xy)
            idx, ok = nearest_index(d2h, state.seen_hazard, self.k_h)
            parts.append(picked(state.hazard_xy[idx], ok))

            d2a = sq_dist(xy, xy)
            within = d2a <= cfg.sight**2
            vis = state.alive[None, :] & ~jnp.eye(n, dtype=bool)
            if cfg.comm != "positions":
                vis = vis & within
            idx, ok = nearest_index(d2a, vis, self.k_a)
            mates_xy = xy[idx]
            if cfg.comm == "positions" and cfg.comm_resolution > 0:
                # drones out of sight are known by their coarse (rounded) positions
                r = cfg.comm_resolution
                seen = jnp.take_along_axis(within, idx, -1)[..., None]
                mates_xy = jnp.where(seen, mates_xy, jnp.round(mates_xy / r) * r)
            parts.append(picked(mates_xy, ok))
        if cfg.agent_id_obs:
            parts.append(jnp.eye(n, dtype=jnp.float32))
        if self.lidar is not None:
            parts.append(phys.lidar)
        obs = clipped_concat(parts, self.obs_low, self.obs_high, state.alive[:, None])

        drones = jnp.concatenate([pos, v, state.alive[:, None].astype(jnp.float32)], -1)
        targets = jnp.concatenate([state.target_xy, state.covered[:, None].astype(jnp.float32)], -1)
        gs = jnp.concatenate([drones.reshape(-1), targets.reshape(-1), state.hazard_xy.reshape(-1)])
        return obs, gs.astype(jnp.float32)

"""Rendezvous: ground robots are rewarded for meeting at a random point.

A task written outside the package, as a user would (docs/adding-a-task.md walks
through it; tests/tasks/test_plugin_task.py runs it through every tool).  Each episode
draws a meeting point; the team is rewarded for approaching it, and every robot
gets ``meet_bonus`` on the step all of them are within ``meet_radius`` of it,
which ends the episode.

Actions: ``Box(2)`` motion (``unicycle`` or ``wheels``, see mjmarl.scene.robots).
Observations: own x, y, cos, sin, forward speed, yaw rate; the point in the
robot's frame; the nearest teammates in the robot's frame (x, y, mask); an
optional one-hot id.  Reward terms: ``approach`` (the fraction of the robot's
start distance it closed this step, times ``approach_reward``) and ``meet``.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjmarl.config import field
from mjmarl.scene.arena import PARK_Z, attach, load_part
from mjmarl.scene.robots import make_robot
from mjmarl.tasks import Phys, Progress, Task
from mjmarl.tasks.base import (
    ArenaConfig,
    GroundConfig,
    SpawnGrid,
    Update,
    ground_action_bounds,
    mocap_ids,
    nearest,
    relative,
    scene_spec,
    zero_ctrl,
)
from mjmarl.tasks.visual import Visual, disc

POINT_RGBA = (0.95, 0.8, 0.1, 1.0)
MET_RGBA = (0.2, 0.8, 0.3, 1.0)


@dataclasses.dataclass(frozen=True)
class RendezvousConfig(GroundConfig, ArenaConfig):
    """Configuration of the rendezvous task."""

    n_agents: int = field(3, "Number of robots.", ge=2, le=8)
    max_steps: int = field(200, "Episode length in control steps.", ge=1)
    meet_radius: float = field(0.5, "A robot this close (m) to the point is there.", gt=0.2)
    meet_bonus: float = field(1.0, "Reward of every robot when all of them are there.", ge=0.0)
    approach_reward: float = field(
        1.0, "Reward for closing the whole start distance to the point.", ge=0.0
    )
    obs_agents: int = field(2, "Teammate slots in each observation (nearest first).", ge=0)

    def validate(self) -> None:
        if self.action_mode == "discrete":
            raise ValueError("RendezvousConfig.action_mode: 'unicycle' or 'wheels' only")
        cells = SpawnGrid.make(self.arena_size, self.spawn_clearance).size
        if self.n_agents + 1 > cells:
            raise ValueError(
                f"RendezvousConfig: {self.n_agents} robots + the point need more than the "
                f"{cells} spawn cells of arena_size={self.arena_size}"
            )


class RendezvousState(NamedTuple):
    point: jax.Array  # (2,) the meeting point
    start_dist: jax.Array  # (N,) each robot's distance to it at the start
    last_dist: jax.Array  # (N,) and at the previous step
    there: jax.Array  # (N,) bool: within meet_radius at the previous step


class Rendezvous(Task):
    """N ground robots meet at a random point (see the module docs)."""

    name = "rendezvous"
    Config = RendezvousConfig
    description = "ground robots meet at a random point"
    event_text = {
        "arrived": (("agent",), "{agent} reached the meeting point"),
        "met": ((), "all robots met at the meeting point"),
    }
    scripted_policy = "rendezvous_policy.py:RendezvousPolicy"  # next to this file

    def progress(self) -> Progress:
        n = self.cfg.n_agents
        return Progress("met", 1, {"arrivals_per_agent": ("arrived", n)})

    def max_return(self) -> float:
        return self.cfg.n_agents * (self.cfg.meet_bonus + self.cfg.approach_reward)

    def __init__(self, cfg: RendezvousConfig):
        self.cfg = cfg
        n = self.n_agents = cfg.n_agents
        self.k_agents = min(cfg.obs_agents, n - 1)
        self.grid = SpawnGrid.make(cfg.arena_size, cfg.spawn_clearance)
        spec = scene_spec(cfg, cfg.arena_size)
        for i in range(n):
            robot, self.robot_kind = make_robot(cfg, i)
            attach(spec, robot, f"robot{i}/")
        attach(spec, load_part("marker"), "point/", (0.0, 0.0, PARK_Z))
        spec.geom("point/disc").size = [0.1, 0.005, 0]
        spec.geom("point/disc").rgba = POINT_RGBA
        self.model: mujoco.MjModel = spec.compile()
        prefixes = [f"robot{i}/" for i in range(n)]
        self.robots = self.robot_kind.resolve(self.model, prefixes, cfg.limits)
        self.point_mocap = mocap_ids(self.model, ["point/marker"])
        self.point_geom = self.geom_ids(["point/disc"])
        self.qpos0 = np.asarray(self.model.qpos0, np.float32)
        self.act_dim = 2
        self.action_low, self.action_high = ground_action_bounds(cfg, 0)
        hw, hd = cfg.arena_size[0] / 2, cfg.arena_size[1] / 2
        far = float(np.hypot(*cfg.arena_size))
        v, w = 2 * cfg.max_speed, 2 * cfg.max_yaw_rate
        lo = [-hw, -hd, -1, -1, -v, -w, -far, -far] + [-far, -far, 0] * self.k_agents
        hi = [hw, hd, 1, 1, v, w, far, far] + [far, far, 1] * self.k_agents
        if cfg.agent_id_obs:
            lo, hi = lo + [0] * n, hi + [1] * n
        self.obs_low, self.obs_high = np.array(lo, np.float32), np.array(hi, np.float32)
        self.state_low = np.array([-hw, -hd, -1, -1] * n + [-hw, -hd], np.float32)
        self.state_high = np.array([hw, hd, 1, 1] * n + [hw, hd], np.float32)

    def _mocap(self, point):
        pos = jnp.concatenate([point, jnp.array([0.005])]).astype(jnp.float32)
        return jnp.zeros((self.model.nmocap, 3), jnp.float32).at[self.point_mocap[0]].set(pos)

    def init(self, key):
        n = self.n_agents
        k_pos, k_yaw = jax.random.split(key)
        xy = self.grid.sample(k_pos, n + 1)  # n robots and the point, in distinct cells
        yaw = jax.random.uniform(k_yaw, (n,), minval=-jnp.pi, maxval=jnp.pi)
        point = xy[n]
        dist = jnp.linalg.norm(xy[:n] - point, axis=-1)
        state = RendezvousState(point, dist, dist, dist <= self.cfg.meet_radius)
        qpos = self.robots.write_pose(jnp.asarray(self.qpos0), xy[:n], yaw)
        return state, qpos, self._mocap(point)

    def act(self, state, action):
        return self.robots.command(self.cfg, zero_ctrl(self.model, action), action[..., :2])

    def update(self, state: RendezvousState, action, phys: Phys) -> Update:
        cfg = self.cfg
        xy, _ = self.robots.pose(phys.qpos)
        dist = jnp.linalg.norm(xy - state.point, axis=-1)
        there = dist <= cfg.meet_radius
        met = jnp.all(there)
        closed = (state.last_dist - dist) / jnp.maximum(state.start_dist, 1e-3)
        terms = {
            "approach": (cfg.approach_reward * closed).astype(jnp.float32),
            "meet": jnp.full((self.n_agents,), jnp.where(met, cfg.meet_bonus, 0.0), jnp.float32),
        }
        events = {"arrived": there & ~state.there, "met": met}
        state = state._replace(last_dist=dist, there=there)
        done = jnp.full((self.n_agents,), met)
        return Update(state, terms, events, done, self._mocap(state.point))

    def observe(self, state: RendezvousState, phys: Phys):
        cfg = self.cfg
        n = self.n_agents
        xy, cos, sin, fwd, wz, _ = self.robots.kinematics(cfg, phys)
        point, _ = relative(xy, cos, sin, state.point[None])
        mates, d2 = relative(xy, cos, sin, xy)
        feats = jnp.concatenate([mates, jnp.ones_like(d2)[..., None]], -1)
        slots, _ = nearest(d2, ~jnp.eye(n, dtype=bool), feats, self.k_agents)
        parts = [xy, cos[:, None], sin[:, None], fwd[:, None], wz[:, None], point[:, 0]]
        parts.append(slots.reshape(n, -1))
        if cfg.agent_id_obs:
            parts.append(jnp.eye(n, dtype=jnp.float32))
        obs = jnp.clip(jnp.concatenate(parts, -1), self.obs_low, self.obs_high)
        robots = jnp.concatenate([xy, cos[:, None], sin[:, None]], -1).reshape(-1)
        gs = jnp.clip(jnp.concatenate([robots, state.point]), self.state_low, self.state_high)
        return obs.astype(jnp.float32), gs.astype(jnp.float32)

    def visual(self, state: RendezvousState, qpos) -> Visual:
        """The point turns green when the robots met; a ring under each robot that is there."""
        rgba = self.model.geom_rgba.copy()
        rgba[self.point_geom] = MET_RGBA if state.there.all() else POINT_RGBA
        xy = np.asarray(self.robots.pose(np.asarray(qpos))[0])
        rings = tuple(
            disc(f"robot{i}/there", xy[i], 0.006, 0.2, MET_RGBA, bool(state.there[i]))
            for i in range(self.n_agents)
        )
        return Visual(rgba, rings)

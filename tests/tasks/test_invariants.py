"""Property-based invariants of every task over random valid configs and action sequences.

Hypothesis draws a small valid config of each task (sizes, levels, reward modes, action
modes, robots, comm levels, short episodes so that auto-resets happen) and a sequence of
actions that mixes the task's scripted baseline, uniform actions in the box and extreme
values far outside it (which are clipped, as the engine documents: every step is also
replayed with the clipped actions and must give the same result).  After every step,
for the state the step reached (``info["final_state"]``, before any auto-reset) and for
the returned state, it checks:

* observations and global state: finite and inside their spaces; the global state agrees
  with each agent's own observation and every filled observation slot is a real entity
  (reconstructed from the relative offsets) with the right features, nearest first;
* physics: robots / live drones inside the walls (2 cm tolerance), no two of them closer
  than two collision radii minus 2 cm, no divergence; mocap props where the task says;
* conservation: picking items collected + present = total (present only decreases, the
  collected levels + present levels = ``total_level``); delivery shelves each in exactly
  one place (a slot of its own or one robot), ``request_queue_size`` requests; coverage
  live drones never increase, covered targets never uncover, memories only grow;
* rewards: the documented formulas term by term, and their bounds (picking team reward
  of a step and of an episode <= 1, delivery <= deliveries, coverage <= targets);
* bookkeeping: step counter, truncation, ``done``, returns, auto-reset states.

Each example is one config and two rollouts of B = 2-3 envs: 40 steps of the drawn
mixture, then a longer one in which every agent keeps one source (mostly the baseline,
agent 0 of env 0 seeking items / hazards) so that items are collected, shelves delivered
and returned, drones covered and killed; each test asserts these events happened.  The
number of distinct configs is what costs time (each compiles the env's jitted functions,
3-6 s on 2 cores), so each task gets ``EXAMPLES`` (3) configs, derandomized, without
shrinking (``MJMARL_INVARIANT_EXAMPLES=20`` for a deeper run).
"""

from __future__ import annotations

import os
from collections import Counter

import jax
import mujoco
import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

import mjmarl
from mjmarl.baselines import scripted_policy
from mjmarl.baselines.control import ground_actions
from mjmarl.config import build_config
from mjmarl.engine.registry import get_preset
from mjmarl.scene.arena import PARK_Z
from mjmarl.scene.robots import ROBOT_RADIUS
from mjmarl.tasks import TASKS

B_CHOICES = (2, 3)
WALL_TOL = 0.02  # m beyond the wall's inner face a robot's surface may reach
OVERLAP_TOL = 0.02  # m two collision spheres may interpenetrate
POS_TOL = 1e-3  # m between positions read two ways (float32 vs float64)
F32_MAX = float(np.finfo(np.float32).max)

#: configs per task (each compiles the env: ~3-6 s on 2 cores); raise it for a deeper run,
#: e.g. MJMARL_INVARIANT_EXAMPLES=20 pytest tests/tasks/test_invariants.py
EXAMPLES = int(os.environ.get("MJMARL_INVARIANT_EXAMPLES", "3"))

SETTINGS = settings(
    max_examples=EXAMPLES,
    deadline=None,
    derandomize=True,
    database=None,
    phases=(Phase.explicit, Phase.generate),  # no shrinking: every new config compiles
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)

_ENVS: dict = {}


@pytest.fixture(autouse=True, scope="module")
def _drop_envs():
    """Free this module's envs (and their compiled code) when it is done."""
    yield
    _ENVS.clear()


def batch(preset: str, num_envs: int, overrides: dict):
    """A BatchEnv per distinct config (compiling is what costs time)."""
    k = (preset, num_envs, tuple(sorted(overrides.items())))
    if k not in _ENVS:
        _ENVS[k] = mjmarl.make_batch(preset, num_envs, threads=1, **overrides)
    return _ENVS[k]


# ------------------------------------------------------------------ strategies


def arena(draw, lo=2.5, hi=4.0):
    side = st.sampled_from([x / 4 for x in range(int(lo * 4), int(hi * 4) + 1)])
    return (draw(side), draw(side))


@st.composite
def picking_configs(draw):
    # sampled_from lists start with the values of the first (simplest) example
    n = draw(st.sampled_from([2, 1, 3, 4]))
    max_agent_level = draw(st.integers(1, 3))
    coop = n >= 2 and draw(st.sampled_from([True, False]))
    max_item_level = draw(st.integers(max_agent_level + 1 if coop else 1, 4))
    return dict(
        n_agents=n,
        n_items=draw(st.integers(1, 4)),
        arena_size=arena(draw),
        max_agent_level=max_agent_level,
        max_item_level=max_item_level,
        force_coop=coop,
        reward=draw(st.sampled_from(["individual", "shared"])),
        step_penalty=draw(st.sampled_from([0.0, 0.01])),
        sight=draw(st.sampled_from([1.0, 2.0, 3.0])),
        pick_radius=draw(st.sampled_from([0.3, 0.45, 0.6])),
        obs_items=draw(st.integers(0, 4)),
        obs_agents=draw(st.integers(0, 3)),
        agent_id_obs=draw(st.booleans()),
        action_mode=draw(st.sampled_from(["unicycle", "wheels", "discrete"])),
        robot=draw(st.sampled_from(["planar", "planar", "wheeled"])),
        max_steps=draw(st.integers(15, 50)),
    )


@st.composite
def delivery_configs(draw):
    rows, cols = draw(st.integers(1, 2)), draw(st.integers(1, 2))
    height = draw(st.integers(1, 2))
    shelves = 2 * rows * cols * height
    w = 3 * cols + 1
    h = 1 + rows * (height + 1) + 1
    stations = draw(st.integers(1, min(2, w)))
    free = w * h - shelves - stations
    n = draw(st.integers(1, min(3, free, shelves - 1)))
    queues = [st.integers(1, shelves - n)]
    if 2 * n <= shelves:  # the default queue (n_agents) must leave a shelf to request
        queues.append(st.none())
    queue = draw(st.one_of(*queues))
    return dict(
        n_agents=n,
        shelf_rows=rows,
        shelf_columns=cols,
        column_height=height,
        n_stations=stations,
        request_queue_size=queue,
        reward=draw(st.sampled_from(["two_stage", "individual", "global"])),
        sight=draw(st.sampled_from([1.0, 1.5])),
        obs_slots=draw(st.integers(0, 6)),
        obs_agents=draw(st.integers(0, 2)),
        agent_id_obs=draw(st.booleans()),
        action_mode=draw(st.sampled_from(["unicycle", "wheels", "discrete"])),
        robot=draw(st.sampled_from(["planar", "planar", "wheeled"])),
        max_steps=draw(st.sampled_from([80, 30, 50])),  # a return takes ~50-150 steps
    )


@st.composite
def coverage_configs(draw):
    n = draw(st.integers(1, 4))
    return dict(
        n_agents=n,
        n_targets=draw(st.integers(1, 6)),
        n_hazards=draw(st.sampled_from([2, 1, 3, 0])),
        agents_per_target=draw(st.integers(1, n)),
        arena_size=arena(draw, 3.5, 4.0),
        comm=draw(st.sampled_from(["none", "covered", "positions"])),
        comm_resolution=draw(st.sampled_from([0.0, 0.5])),
        cover_reward=draw(st.sampled_from(["shared", "split"])),
        death_penalty=draw(st.sampled_from([0.0, 1.0])),
        step_penalty=draw(st.sampled_from([0.0, 0.01])),
        sight=draw(st.sampled_from([1.0, 1.5, 3.0])),
        cover_radius=draw(st.sampled_from([0.3, 0.5, 0.8])),
        hazard_radius=draw(st.sampled_from([0.15, 0.25])),
        obs_targets=draw(st.integers(0, 4)),
        obs_hazards=draw(st.integers(0, 2)),
        obs_agents=draw(st.integers(0, 3)),
        agent_id_obs=draw(st.booleans()),
        action_mode=draw(st.sampled_from(["velocity", "discrete"])),
        max_steps=draw(st.integers(15, 50)),
    )


# mixture of action sources per agent and step: (scripted baseline, uniform in the box,
# extreme values outside the box, seek: straight at the nearest hazard / item at full speed)
mixtures = st.sampled_from(
    [(0.6, 0.1, 0.2, 0.1), (0.0, 0.0, 1.0, 0.0), (0.2, 0.3, 0.3, 0.2), (0.0, 0.5, 0.5, 0.0)]
)
#: the second rollout of every example: each agent keeps one source for the whole
#: rollout (agent 0 of env 0 seeks), mostly the baseline, long enough for items to be
#: collected, shelves delivered, drones to die on hazards
FOCUS = {
    "picking": ((0.8, 0.0, 0.1, 0.1), 60),
    "delivery": ((0.9, 0.0, 0.1, 0.0), 100),
    "coverage": ((0.5, 0.0, 0.1, 0.4), 60),
}
FIRST_STEPS = 40  # steps of the first rollout (the drawn mixture)
FIRST_STEPS = 40

# ------------------------------------------------------------------ actions


def extreme(rng, low, high, shape):
    """Values far outside the box: box edges times 1..1e6, up to float32's max, either sign."""
    span = np.maximum(np.abs(low), np.abs(high))
    mag = span * 10.0 ** rng.uniform(0.0, 6.0, shape)
    mag = np.where(rng.random(shape) < 0.1, F32_MAX, mag)
    sign = np.where(rng.random(shape) < 0.5, -1.0, 1.0)
    return (sign * mag).astype(np.float32)


def seek(env, state):
    """Full speed straight at the nearest hazard (drones; else target) or item (robots)."""
    task, ts = env.task, state.task
    q = env.qpos(state)
    if task.name == "coverage":
        xy = q[:, task.drones.qpos[:, :2]]
        goal = np.asarray(ts.hazard_xy if task.cfg.n_hazards else ts.target_xy)
    elif task.name == "picking":
        xy = q[:, task.robots.qpos[:, :2]]
        goal = np.asarray(ts.item_xy)
    else:
        return None
    d = goal[:, None, :, :] - xy[:, :, None, :]  # (B, N, M, 2)
    j = np.argmin(np.sum(d * d, -1), -1)
    d = np.take_along_axis(d, j[..., None, None], 2)[:, :, 0]
    u = d / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-6)
    v = task.cfg.max_speed
    if task.name == "coverage":
        if env.discrete:  # no-op, north, south, east, west
            dirs = np.array([[0, 1], [0, -1], [1, 0], [-1, 0]], np.float64)
            return (1 + np.argmax(u @ dirs.T, -1)).astype(np.int32)
        return (v * u).astype(np.float32)
    if env.discrete:
        return np.full(env.action_shape, 1, np.int32)  # forward
    yaw = np.stack([np.asarray(task.robots.pose(qi)[1]) for qi in q])
    err = np.arctan2(u[..., 1], u[..., 0]) - yaw
    err = np.arctan2(np.sin(err), np.cos(err))
    w = np.clip(4.0 * err, -task.cfg.max_yaw_rate, task.cfg.max_yaw_rate)
    fwd = v * np.clip(np.cos(err), 0.0, 1.0)
    return ground_actions(task.cfg, fwd, w, np.ones(fwd.shape, bool))


def actions(env, rng, policy, state, obs, mix, src=None):
    """One action array, each agent's from one source of ``mix`` (see ``mixtures``),
    drawn anew for every step unless ``src`` (B, N) fixes them."""
    scripted = np.asarray(policy(state, obs))
    if src is None:
        src = rng.choice(4, size=env.action_shape[:2], p=mix)
    sk = seek(env, state)
    sk = scripted if sk is None else np.asarray(sk)
    if env.discrete:
        uniform = rng.integers(0, env.action_space.n, env.action_shape)
        a = np.select([src == 0, src == 3], [scripted, sk], uniform)
        return a.astype(rng.choice([np.int32, np.int64, np.uint8]))
    lo, hi = env.action_space.low, env.action_space.high
    uniform = rng.uniform(lo, hi, env.action_shape).astype(np.float32)
    wild = extreme(rng, lo, hi, env.action_shape)
    s = src[..., None]
    return np.select([s == 0, s == 1, s == 3], [scripted, uniform, sk], wild).astype(np.float32)


# ------------------------------------------------------------------ helpers


def robot_pose(task, qpos):
    """(B, N, 2) positions and (B, N) headings of the ground robots of every env."""
    poses = [task.robots.pose(q) for q in qpos]
    xy = np.stack([np.asarray(p[0], np.float64) for p in poses])
    return xy, np.stack([np.asarray(p[1], np.float64) for p in poses])


def np_tree(x):
    return jax.tree.map(np.asarray, x)


def slices(sizes: list[tuple[str, int]]) -> dict[str, slice]:
    out, o = {}, 0
    for name, n in sizes:
        out[name] = slice(o, o + n)
        o += n
    return out


def eq(actual, desired, err_msg=""):
    """``np.testing.assert_array_equal``, fast when it passes (checked every step)."""
    a, d = np.asarray(actual), np.asarray(desired)
    try:
        ok = np.broadcast_shapes(a.shape, d.shape) == a.shape and bool(np.all(a == d))
    except ValueError:  # shapes that do not broadcast
        ok = False
    if not ok:
        np.testing.assert_array_equal(a, d, err_msg=err_msg)


def close(actual, desired, rtol=1e-7, atol=0.0, err_msg=""):
    """``np.testing.assert_allclose``, fast when it passes (checked every step)."""
    a, d = np.asarray(actual, np.float64), np.asarray(desired, np.float64)
    try:
        ok = np.broadcast_shapes(a.shape, d.shape) == a.shape
        ok = ok and bool(np.all(np.abs(a - d) <= atol + rtol * np.abs(d)))
    except ValueError:
        ok = False
    if not ok:
        np.testing.assert_allclose(a, d, rtol=rtol, atol=atol, err_msg=err_msg)


def check_box(name, x, low, high, where):
    assert np.all(np.isfinite(x)), f"{where}: {name} has non-finite values"
    below, above = x < low, x > high
    if below.any() or above.any():
        idx = np.argwhere(below | above)[0]
        c = idx[-1]
        raise AssertionError(
            f"{where}: {name}[{tuple(idx)}] = {x[tuple(idx)]!r} outside "
            f"[{low[c]}, {high[c]}] of the space"
        )


def to_world(xy, cos, sin, rel):
    """Robot-frame offsets ``rel`` (..., 2) of a robot at ``xy`` heading (cos, sin) -> world."""
    dx = cos * rel[..., 0] - sin * rel[..., 1]
    dy = sin * rel[..., 0] + cos * rel[..., 1]
    return xy + np.stack([dx, dy], -1)


def match(points, cands, ok, tol, what, where):
    """Index of the candidate (``ok``) within ``tol`` of each point; each used once."""
    used = []
    for p in points:
        d = np.linalg.norm(cands - p, axis=-1)
        d = np.where(ok, d, np.inf)
        j = int(np.argmin(d))
        assert d[j] <= tol, (
            f"{where}: {what} slot at {p} matches no entity (nearest {d[j]:.4f} m away)"
        )
        assert j not in used, f"{where}: two {what} slots show entity {j}"
        used.append(j)
    return np.array(used, int)


def count_band(dist, ok, radius, k):
    """Allowed numbers of filled slots: entities within ``radius`` (up to rounding), capped."""
    lo = int(np.sum(ok & (dist <= radius - 1e-4)))
    hi = int(np.sum(ok & (dist <= radius + 1e-4)))
    return min(lo, k), min(hi, k)


def robot_checks(centres, alive, radius, half, where):
    """Collision spheres (B, N, 3) of live agents inside the walls and not interpenetrating.

    Walls are vertical, so a sphere's horizontal centre must stay ``radius`` inside the
    wall's inner face (up to ``WALL_TOL``); two spheres' centres ``2 radius`` apart (up
    to ``OVERLAP_TOL``).
    """
    inner = np.asarray(half) - radius + WALL_TOL
    out = np.abs(centres[..., :2]) > inner
    out &= alive[..., None]
    if out.any():
        b, i, c = np.argwhere(out)[0]
        raise AssertionError(
            f"{where}: env {b} agent {i} centre {centres[b, i]} beyond the wall "
            f"(|{'xy'[c]}| must be <= {inner[c]:.3f} = half-size - radius + {WALL_TOL})"
        )
    n = centres.shape[1]
    if n < 2:
        return
    d = np.linalg.norm(centres[:, :, None, :] - centres[:, None, :, :], axis=-1)
    both = alive[:, :, None] & alive[:, None, :] & ~np.eye(n, dtype=bool)
    close = both & (d < 2 * radius - OVERLAP_TOL)
    if close.any():
        b, i, j = np.argwhere(close)[0]
        raise AssertionError(
            f"{where}: env {b} agents {i} and {j} are {d[b, i, j]:.4f} m apart "
            f"(< 2 x {radius} - {OVERLAP_TOL}): they interpenetrate"
        )


# ------------------------------------------------------------------ per-task checks


class Checker:
    """Checks one (state, obs) pair and one transition of a task; see the module docs."""

    def __init__(self, env):
        self.env = env
        self.task = env.task
        self.cfg = env.task.cfg
        self.n = env.n_agents
        self.B = env.num_envs
        model = self.task.model
        self.nmocap = int(model.nmocap)
        self.sl_mocap = env.physics.sl_mocap
        self.data = mujoco.MjData(model)
        if self.task.name != "coverage":
            self.chassis_geom = np.array(
                [model.geom(f"robot{i}/chassis").id for i in range(self.n)], int
            )

    def chassis(self, state):
        """(B, N, 3) world centres of the robots' collision spheres.

        Not the base's x, y: the wheeled robot's chassis sits 10 cm above its base and
        tilts with it (robots pushing each other pitch by several degrees).
        """
        out = np.empty((self.B, self.n, 3))
        for b in range(self.B):
            self.env.physics.to_mjdata(np.asarray(state.phys), b, self.data)
            out[b] = self.data.geom_xpos[self.chassis_geom]
        return out

    def mocap(self, state):
        return np.asarray(state.phys)[:, self.sl_mocap].reshape(self.B, self.nmocap, 3)

    def state(self, state, obs, where):
        env = self.env
        obs, gs = np.asarray(obs), np.asarray(state.global_state)
        assert obs.shape == (self.B, self.n, self.task.obs_dim), f"{where}: obs {obs.shape}"
        assert obs.dtype == np.float32, f"{where}: obs dtype {obs.dtype}"
        assert gs.shape == (self.B, self.task.state_dim), f"{where}: global state {gs.shape}"
        sp, gsp = env.observation_space, env.global_state_space
        check_box("obs", obs, sp.low, sp.high, where)
        check_box("global_state", gs, gsp.low, gsp.high, where)
        assert sp.contains(obs[0, 0]), f"{where}: obs[0, 0] not in observation_space"
        self.task_state(np_tree(state.task), obs, gs, state, where)

    def transition(self, prev, a, new, obs, r, term, trunc, info, where):
        final = info["final_state"]
        done = np.asarray(info["done"])
        r, term, trunc = np.asarray(r), np.asarray(term), np.asarray(trunc)
        assert not np.asarray(info["diverged"]).any(), f"{where}: physics diverged"
        terms = {k: np.asarray(v) for k, v in info["reward_terms"].items()}
        close(sum(terms.values()), r, atol=1e-6, err_msg=f"{where}: reward != sum of its terms")
        t_prev, t_fin = np.asarray(prev.t), np.asarray(final.t)
        assert np.array_equal(t_fin, t_prev + 1), f"{where}: t {t_prev} -> {t_fin}"
        assert np.array_equal(trunc, t_fin >= self.task.max_steps), f"{where}: truncated {trunc}"
        assert np.array_equal(done, term.all(1) | trunc), f"{where}: done {done}"
        assert np.array_equal(np.asarray(new.t), np.where(done, 0, t_fin)), f"{where}: new t"
        ret = np.asarray(prev.ret) + r
        close(info["episode_return"], ret, atol=1e-5, err_msg=f"{where}: episode_return")
        close(new.ret, np.where(done[:, None], 0.0, ret), atol=1e-5, err_msg=f"{where}: ret")
        keep = ~done  # envs that did not reset: the final observation is the observation
        eq(info["final_obs"][keep], np.asarray(obs)[keep], where)
        eq(info["final_global_state"][keep], np.asarray(new.global_state)[keep], where)
        eq(final.global_state, info["final_global_state"], where)
        self.state(final, info["final_obs"], where + " (final state)")
        self.state(new, obs, where + " (returned state)")
        p, f, nw = np_tree(prev.task), np_tree(final.task), np_tree(new.task)
        ev = {k: np.asarray(v) for k, v in info["events"].items()}
        self.task_transition(p, f, nw, a, r, terms, term, ev, done, where)

    # subclasses: task_state(ts, obs, gs, state, where), task_transition(...)


class PickingChecker(Checker):
    def __init__(self, env):
        super().__init__(env)
        t = self.task
        self.lay = slices([("own", 7), ("items", 4 * t.k_items), ("mates", 6 * t.k_agents)])
        self.collected = np.zeros(self.B, int)
        self.collected_level = np.zeros(self.B)
        self.collect_return = np.zeros(self.B)

    def task_state(self, ts, obs, gs, state, where):
        cfg, task, n, m = self.cfg, self.task, self.n, self.cfg.n_items
        q = self.env.qpos(state)
        xy = q[:, task.robots.qpos[:, :2]]
        robot_checks(
            self.chassis(state),
            np.ones((self.B, n), bool),
            ROBOT_RADIUS,
            np.array(cfg.arena_size) / 2,
            where,
        )
        assert np.all(ts.item_level >= 1), f"{where}: item level < 1"
        assert np.all(ts.item_level <= cfg.max_item_level), f"{where}: item level too high"
        team = ts.agent_level.sum(1)
        assert np.all(ts.item_level <= team[:, None]), f"{where}: item above the team's level"
        if cfg.force_coop:
            top = ts.agent_level.max(1)
            assert np.all(ts.item_level > top[:, None]), f"{where}: force_coop item solo-able"
        close(ts.total_level, ts.item_level.sum(1), err_msg=f"{where}: total_level")
        mocap = self.mocap(state)[:, task.item_mocap]
        here = np.concatenate([ts.item_xy, np.zeros((self.B, m, 1))], -1)
        park = np.broadcast_to([0.0, 0.0, PARK_Z], here.shape)
        close(
            mocap,
            np.where(ts.present[..., None], here, park),
            atol=1e-5,
            err_msg=f"{where}: item mocap bodies not where the task says",
        )
        # global state: robots then items
        gr = gs[:, : 8 * n].reshape(self.B, n, 8)
        gi = gs[:, 8 * n :].reshape(self.B, m, 4)
        close(gi[..., :2], ts.item_xy, atol=1e-6, err_msg=where)
        eq(gi[..., 2], ts.item_level, err_msg=where)
        eq(gi[..., 3], ts.present, err_msg=where)
        own = obs[..., self.lay["own"]]
        for name, o, g in (
            ("x, y", [0, 1], [0, 1]),
            ("cos, sin", [2, 3], [2, 3]),
            ("yaw rate", [5], [6]),
            ("level", [6], [7]),
        ):
            close(
                own[..., o],
                gr[..., g],
                atol=1e-6,
                err_msg=f"{where}: own {name} in obs != global state",
            )
        eq(own[..., 6], ts.agent_level, err_msg=where)
        vmax = 2 * cfg.max_speed
        free = np.all(np.abs(gr[..., 4:6]) < vmax, -1)  # world velocity not clipped
        fwd = gr[..., 4] * gr[..., 2] + gr[..., 5] * gr[..., 3]
        close(
            np.where(free, own[..., 4], 0),
            np.where(free, np.clip(fwd, -vmax, vmax), 0),
            atol=1e-4,
            err_msg=f"{where}: forward speed != velocity . heading",
        )
        xy32 = xy.astype(np.float32)
        yaw = robot_pose(task, q)[1]
        c, s = np.cos(yaw), np.sin(yaw)
        close(own[..., 2], c, atol=1e-5, err_msg=f"{where}: cos yaw")
        close(own[..., 3], s, atol=1e-5, err_msg=f"{where}: sin yaw")
        ki, ka = task.k_items, task.k_agents
        for b in range(self.B):
            for i in range(n):
                w = f"{where}: env {b} robot {i}"
                items = obs[b, i, self.lay["items"]].reshape(ki, 4)
                k = self._slots(
                    items,
                    3,
                    xy32[b, i],
                    c[b, i],
                    s[b, i],
                    ts.item_xy[b],
                    ts.present[b],
                    ki,
                    "item",
                    w,
                )
                if k is not None and len(k):
                    eq(items[: len(k), 2], ts.item_level[b, k], w)
                mates = obs[b, i, self.lay["mates"]].reshape(ka, 6)
                others = np.arange(n) != i
                k = self._slots(
                    mates, 5, xy32[b, i], c[b, i], s[b, i], xy32[b], others, ka, "teammate", w
                )
                if k is not None and len(k):
                    eq(mates[: len(k), 4], ts.agent_level[b, k], w)
                    dyaw = yaw[b, k] - yaw[b, i]
                    close(
                        mates[: len(k), 2],
                        np.cos(dyaw),
                        atol=1e-4,
                        err_msg=f"{w}: relative heading cos",
                    )
                    close(
                        mates[: len(k), 3],
                        np.sin(dyaw),
                        atol=1e-4,
                        err_msg=f"{w}: relative heading sin",
                    )
        if cfg.agent_id_obs:
            eq(
                obs[..., -n:],
                np.broadcast_to(np.eye(n), obs.shape[:2] + (n,)),
                err_msg=f"{where}: agent id one-hot",
            )

    def _slots(self, slots, mask_col, xy, c, s, cands, ok, k, what, where):
        if k == 0:
            return None
        mask = slots[:, mask_col]
        filled = int(mask.sum())
        assert np.all((mask == 0) | (mask == 1)), f"{where}: {what} mask {mask}"
        assert np.all(mask[:filled] == 1), f"{where}: {what} slots not filled first: {mask}"
        assert np.all(slots[filled:] == 0), f"{where}: empty {what} slots not zero"
        dist = np.linalg.norm(cands - xy, axis=-1)
        lo, hi = count_band(dist, ok, self.cfg.sight, k)
        assert lo <= filled <= hi, (
            f"{where}: {filled} {what} slots filled, expected {lo}..{hi} (entities in sight)"
        )
        rel = slots[:filled, :2]
        world = to_world(xy, c, s, rel)
        ids = match(world, cands, ok, POS_TOL, what, where)
        d = dist[ids]
        assert np.all(np.diff(d) >= -1e-4), f"{where}: {what} slots not nearest first: {d}"
        return ids

    def task_transition(self, p, f, nw, a, r, terms, term, ev, done, where):
        cfg, m = self.cfg, self.cfg.n_items
        for name in ("item_xy", "item_level", "agent_level", "total_level"):
            eq(getattr(f, name), getattr(p, name), err_msg=f"{where}: {name} changed in a step")
        assert np.all(~f.present | p.present), f"{where}: an item came back within an episode"
        col, who = ev["collected"], ev["collectors"]
        eq(col, p.present & ~f.present, err_msg=f"{where}: collected events != items gone")
        assert np.all(~who | col[:, None, :]), f"{where}: collector of an item not collected"
        if self.env.discrete:
            pick = np.asarray(a) == 5
        else:
            pick = np.asarray(a)[..., 2] > 0
        assert np.all(~who | pick[..., None]), f"{where}: a robot that did not pick collected"
        lv = p.agent_level.astype(np.float64)
        lsum = np.sum(who * lv[..., None], axis=1)  # (B, M)
        assert np.all(~col | (lsum >= p.item_level)), f"{where}: collected below its level"
        assert np.all(who.sum(2) <= 1), f"{where}: a robot collected two items in one step"
        share = np.where(col, p.item_level / np.maximum(lsum, 1), 0.0) / p.total_level[:, None]
        expect = np.sum(who * share[:, None, :], axis=2) * lv
        team = np.sum(col * p.item_level, 1) / p.total_level
        close(expect.sum(1), team, rtol=1e-6, atol=1e-7, err_msg=where)
        if cfg.reward == "shared":
            expect = np.repeat(team[:, None], self.n, 1)
        close(
            terms["collect"],
            expect,
            rtol=1e-5,
            atol=1e-7,
            err_msg=f"{where}: collect reward != LBF formula",
        )
        close(terms["step_penalty"], -cfg.step_penalty, err_msg=where)
        assert np.all(terms["collect"] >= 0), f"{where}: negative collect reward"
        assert np.all(team <= 1 + 1e-6), f"{where}: team reward of a step {team} > 1"
        assert np.all(r <= 1 + 1e-6), f"{where}: a reward above 1: {r}"
        assert np.all(r >= -cfg.step_penalty - 1e-7), f"{where}: reward below -step_penalty"
        all_gone = ~f.present.any(1)
        eq(
            term,
            np.repeat(all_gone[:, None], self.n, 1),
            err_msg=f"{where}: terminated != all items collected",
        )
        # episode accounting: collected + present = total (count and level)
        self.collected += col.sum(1)
        self.collected_level += np.sum(col * p.item_level, 1)
        self.collect_return += team
        eq(self.collected + f.present.sum(1), m, err_msg=f"{where}: collected + present != n_items")
        close(
            self.collected_level + np.sum(f.present * f.item_level, 1),
            f.total_level,
            err_msg=f"{where}: collected + present levels != total_level",
        )
        assert np.all(self.collect_return <= 1 + 1e-5), (
            f"{where}: team collect return of the episode {self.collect_return} > 1"
        )
        # new episodes
        assert np.all(nw.present[done]), f"{where}: a new episode starts with items missing"
        self.collected[done] = 0
        self.collected_level[done] = 0
        self.collect_return[done] = 0


class DeliveryChecker(Checker):
    def __init__(self, env):
        super().__init__(env)
        t = self.task
        g = len(t.layout.stations)
        self.lay = slices(
            [("own", 8), ("stations", 2 * g), ("slots", 5 * t.k_s), ("mates", 6 * t.k_a)]
        )

    def task_state(self, ts, obs, gs, state, where):
        cfg, task, n, S, B = self.cfg, self.task, self.n, self.task.n_slots, self.B
        q = self.env.qpos(state)
        xy = q[:, task.robots.qpos[:, :2]]
        robot_checks(
            self.chassis(state),
            np.ones((B, n), bool),
            ROBOT_RADIUS,
            np.array(task.layout.size) / 2,
            where,
        )
        slot, carried = ts.shelf_slot, ts.carried
        assert np.all((slot >= -1) & (slot < S)), f"{where}: shelf_slot out of range {slot}"
        assert np.all((carried >= -1) & (carried < S)), f"{where}: carried out of range"
        for b in range(B):
            w = f"{where}: env {b}"
            stored = slot[b][slot[b] >= 0]
            assert len(np.unique(stored)) == len(stored), f"{w}: two shelves on one slot {slot[b]}"
            held = carried[b][carried[b] >= 0]
            assert len(np.unique(held)) == len(held), f"{w}: two robots carry one shelf"
            eq(
                np.sort(held),
                np.flatnonzero(slot[b] == -1),
                err_msg=f"{w}: carried shelves != shelves off their slots (shelf_slot == -1)",
            )
            assert len(stored) + len(held) == S, f"{w}: shelves not conserved"
        assert np.all(ts.requested.sum(1) == cfg.queue), (
            f"{where}: {ts.requested.sum(1)} requests, expected {cfg.queue}"
        )
        assert np.all(~ts.delivered | (slot == -1)), f"{where}: a delivered shelf is stored"
        # mocap: stored shelves at their slot, carried ones above their robot
        mocap = self.mocap(state)[:, task.shelf_mocap]
        slots_xy = task.layout.slots
        stored = slot >= 0
        want = np.concatenate([slots_xy[np.maximum(slot, 0)], np.zeros((B, S, 1))], -1)
        for b, i in zip(*np.nonzero(carried >= 0), strict=True):
            want[b, carried[b, i]] = [*xy[b, i], task.carry_z]
        bad = np.any(np.abs(mocap - want) > np.where(stored, 1e-5, POS_TOL)[..., None], -1)
        if bad.any():
            b, j = np.argwhere(bad)[0]
            raise AssertionError(
                f"{where}: env {b} shelf {j} ({'stored' if stored[b, j] else 'carried'}) "
                f"mocap at {mocap[b, j]}, expected {want[b, j]} (its slot or above its robot)"
            )
        # global state vs task state vs observations
        occupied = np.zeros((B, S), bool)
        req_slot = np.zeros((B, S), bool)
        for b in range(B):
            on = slot[b] >= 0
            occupied[b, slot[b][on]] = True
            req_slot[b, slot[b][on]] = ts.requested[b][on]
        gr = gs[:, : 9 * n].reshape(B, n, 9)
        eq(gs[:, 9 * n : 9 * n + S], occupied, err_msg=f"{where}: global state occupancy")
        eq(gs[:, 9 * n + S :], req_slot, err_msg=f"{where}: global state requested slots")
        carrying = carried >= 0
        creq = np.array([[c >= 0 and ts.requested[b, c] for c in carried[b]] for b in range(B)])
        eq(gr[..., 7], carrying, err_msg=f"{where}: gs carrying")
        eq(gr[..., 8], creq, err_msg=f"{where}: gs carried requested")
        own = obs[..., self.lay["own"]]
        for name, o, g in (
            ("x, y", [0, 1], [0, 1]),
            ("cos, sin", [2, 3], [2, 3]),
            ("yaw rate", [5], [6]),
            ("carrying", [6, 7], [7, 8]),
        ):
            close(
                own[..., o],
                gr[..., g],
                atol=1e-6,
                err_msg=f"{where}: own {name} in obs != global state",
            )
        yaw = robot_pose(task, q)[1]
        c, s = np.cos(yaw), np.sin(yaw)
        xy32 = xy.astype(np.float32)
        g = len(task.layout.stations)
        st_world = to_world(
            xy32[:, :, None, :],
            c[..., None],
            s[..., None],
            obs[..., self.lay["stations"]].reshape(B, n, g, 2),
        )
        close(
            st_world,
            np.broadcast_to(task.layout.stations, st_world.shape),
            atol=POS_TOL,
            err_msg=f"{where}: station offsets do not point at the stations",
        )
        for b in range(B):
            for i in range(n):
                w = f"{where}: env {b} robot {i}"
                if task.k_s:
                    sl = obs[b, i, self.lay["slots"]].reshape(task.k_s, 5)
                    ids = self._slots(
                        sl,
                        4,
                        xy32[b, i],
                        c[b, i],
                        s[b, i],
                        slots_xy,
                        np.ones(S, bool),
                        task.k_s,
                        "slot",
                        w,
                    )
                    k = len(ids)
                    eq(sl[:k, 2], occupied[b, ids], f"{w}: occupied")
                    eq(sl[:k, 3], req_slot[b, ids], f"{w}: requested")
                if task.k_a:
                    mt = obs[b, i, self.lay["mates"]].reshape(task.k_a, 6)
                    ids = self._slots(
                        mt,
                        5,
                        xy32[b, i],
                        c[b, i],
                        s[b, i],
                        xy32[b],
                        np.arange(n) != i,
                        task.k_a,
                        "teammate",
                        w,
                    )
                    eq(mt[: len(ids), 4], carrying[b, ids], w)

    _slots = PickingChecker._slots

    def task_transition(self, p, f, nw, a, r, terms, term, ev, done, where):
        cfg, n = self.cfg, self.n
        dl, ld, ul, rt = ev["delivered"], ev["loaded"], ev["unloaded"], ev["returned"]
        eq(ld, (p.carried < 0) & (f.carried >= 0), err_msg=f"{where}: loaded events")
        eq(ul, (p.carried >= 0) & (f.carried < 0), err_msg=f"{where}: unloaded events")
        assert np.all(~rt | ul), f"{where}: returned without unloading"
        pc = np.maximum(p.carried, 0)
        carried_req = (p.carried >= 0) & np.take_along_axis(p.requested, pc, 1)
        assert np.all(~dl | carried_req), f"{where}: delivered without a requested shelf"
        gone = np.take_along_axis(f.requested, pc, 1)
        assert np.all(~dl | ~gone), f"{where}: a delivered shelf is still requested"
        if self.env.discrete:
            press = np.asarray(a) == 5
        else:
            press = np.asarray(a)[..., 2] > 0
        assert np.all(~(ld | ul) | press), f"{where}: load/unload without pressing"
        f32 = dl.astype(np.float64)
        if cfg.reward == "individual":
            expect, ret = f32, np.zeros_like(f32)
        elif cfg.reward == "global":
            expect, ret = np.repeat(f32.sum(1, keepdims=True), n, 1), np.zeros_like(f32)
        else:
            expect, ret = 0.5 * f32, 0.5 * rt
        close(terms["deliver"], expect, err_msg=f"{where}: deliver reward")
        close(terms["return"], ret, err_msg=f"{where}: return reward")
        bound = n if cfg.reward == "global" else 1
        assert np.all((r >= 0) & (r <= bound)), f"{where}: reward outside [0, {bound}]: {r}"
        assert np.all(r.sum(1) <= n * dl.sum(1) + 0.5 * rt.sum(1) + 1e-6), where
        assert not term.any(), f"{where}: delivery terminated (it never terminates)"
        S = self.task.n_slots
        assert np.all(nw.shelf_slot[done] == np.arange(S)), f"{where}: reset shelves not stored"
        assert np.all(nw.carried[done] == -1), f"{where}: a new episode starts carrying"


class CoverageChecker(Checker):
    def __init__(self, env):
        super().__init__(env)
        t = self.task
        self.lay = slices(
            [("own", 5), ("targets", 4 * t.k_t), ("hazards", 3 * t.k_h), ("mates", 3 * t.k_a)]
        )
        g = t.model.geom("drone0/hull").id
        self.radius = float(t.model.geom_size[g][0])

    def task_state(self, ts, obs, gs, state, where):
        cfg, task, n, B = self.cfg, self.task, self.n, self.B
        T, H = cfg.n_targets, cfg.n_hazards
        q = self.env.qpos(state)
        p = q[:, task.drones.qpos]
        alive = ts.alive
        robot_checks(p, alive, self.radius, np.array(cfg.arena_size) / 2, where)
        assert np.all(~ts.known_covered | ts.covered[:, None, :]), (
            f"{where}: a drone believes a target is covered that is not"
        )
        assert np.all(~ts.known_covered | ts.seen_target), f"{where}: known but never seen"
        if cfg.comm != "none":
            eq(
                ts.known_covered,
                np.broadcast_to(ts.covered[:, None, :], ts.known_covered.shape),
                err_msg=f"{where}: comm={cfg.comm} must share the covered set",
            )
        gd = gs[:, : 5 * n].reshape(B, n, 5)
        gt = gs[:, 5 * n : 5 * n + 3 * T].reshape(B, T, 3)
        gh = gs[:, 5 * n + 3 * T :].reshape(B, H, 2)
        eq(gd[..., 4], alive, err_msg=f"{where}: gs alive")
        close(gt[..., :2], ts.target_xy, atol=1e-6, err_msg=where)
        eq(gt[..., 2], ts.covered, err_msg=f"{where}: gs covered")
        close(gh, ts.hazard_xy, atol=1e-6, err_msg=where)
        dead = ~alive
        assert np.all(obs[dead] == 0), f"{where}: a dead drone's observation is not zero"
        own = obs[..., self.lay["own"]]
        close(
            np.where(alive[..., None], own[..., :4], 0),
            np.where(alive[..., None], gd[..., :4], 0),
            atol=1e-6,
            err_msg=f"{where}: own x, y, vx, vy in obs != global state",
        )
        frac = ts.known_covered.sum(2) / T
        close(
            own[..., 4],
            np.where(alive, frac, 0),
            atol=1e-6,
            err_msg=f"{where}: known covered fraction",
        )
        # live drones fly (near the cruise altitude; dead ones fall out of the arena)
        assert np.all(p[..., 2][alive] > 0.3), f"{where}: a live drone fell below 0.3 m"
        xy32 = p[..., :2].astype(np.float32)
        for b in range(B):
            for i in np.flatnonzero(alive[b]):
                w = f"{where}: env {b} drone {i}"
                me = xy32[b, i]
                if task.k_t:
                    sl = obs[b, i, self.lay["targets"]].reshape(task.k_t, 4)
                    k = self._filled(sl, 3, int(ts.seen_target[b, i].sum()), task.k_t, "target", w)
                    ids = match(
                        me + sl[:k, :2], ts.target_xy[b], ts.seen_target[b, i], POS_TOL, "target", w
                    )
                    eq(sl[:k, 2], ts.known_covered[b, i, ids], w)
                    # uncovered first, then nearest first
                    kc = sl[:k, 2]
                    assert np.all(np.diff(kc) >= 0), f"{w}: covered targets before uncovered"
                    d = np.linalg.norm(sl[:k, :2], axis=-1)
                    for v in (0, 1):
                        dd = d[kc == v]
                        assert np.all(np.diff(dd) >= -1e-4), f"{w}: targets not nearest first"
                if task.k_h:
                    sl = obs[b, i, self.lay["hazards"]].reshape(task.k_h, 3)
                    k = self._filled(sl, 2, int(ts.seen_hazard[b, i].sum()), task.k_h, "hazard", w)
                    match(
                        me + sl[:k, :2], ts.hazard_xy[b], ts.seen_hazard[b, i], POS_TOL, "hazard", w
                    )
                if task.k_a:
                    sl = obs[b, i, self.lay["mates"]].reshape(task.k_a, 3)
                    mates = alive[b] & (np.arange(n) != i)
                    d = np.linalg.norm(xy32[b] - me, axis=-1)
                    if cfg.comm == "positions":
                        lo = hi = min(int(mates.sum()), task.k_a)
                    else:
                        lo, hi = count_band(d, mates, cfg.sight, task.k_a)
                    k = int(sl[:, 2].sum())
                    assert lo <= k <= hi, f"{w}: {k} teammate slots, expected {lo}..{hi}"
                    self._filled(sl, 2, k, task.k_a, "teammate", w)
                    tol = POS_TOL
                    if cfg.comm == "positions" and cfg.comm_resolution > 0:
                        tol += cfg.comm_resolution * np.sqrt(2) / 2
                    for off in sl[:k, :2]:
                        dist = np.where(
                            mates, np.linalg.norm(xy32[b] - (me + off), axis=-1), np.inf
                        )
                        assert dist.min() <= tol, f"{w}: teammate slot {off} matches no teammate"

    @staticmethod
    def _filled(slots, mask_col, n_known, k, what, where):
        mask = slots[:, mask_col]
        filled = int(mask.sum())
        assert np.all((mask == 0) | (mask == 1)), f"{where}: {what} mask {mask}"
        assert np.all(mask[:filled] == 1), f"{where}: {what} slots not filled first: {mask}"
        assert np.all(slots[filled:] == 0), f"{where}: empty {what} slots not zero"
        if what != "teammate":
            assert filled == min(n_known, k), (
                f"{where}: {filled} {what} slots filled, {n_known} known (k = {k})"
            )
        return filled

    def task_transition(self, p, f, nw, a, r, terms, term, ev, done, where):
        cfg, n, T = self.cfg, self.n, self.cfg.n_targets
        died, new = ev["died"], ev["covered"]
        assert np.all(~f.alive | p.alive), f"{where}: a dead drone came back within an episode"
        eq(f.alive, p.alive & ~died, err_msg=f"{where}: died events")
        assert np.all(~f.covered | p.covered | new), f"{where}: covered without an event"
        assert np.all(~p.covered | f.covered), f"{where}: a covered target uncovered"
        eq(new, f.covered & ~p.covered, err_msg=f"{where}: covered")
        for name in ("seen_target", "known_covered", "seen_hazard"):
            assert np.all(~getattr(p, name) | getattr(f, name)), f"{where}: {name} forgot"
        eq(f.target_xy, p.target_xy, err_msg=where)
        eq(f.hazard_xy, p.hazard_xy, err_msg=where)
        n_new = new.sum(1).astype(np.float64)
        if cfg.cover_reward == "shared":
            close(terms["cover"], n_new[:, None] * f.alive, err_msg=where)
        else:
            close(terms["cover"].sum(1), n_new, rtol=1e-5, err_msg=where)
            assert np.all(terms["cover"][~f.alive] == 0), f"{where}: a dead drone shares cover"
        close(terms["death"], -cfg.death_penalty * died, err_msg=where)
        close(terms["step_penalty"], -cfg.step_penalty * p.alive, err_msg=where)
        assert np.all(r[~p.alive] == 0), f"{where}: a drone dead before the step got a reward"
        lo = -(cfg.death_penalty + cfg.step_penalty) - 1e-6
        assert np.all((r >= lo) & (r <= T + 1e-6)), f"{where}: reward outside [{lo}, {T}]: {r}"
        assert np.all(r.sum(1) <= T * n + 1e-6), f"{where}: team reward above T x N"
        end = f.covered.all(1) | ~f.alive.any(1)
        eq(term, ~f.alive | end[:, None], err_msg=f"{where}: terminated")
        assert np.all(nw.alive[done]), f"{where}: a new episode starts with dead drones"
        assert not np.any(nw.covered[done]), f"{where}: a new episode starts covered"


CHECKERS = {"picking": PickingChecker, "delivery": DeliveryChecker, "coverage": CoverageChecker}


# ------------------------------------------------------------------ the properties


def rollout(env, cfg, seed, mix, steps, stats, persistent=False):
    chk = CHECKERS[env.task.name](env)
    policy = scripted_policy(env)
    rng = np.random.default_rng(seed)
    src = None
    if persistent:
        src = rng.choice(4, size=env.action_shape[:2], p=mix)
        src[0, 0] = 3
    state, obs = env.reset(jax.random.PRNGKey(seed))
    chk.state(state, obs, "reset")
    for t in range(steps):
        a = actions(env, rng, policy, state, obs, mix, src)
        new, obs2, r, term, trunc, info = env.step(state, a)
        where = f"seed {seed} mix {mix} step {t + 1} ({cfg})"
        if not env.discrete:
            lo, hi = env.action_space.low, env.action_space.high
            outside = (a < lo) | (a > hi)
            stats["out-of-box actions"] += int(outside.sum())
        if not env.discrete and outside.any():  # documented: clipped to the box
            # (the same step with the clipped actions: the state is immutable)
            clipped = env.step(state, np.clip(a, lo, hi))
            for name, x, y in (
                ("obs", obs2, clipped[1]),
                ("reward", r, clipped[2]),
                ("qpos", env.qpos(new), env.qpos(clipped[0])),
            ):
                eq(x, y, err_msg=f"{where}: {name} of out-of-box actions != of clipped actions")
        chk.transition(state, a, new, obs2, r, term, trunc, info, where)
        stats["episode ends"] += int(np.asarray(info["done"]).sum())
        for k, v in info["events"].items():
            stats[k] += int(np.asarray(v).sum())
        state, obs = new, obs2


def run(preset, cfg, num_envs, seed, mix, stats):
    """Two rollouts of one config: the drawn action mixture, then the task's FOCUS one."""
    env = batch(preset, num_envs, cfg)
    rollout(env, cfg, seed, mix, FIRST_STEPS, stats)
    focus, steps = FOCUS[env.task.name]
    rollout(env, cfg, seed + 1, focus, steps, stats, persistent=True)


def property_test(preset, configs, stats):
    @SETTINGS
    @given(
        cfg=configs, num_envs=st.sampled_from(B_CHOICES), seed=st.integers(0, 2**16), mix=mixtures
    )
    def prop(cfg, num_envs, seed, mix):
        run(preset, cfg, num_envs, seed, mix, stats)

    prop()


def exercised(stats, names):
    """The rollouts were not vacuous: every event named happened at least once."""
    missing = [n for n in names if stats[n] == 0]
    assert not missing, f"the rollouts never produced {missing} (stats {dict(stats)})"


@pytest.mark.slow
def test_picking_invariants():
    stats = Counter()
    property_test("picking-4ag", picking_configs(), stats)
    exercised(stats, ["collected", "episode ends", "out-of-box actions"])


@pytest.mark.slow
def test_delivery_invariants():
    stats = Counter()
    property_test("delivery-tiny-2ag", delivery_configs(), stats)
    exercised(stats, ["loaded", "delivered", "unloaded", "episode ends", "out-of-box actions"])


@pytest.mark.slow
def test_coverage_invariants():
    stats = Counter()
    property_test("coverage-4ag", coverage_configs(), stats)
    exercised(stats, ["covered", "died", "episode ends", "out-of-box actions"])


@pytest.mark.parametrize(
    "preset, configs",
    [
        ("picking-4ag", picking_configs()),
        ("delivery-tiny-2ag", delivery_configs()),
        ("coverage-4ag", coverage_configs()),
    ],
)
def test_the_strategies_draw_only_valid_configs(preset, configs):
    """The config strategies stay inside the validated space (cheap: nothing compiles)."""
    p = get_preset(preset)

    @settings(max_examples=40, deadline=None, derandomize=True, database=None)
    @given(cfg=configs)
    def prop(cfg):
        build_config(TASKS[p.task].Config, {**p.config, **cfg})  # raises if invalid

    prop()


def test_robot_radius_is_the_collision_radius():
    """The invariants' radii are the models' collision spheres."""
    env = batch("picking-4ag", 2, dict(n_agents=1, n_items=1, max_steps=10))
    m = env.task.model
    assert m.geom_size[m.geom("robot0/chassis").id][0] == pytest.approx(ROBOT_RADIUS)

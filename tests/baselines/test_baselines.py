"""Scripted baselines: the controller (goals, speed limits, avoidance, hazards) and the
per-task policies' performance on their presets."""

import jax
import numpy as np
import pytest

import mjmarl
from mjmarl.baselines import scripted_policy
from mjmarl.baselines.control import (
    GroundController,
    drone_actions,
    drone_velocity,
    ground_actions,
    ground_pose,
)
from mjmarl.evaluate import evaluate
from mjmarl.scene.robots import ROBOT_RADIUS, motion_to_twist

from ..conftest import cached_batch, key
from ..helpers import place

# ---------------------------------------------------------------- ground controller

#: four robots on a cross, each driving to the opposite end: they all meet in the middle
CROSS = np.array([[1.2, 0, np.pi], [-1.2, 0, 0], [0, 1.2, -np.pi / 2], [0, -1.2, np.pi / 2]])


def _qvel(env, state):
    return np.asarray(state.phys)[:, env.physics.sl_qvel]


@pytest.mark.parametrize("mode", ["unicycle", "wheels", "discrete"])
def test_controller_crossing_reaches_goals_within_limits_without_contact(mode):
    env = cached_batch("picking-4ag", 1, n_items=1, action_mode=mode)
    cfg = env.task.cfg
    state, _ = env.reset(key(0))
    state = place(env, state, robots=CROSS, items=[(1.7, 1.7)])  # the item out of the way
    goal = -CROSS[None, :, :2]
    ctl = GroundController.for_config(cfg)
    closest, fastest = np.inf, 0.0
    for _ in range(160):
        xy, yaw = ground_pose(env.task, env.qpos(state))
        d = np.linalg.norm(xy[:, :, None] - xy[:, None], axis=-1) + 9 * np.eye(4)
        closest = min(closest, float(d.min()))
        v, w, alpha = ctl(xy, yaw, goal)
        assert np.all(np.abs(v) <= cfg.max_speed + 1e-9)
        assert np.all(np.abs(w) <= cfg.max_yaw_rate + 1e-9)
        actions = ground_actions(cfg, v, w, np.zeros(v.shape, bool), alpha)
        if mode == "discrete":
            assert actions.dtype == np.int32 and set(np.unique(actions)) <= set(range(6))
        else:
            assert np.all(actions >= env.action_space.low - 1e-6)
            assert np.all(actions <= env.action_space.high + 1e-6)
        state, *_ = env.step(state, actions)
        lin = _qvel(env, state)[:, env.task.robots.dof[:, :2]]
        fastest = max(fastest, float(np.linalg.norm(lin, axis=-1).max()))
    xy, _ = ground_pose(env.task, env.qpos(state))
    err = np.linalg.norm(xy - goal, axis=-1)
    assert err.max() < 0.06, err
    # robots touch at 2 radii; the avoidance keeps a margin
    assert closest > 2 * ROBOT_RADIUS + 0.02, closest
    assert fastest <= cfg.max_speed * 1.05, fastest


def test_head_on_swap_passes_without_contact():
    """Two robots on one line swapping places: the right-hand rule resolves the symmetry."""
    env = cached_batch("picking-4ag", 1, n_items=1, action_mode="unicycle")
    state, _ = env.reset(key(1))
    starts = np.array([[-1.0, 0.0, 0.0], [1.0, 0.0, np.pi], [-1.5, 1.5, 0], [1.5, -1.5, 0]])
    state = place(env, state, robots=starts, items=[(1.7, 1.7)])
    goal = starts[None, :, :2].copy()
    goal[0, 0], goal[0, 1] = starts[1, :2], starts[0, :2]
    ctl = GroundController.for_config(env.task.cfg)
    closest = np.inf
    for _ in range(120):
        xy, yaw = ground_pose(env.task, env.qpos(state))
        closest = min(closest, float(np.linalg.norm(xy[0, 0] - xy[0, 1])))
        v, w, alpha = ctl(xy, yaw, goal)
        state, *_ = env.step(state, ground_actions(env.task.cfg, v, w, np.zeros((1, 4), bool)))
    xy, _ = ground_pose(env.task, env.qpos(state))
    assert np.linalg.norm(xy[0, :2] - goal[0, :2], axis=-1).max() < 0.06
    assert closest > 2 * ROBOT_RADIUS + 0.02


def test_wheel_mapping_inverts_the_drive_and_keeps_curvature():
    cfg = mjmarl.make_task("picking-2ag-easy", action_mode="wheels").cfg
    rng = np.random.default_rng(0)
    v = rng.uniform(-cfg.max_speed, cfg.max_speed, (3, 5))
    w = rng.uniform(-cfg.max_yaw_rate, cfg.max_yaw_rate, (3, 5))
    a = ground_actions(cfg, v, w, np.zeros((3, 5), bool))
    lim = cfg.max_speed / cfg.wheel_radius
    assert np.all(np.abs(a[..., :2]) <= lim + 1e-4)
    v2, w2 = (np.asarray(x) for x in motion_to_twist("wheels", cfg.limits, a[..., :2]))
    # the wheel-speed limit scales v and w together: same curvature, never faster
    assert np.all(np.abs(v2) <= np.abs(v) + 1e-5) and np.all(np.abs(w2) <= np.abs(w) + 1e-5)
    np.testing.assert_allclose(v2 * w, w2 * v, atol=1e-4)
    small = ground_actions(cfg, 0.3 * np.ones((1, 1)), 0.5 * np.ones((1, 1)), np.ones((1, 1)))
    v3, w3 = motion_to_twist("wheels", cfg.limits, small[..., :2])
    np.testing.assert_allclose([float(v3[0, 0]), float(w3[0, 0])], [0.3, 0.5], atol=1e-5)
    assert small[0, 0, 2] > 0


# ---------------------------------------------------------------- drones


def test_hazard_filter_slides_around_known_hazards_only():
    """Kinematic check: a drone sent straight through a hazard keeps out of its safety
    circle when the hazard is known, and flies through it when it is not."""
    dt, vmax, safe = 0.05, 1.0, 0.45
    hz = np.array([[[0.0, 0.0]]])
    for known, expect_inside in ((True, False), (False, True)):
        xy = np.array([[[-1.5, 0.0]]])
        goal = np.array([[[1.5, 0.0]]])
        closest = np.inf
        for _ in range(200):
            v = drone_velocity(
                xy, goal, vmax, hazards=hz, hazard_known=np.array([[known]]), safe_radius=safe
            )
            assert np.linalg.norm(v, axis=-1).max() <= vmax + 1e-9
            xy = xy + v * dt
            closest = min(closest, float(np.linalg.norm(xy[0, 0])))
        assert (closest < 0.25) == expect_inside, closest
        if known:
            assert closest > safe - 0.02
            assert np.linalg.norm(xy - goal) < 0.05  # it got around


@pytest.mark.parametrize("mode", ["velocity", "discrete"])
def test_drones_reach_goals_in_both_action_modes(mode):
    env = cached_batch("coverage-4ag", 2, action_mode=mode)
    cfg = env.task.cfg
    state, _ = env.reset(key(2))
    qpos = env.qpos(state)
    xy = np.asarray(qpos)[:, env.task.drones.qpos[:, :2]]
    goal = -xy  # every drone to the mirror point: they all cross the centre
    for _ in range(150):
        xy = np.asarray(env.qpos(state))[:, env.task.drones.qpos[:, :2]]
        v = drone_velocity(xy, goal, cfg.max_speed, dt=env.task.control_dt)
        actions = drone_actions(cfg, v, xy)
        state, *_ = env.step(state, actions)
    err = np.linalg.norm(xy - goal, axis=-1)
    assert err.max() < (0.08 if mode == "discrete" else 0.05), err


# ---------------------------------------------------------------- policies


def test_scripted_picking_collects_90_percent_of_the_max_return():
    env = cached_batch("picking-4ag", 20)
    res = evaluate(env, scripted_policy(env, seed=0), episodes=20, seed=0)
    assert res.max_return == 1.0
    assert res.mean_return >= 0.9 * res.max_return, res.returns
    assert res.solve_time_s > 0 and res.n_solves >= 20


def test_scripted_delivery_delivers_a_shelf_per_agent():
    env = cached_batch("delivery-tiny-2ag", 20)
    res = evaluate(env, scripted_policy(env, seed=0), episodes=20, seed=0)
    assert res.metrics["deliveries_per_agent"].mean() >= 1.0, res.metrics
    assert res.metrics["returns_per_agent"].mean() > 0.3  # delivered shelves are put back


def test_scripted_coverage_covers_90_percent_of_targets():
    env = cached_batch("coverage-4ag", 20)
    res = evaluate(env, scripted_policy(env, seed=0), episodes=20, seed=0)
    assert res.metrics["covered_fraction"].mean() >= 0.9, res.metrics


def _known_hazard_deaths(env, policy, state, steps):
    """(deaths over known hazards, all deaths) of the first episode of every env."""
    cfg = env.task.cfg
    live = np.ones(env.num_envs, bool)  # still in the first episode
    known_deaths = deaths = 0
    obs = None
    for _ in range(steps):
        known = np.asarray(state.task.seen_hazard).any(1)  # (B, H) before the step
        hz = np.asarray(state.task.hazard_xy)
        state, obs, _, _, _, info = env.step(state, policy(state, obs))
        died = np.asarray(info["events"]["died"]) & live[:, None]
        if died.any():
            final = info["final_state"]
            pos = np.asarray(env.qpos(final))[:, env.task.drones.qpos[:, :2]]
            for b, i in zip(*np.nonzero(died), strict=True):
                d = np.linalg.norm(hz[b] - pos[b, i], axis=-1)
                killer = d < cfg.hazard_radius + 0.05
                deaths += 1
                known_deaths += int(np.any(killer & known[b]))
        live &= ~np.asarray(info["done"])
        if not live.any():
            break
    return known_deaths, deaths


def test_scripted_coverage_never_flies_into_known_hazards():
    env = cached_batch("coverage-16ag-hazards", 8)
    policy = scripted_policy(env)
    state, _ = env.reset(key(3))
    known_deaths, deaths = _known_hazard_deaths(env, policy, state, env.task.max_steps)
    assert known_deaths == 0
    # hazards are seen from 1.5 m away, so in practice no drone dies at all
    assert deaths == 0


def test_scripted_drone_goes_around_a_known_hazard_on_its_way():
    """Drone 0 starts 1.2 m from a known hazard with its only target right behind it."""
    env = cached_batch("coverage-16ag-hazards", 8)
    cfg = env.task.cfg
    policy = scripted_policy(env)
    state, _ = env.reset(key(4))
    ts = state.task
    q = np.array(env.qpos(state)[0])
    others = [(x, y) for y in (1.0, -0.5) for x in np.linspace(-3.5, 3.5, 8)]
    for i, pos in enumerate([(-2.4, -3.4)] + others[: env.n_agents - 1]):
        q[env.task.drones.qpos[i, :2]] = pos  # drone 0 is the closest to target 0
    state = env.replace_phys(state, 0, qpos=q, qvel=np.zeros(env.task.model.nv))
    hz = np.array(ts.hazard_xy)
    hz[0] = [(x, 3.4) for x in np.linspace(-3.4, 3.4, hz.shape[1])]
    hz[0, 0] = (-1.2, -3.4)
    tg = np.array(ts.target_xy)
    tg[0] = [(x, 2.6) for x in np.linspace(-3.0, 3.0, tg.shape[1])]
    tg[0, 0] = (0.0, -3.4)
    seen_h = np.array(ts.seen_hazard)
    seen_h[0] = False
    seen_h[0, 0, 0] = True  # drone 0 knows the hazard in its way
    seen_t = np.array(ts.seen_target)
    seen_t[0] = False
    seen_t[0, 0, 0] = True
    state = state._replace(
        task=ts._replace(
            hazard_xy=hz,
            target_xy=tg,
            seen_hazard=seen_h,
            seen_target=seen_t,
            known_covered=np.zeros_like(np.asarray(ts.known_covered)),
        )
    )
    closest, covered = np.inf, False
    obs = None
    for _ in range(120):
        state, obs, _, _, _, info = env.step(state, policy(state, obs))
        assert not np.asarray(info["events"]["died"])[0, 0]
        final = info["final_state"]  # before an auto-reset (covering the last target)
        xy = np.asarray(env.qpos(final))[0, env.task.drones.qpos[0, :2]]
        closest = min(closest, float(np.linalg.norm(xy - hz[0, 0])))
        if np.asarray(info["events"]["covered"])[0, 0]:  # by drone 0 or an explorer
            covered = True
            break
    assert covered
    assert xy[0] > hz[0, 0, 0] + 0.3  # drone 0 got past the hazard on its way
    assert closest > cfg.hazard_radius + 0.1, closest


def test_scripted_policy_works_for_every_preset_and_mode():
    """Shape, dtype and range of the actions of every task family and action mode."""
    for preset, kw in (
        ("delivery-tiny-2ag", {"action_mode": "wheels"}),
        ("coverage-8ag-k2", {"action_mode": "discrete"}),
    ):
        env = mjmarl.make_batch(preset, 2, **kw)
        state, obs = env.reset(jax.random.PRNGKey(0))
        policy = scripted_policy(env, allocator="lp")
        for _ in range(3):
            a = policy(state, obs)
            assert a.shape == env.action_shape and a.dtype == env.action_dtype
            state, obs, *_ = env.step(state, a)  # validated step: raises on bad actions
    with pytest.raises(ValueError, match="agents_per_target"):
        scripted_policy(env, allocator="hungarian")
    with pytest.raises(ValueError, match="unknown allocator"):
        scripted_policy(env, allocator="simplex")

"""Differential-drive kinematics, action modes, clipping, and no interpenetration."""

import numpy as np
import pytest

from ..conftest import cached_batch, key, random_actions
from ..helpers import place, robot_xy, robot_yaw

FAR = [(-1.5, -1.5, 0.0), (1.5, -1.5, 0.0), (-1.5, 1.5, 0.0), (1.5, 1.5, 0.0)]
ITEMS_AWAY = [(-1.6, 0.0), (1.6, 0.0), (0.0, 1.6), (0.0, -1.6)]


def drive(env, state, motion, steps, agent=0):
    a = np.zeros(env.action_shape, np.float32)
    a[0, agent, :2] = motion
    for _ in range(steps):
        state, *_ = env.step(state, a)
    return state


def start(mode="unicycle", pose=(0.0, 0.0, 0.0), **kw):
    env = cached_batch("picking-4ag", 1, action_mode=mode, **kw)
    state, _ = env.reset(key(0))
    robots = [pose] + FAR[1:]
    return env, place(env, state, robots=robots, items=ITEMS_AWAY)


@pytest.mark.parametrize(
    "yaw, solver", [(0.0, "newton"), (0.7, "newton"), (-2.0, "newton"), (0.7, "cg")]
)
def test_forward_speed_gives_expected_displacement(yaw, solver):
    env, state = start(pose=(-0.5 * np.cos(yaw), -0.5 * np.sin(yaw), yaw), solver=solver)
    dt = env.task.control_dt
    steps = int(round(1.0 / dt))  # 1 s at 0.6 m/s
    p0 = robot_xy(env, state)[0, 0].copy()
    state = drive(env, state, [0.6, 0.0], steps)
    d = robot_xy(env, state)[0, 0] - p0
    heading = np.array([np.cos(yaw), np.sin(yaw)])
    along = d @ heading
    lateral = d @ np.array([-heading[1], heading[0]])
    assert 0.55 <= along <= 0.6  # the velocity servo needs a few ms to spin up
    assert abs(lateral) < 1e-3  # no side slip
    assert abs(robot_yaw(env, state)[0, 0] - yaw) < 1e-3


def test_yaw_rate_turns_in_place():
    env, state = start()
    steps = int(round(1.0 / env.task.control_dt))
    state = drive(env, state, [0.0, 1.5], steps)
    # the yaw servo is first order from rest: time constant (inertia + armature) / kv,
    # read from the compiled model (0.07 s in assets/diff_drive.xml)
    m = env.task.model
    yaw = m.joint("robot0/yaw")
    kv = m.actuator("robot0/turn").gainprm[0]
    tau = (m.body_inertia[yaw.bodyid[0], 2] + m.dof_armature[yaw.dofadr[0]]) / kv
    assert abs(tau - 0.07) < 1e-6
    t = steps * env.task.control_dt
    expect = 1.5 * (t - tau * (1 - np.exp(-t / tau)))
    assert abs(robot_yaw(env, state)[0, 0] - expect) < 0.01
    np.testing.assert_allclose(robot_xy(env, state)[0, 0], [0, 0], atol=1e-3)


def test_arc_matches_unicycle_model():
    env, state = start()
    v, w = 0.5, 1.0
    steps = int(round(1.0 / env.task.control_dt))
    state = drive(env, state, [v, w], steps)
    th = robot_yaw(env, state)[0, 0]
    # ideal unicycle from rest: x = v/w sin(th), y = v/w (1 - cos(th)), up to the spin-up lag
    expect = np.array([v / w * np.sin(th), v / w * (1 - np.cos(th))])
    np.testing.assert_allclose(robot_xy(env, state)[0, 0], expect, atol=0.03)
    assert abs(th - w) < 0.08


def test_wheels_mode_maps_through_radius_and_track():
    env, state = start("wheels")
    cfg = env.task.cfg
    r, L = cfg.wheel_radius, cfg.track_width
    steps = int(round(1.0 / env.task.control_dt))
    s1 = drive(env, state, [10.0, 10.0], steps)  # equal wheels: straight at r * w
    x = robot_xy(env, s1)[0, 0, 0]
    assert 0.45 <= x <= r * 10.0 + 1e-3
    assert abs(robot_yaw(env, s1)[0, 0]) < 1e-3
    s2 = drive(env, state, [-3.0, 3.0], steps)  # opposite wheels: turn at 2 r w / L
    assert abs(robot_yaw(env, s2)[0, 0] - 2 * r * 3.0 / L) < 0.08
    np.testing.assert_allclose(robot_xy(env, s2)[0, 0], [0, 0], atol=1e-3)


def test_out_of_range_actions_are_clipped():
    env, state = start()
    a_big = np.zeros(env.action_shape, np.float32)
    a_big[0, 0] = [50.0, -80.0, 7.0]
    a_max = np.zeros(env.action_shape, np.float32)
    a_max[0, 0] = [env.action_space.high[0], env.action_space.low[1], 1.0]
    o1 = env.step(state, a_big)
    o2 = env.step(state, a_max)
    np.testing.assert_array_equal(o1[1], o2[1])
    np.testing.assert_array_equal(o1[0].phys, o2[0].phys)


@pytest.mark.parametrize("solver", ["newton", "cg"])
@pytest.mark.slow
def test_no_overlap_after_1000_random_steps(solver):
    env = cached_batch("picking-4ag", 8, solver=solver)
    assert env.task.model.opt.solver == {"newton": 2, "cg": 1}[solver]  # mjtSolver
    state, _ = env.reset(key(11))
    rng = np.random.default_rng(3)
    r = 0.15
    hw, hd = np.array(env.task.cfg.arena_size) / 2
    worst_pair, worst_wall = 0.0, 0.0
    for _ in range(1000):
        a = random_actions(env, rng)
        a[..., 0] = np.sign(a[..., 0]) * env.action_space.high[0]  # full speed
        state, *_ = env.step(state, a)
        xy = robot_xy(env, state)
        d = np.linalg.norm(xy[:, :, None] - xy[:, None, :], axis=-1)
        d[:, np.arange(4), np.arange(4)] = np.inf
        worst_pair = max(worst_pair, 2 * r - d.min())
        worst_wall = max(worst_wall, (np.abs(xy) + r - [hw, hd]).max())
    # soft contacts: at most a few cm, never through (measured 2.3 cm Newton, 2.9 cm CG)
    assert worst_pair < 0.03, worst_pair
    assert worst_wall < 0.03, worst_wall


def test_drive_limits_follow_the_config_fields():
    import dataclasses

    from mjmarl.engine.registry import make_task

    cfg = make_task("picking-2ag-easy").cfg
    lim = cfg.limits
    assert lim is cfg.limits  # made once per config
    assert (lim.max_speed, lim.max_yaw_rate) == (cfg.max_speed, cfg.max_yaw_rate)
    faster = dataclasses.replace(cfg, max_speed=2.5, track_width=0.4)
    assert faster.limits.max_speed == 2.5 and faster.limits.track_width == 0.4
    assert cfg.limits.max_speed == cfg.max_speed  # the original is unchanged
    assert faster == dataclasses.replace(faster)  # equality ignores the cached value

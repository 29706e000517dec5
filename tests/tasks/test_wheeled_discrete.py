"""The wheeled robot variant and the discrete action mode."""

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

import mjmarl
from mjmarl.tasks.base import GROUND_DISCRETE

from ..conftest import cached_batch, key


def pose(env, state):
    xy, yaw = env.task.robots.pose(np.asarray(env.qpos(state)[0], np.float32))
    return np.asarray(xy)[0], float(np.asarray(yaw)[0])


def wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def run(env, state, action, steps):
    for _ in range(steps):
        state, *_ = env.step(state, action)
    return state


def wheeled():
    env = cached_batch("picking-2ag-easy", 1, robot="wheeled")
    state, _ = env.reset(key(0))
    q = np.array(env.qpos(state)[0])
    # robot 0 at the centre facing +x, robot 1 parked in a corner
    q[env.task.robots.qpos[0]] = [0, 0, 0.05, 1, 0, 0, 0]
    q[env.task.robots.qpos[1]] = [1.2, 1.2, 0.05, 1, 0, 0, 0]
    return env, env.replace_phys(state, 0, qpos=q, qvel=np.zeros(env.task.model.nv))


def cmd(env, v, w):
    a = np.zeros(env.action_shape, np.float32)
    a[0, 0, :2] = (v, w)
    return a


def test_wheeled_drives_straight_turns_and_stops():
    env, s = wheeled()
    s = run(env, s, cmd(env, 0.6, 0.0), 20)  # 1 s
    xy, yaw = pose(env, s)
    assert 0.45 < xy[0] < 0.6 and abs(xy[1]) < 0.02 and abs(wrap(yaw)) < 0.03
    s = run(env, s, cmd(env, 0.0, 0.0), 10)
    xy_stop, _ = pose(env, s)
    s = run(env, s, cmd(env, 0.0, 0.0), 10)
    assert np.linalg.norm(pose(env, s)[0] - xy_stop) < 2e-3  # stopped
    _, yaw0 = pose(env, s)
    s = run(env, s, cmd(env, 0.0, 1.5), 20)
    xy_t, yaw1 = pose(env, s)
    assert 1.0 < wrap(yaw1 - yaw0) < 1.6  # turns in place ...
    assert np.linalg.norm(xy_t - xy_stop) < 0.06  # ... without wandering off


@pytest.mark.slow
def test_wheeled_stable_at_max_speed_in_collisions():
    env = cached_batch("picking-4ag", 4, robot="wheeled")
    state, _ = env.reset(key(5))
    rng = np.random.default_rng(0)
    for _ in range(300):
        a = rng.uniform(env.action_space.low, env.action_space.high, env.action_shape)
        a[..., 0] = env.action_space.high[0]
        state, obs, *_ = env.step(state, a.astype(np.float32))
        assert np.all(np.isfinite(obs))
    q = env.qpos(state)
    z = q[:, env.task.robots.qpos[:, 2]]
    assert np.all(np.abs(z - 0.05) < 0.03)  # upright on its wheels, not flying
    xy = q[:, env.task.robots.qpos[:, :2]]
    assert np.all(np.abs(xy) < 2.0)  # inside the 4 m arena


def test_wheeled_passes_api_with_same_obs_layout():
    planar = mjmarl.parallel_env("picking-2ag-easy")
    env = mjmarl.parallel_env("picking-2ag-easy", robot="wheeled")
    a = env.possible_agents[0]
    assert env.observation_space(a).shape == planar.observation_space(a).shape
    parallel_api_test(env, num_cycles=60)


@pytest.mark.parametrize("preset", ["picking-4ag", "delivery-tiny-2ag", "coverage-4ag"])
def test_discrete_mode_passes_api(preset):
    env = mjmarl.parallel_env(preset, action_mode="discrete")
    assert env.action_space(env.possible_agents[0]).n == (5 if preset.startswith("cov") else 6)
    parallel_api_test(env, num_cycles=80)


def test_each_ground_discrete_action_moves_as_documented():
    env = cached_batch("picking-4ag", 1, action_mode="discrete")
    state, _ = env.reset(key(0))
    q = np.array(env.qpos(state)[0])
    far = [(-1.5, -1.5), (1.5, -1.5), (-1.5, 1.5), (1.5, 1.5)]
    for i in range(4):
        q[env.task.robots.qpos[i]] = [*far[i], 0.0]
    q[env.task.robots.qpos[0]] = [0.0, 0.0, 0.0]
    state = env.replace_phys(state, 0, qpos=q)
    ts = state.task._replace(
        item_xy=np.array([[[1.8, 0.0], [-1.8, 0.0], [0.0, 1.8], [0, -1.8]]], np.float32)
    )
    state = state._replace(task=ts)
    for k, name in enumerate(GROUND_DISCRETE):
        a = np.zeros(env.action_shape, np.int32)
        a[0, 0] = k
        s = run(env, state, a, 10)
        xy, yaw = pose(env, s)
        if name == "forward":
            assert xy[0] > 0.3 and abs(yaw) < 1e-3
        elif name == "backward":
            assert xy[0] < -0.3 and abs(yaw) < 1e-3
        elif name == "rotate_left":
            assert yaw > 0.5 and np.linalg.norm(xy) < 1e-2
        elif name == "rotate_right":
            assert yaw < -0.5 and np.linalg.norm(xy) < 1e-2
        else:  # noop and the task action (pick) do not move the robot
            assert np.linalg.norm(xy) < 1e-3 and abs(yaw) < 1e-3


def test_drone_discrete_compass_moves():
    env = cached_batch("coverage-4ag", 1, action_mode="discrete")
    state, _ = env.reset(key(0))
    p0 = env.qpos(state)[0][env.task.drones.qpos[0, :2]].copy()
    expect = {1: (0, 1), 2: (0, -1), 3: (1, 0), 4: (-1, 0)}
    for k, (ex, ey) in expect.items():
        a = np.zeros(env.action_shape, np.int32)
        a[0, 0] = k
        s = run(env, state, a, 6)
        d = env.qpos(s)[0][env.task.drones.qpos[0, :2]] - p0
        assert d @ np.array([ex, ey]) > 0.15 and abs(d @ np.array([-ey, ex])) < 0.02


def test_discrete_bad_actions():
    env = cached_batch("picking-4ag", 1, action_mode="discrete")
    state, _ = env.reset(key(0))
    with pytest.raises(ValueError, match="outside 0..5"):
        env.step(state, np.full((1, 4), 6, np.int32))
    with pytest.raises(ValueError, match="integers"):
        env.step(state, np.zeros((1, 4), np.float32))
    pz = mjmarl.parallel_env("picking-2ag-easy", action_mode="discrete")
    pz.reset(seed=0)
    with pytest.raises(ValueError, match=r"robot_1.*integer in 0..5"):
        pz.step({"robot_0": 1, "robot_1": 9})

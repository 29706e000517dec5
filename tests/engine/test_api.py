"""PettingZoo conformance and interface shapes, for every preset."""

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

import mjmarl

from ..conftest import key, random_actions, state_obs


def test_parallel_api(preset):
    env = mjmarl.parallel_env(preset)
    parallel_api_test(env, num_cycles=120)


def test_state_matches_state_space(preset):
    env = mjmarl.parallel_env(preset)
    env.reset(seed=3)
    s = env.state()
    assert s.shape == env.state_space.shape
    assert s.dtype == env.state_space.dtype
    assert env.state_space.contains(s)


def test_spaces_are_fixed_objects(preset):
    env = mjmarl.parallel_env(preset)
    a = env.possible_agents[0]
    assert env.observation_space(a) is env.observation_space(a)
    assert env.action_space(a) is env.action_space(a)
    space = env.observation_space(a)
    for box in space.values() if hasattr(space, "spaces") else [space]:
        assert np.all(np.isfinite(box.low)) and np.all(np.isfinite(box.high))


def test_batched_shapes_and_bounds(preset):
    env = mjmarl.make_batch(preset, num_envs=3)
    state, obs = env.reset(key(0))
    B, N, A = env.action_shape
    rng = np.random.default_rng(0)
    for _ in range(30):
        state, obs, rew, term, trunc, info = env.step(state, random_actions(env, rng))
        if env.camera is not None:  # images: tests/sensors/test_camera.py
            assert list(obs) == list(info["final_obs"]) == ["state", *env.image_spaces]
        obs, final = state_obs(obs), state_obs(info["final_obs"])
        assert obs.shape == (B, N, env.observation_space.shape[0])
        assert obs.dtype == np.float32
        assert rew.shape == (B, N) and term.shape == (B, N) and trunc.shape == (B,)
        assert env.observation_space.contains(obs[0, 0])
        gs = np.asarray(env.global_state(state))
        assert gs.shape == (B,) + env.global_state_space.shape
        assert all(env.global_state_space.contains(g) for g in gs)
        assert final.shape == obs.shape


@pytest.mark.parametrize("mode", ["unicycle", "wheels"])
def test_action_modes_pass_api(mode):
    env = mjmarl.parallel_env("picking-2ag-easy", action_mode=mode)
    parallel_api_test(env, num_cycles=50)


def test_render_rgb_array():
    env = mjmarl.parallel_env("picking-4ag", render_mode="rgb_array", render_size=(160, 120))
    env.reset(seed=0)
    f0 = env.render()
    assert f0.shape == (120, 160, 3) and f0.dtype == np.uint8
    assert f0.std() > 0  # not a constant image
    for _ in range(20):
        env.step({a: np.array([1.0, 0.0, 0.0], np.float32) for a in env.agents})
    f1 = env.render()
    assert np.abs(f1.astype(int) - f0.astype(int)).sum() > 0  # robots moved
    env.close()


def test_render_none_mode_returns_none():
    env = mjmarl.parallel_env("picking-2ag-easy")
    env.reset(seed=0)
    assert env.render() is None

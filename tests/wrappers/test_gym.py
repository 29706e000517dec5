"""The team as one gymnasium.Env (``mjmarl.gym_env``): gymnasium's and SB3's env
checkers, the joint spaces and team reward against the PettingZoo env, and SB3's
``SubprocVecEnv`` over it (workers build the env from a pickled copy)."""

import cloudpickle
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env
from stable_baselines3.common.vec_env import SubprocVecEnv

import mjmarl


@pytest.mark.parametrize("name", ["picking-4ag", "coverage-16ag-hazards"])
def test_checkers_pass(name):
    env = mjmarl.gym_env(name)
    check_env(env, skip_render_check=True)
    sb3_check_env(env, warn=True)


def test_discrete_presets_get_a_multidiscrete_team_action():
    env = mjmarl.gym_env("picking-4ag", action_mode="discrete")
    k = env.parallel.action_space("robot_0").n
    assert list(env.action_space.nvec) == [k] * 4
    env.reset(seed=0)
    obs, rew, term, trunc, info = env.step(env.action_space.sample())
    assert obs.shape == env.observation_space.shape and info["agent_rewards"].shape == (4,)


def test_joint_view_matches_the_parallel_env():
    team = mjmarl.gym_env("delivery-tiny-2ag")
    par = mjmarl.parallel_env("delivery-tiny-2ag")
    obs, _ = team.reset(seed=4)
    pobs, _ = par.reset(seed=4)
    np.testing.assert_array_equal(obs, np.concatenate([pobs[a] for a in par.agents]))
    rng = np.random.default_rng(0)
    for _ in range(20):
        a = rng.uniform(-1, 1, team.action_space.shape).astype(np.float32)
        obs, rew, *_ = team.step(a)
        per = a.reshape(len(par.agents), -1)
        pobs, prew, *_ = par.step({x: per[i] for i, x in enumerate(par.agents)})
        np.testing.assert_array_equal(obs, np.concatenate([pobs[x] for x in par.possible_agents]))
        assert rew == pytest.approx(sum(prew.values()))


@pytest.mark.slow
def test_sb3_subproc_vec_env_over_pickled_envs():
    """Two worker processes, each unpickling a copy of one env (cloudpickle, as
    SB3 sends ``env_fns``), step in lockstep with local copies."""
    env = mjmarl.gym_env("picking-4ag", max_steps=30)
    blob = cloudpickle.dumps(env)
    fns = [lambda: cloudpickle.loads(blob)] * 2
    vec = SubprocVecEnv(fns)
    vec.seed(5)
    obs = vec.reset()
    local = [cloudpickle.loads(blob) for _ in range(2)]
    for i, e in enumerate(local):
        np.testing.assert_array_equal(obs[i], e.reset(seed=5 + i)[0])
    rng = np.random.default_rng(0)
    for _ in range(40):  # crosses an episode end (SB3 resets the workers itself)
        acts = rng.uniform(-1, 1, (2,) + env.action_space.shape).astype(np.float32)
        obs, rew, dones, infos = vec.step(acts)
        for i, e in enumerate(local):
            o, r, term, trunc, _ = e.step(acts[i])
            assert rew[i] == pytest.approx(r)
            assert dones[i] == (term or trunc)
            if term or trunc:
                np.testing.assert_array_equal(infos[i]["terminal_observation"], o)
                o, _ = e.reset()
            np.testing.assert_array_equal(obs[i], o)
    vec.close()


def test_camera_team_env_stacks_the_agents_images_and_passes_the_checkers():
    """A camera preset: a Dict of the concatenated state vectors (first) and each image
    entry stacked in agent order, equal to the PettingZoo env's per-agent dicts."""
    team = mjmarl.gym_env("picking-2ag-camera-small")
    par = mjmarl.parallel_env("picking-2ag-camera-small")
    space = team.observation_space
    assert list(space) == ["state", "rgb"]
    assert space["rgb"].shape == (2, 16, 16, 3) and space["rgb"].dtype == np.uint8
    assert space["state"].shape == (2 * par.observation_space("robot_0")["state"].shape[0],)
    check_env(team, skip_render_check=True)
    sb3_check_env(team, warn=True)

    def joint(pobs):
        return {
            "state": np.concatenate([pobs[a]["state"] for a in par.possible_agents]),
            "rgb": np.stack([pobs[a]["rgb"] for a in par.possible_agents]),
        }

    obs, _ = team.reset(seed=3)
    pobs, _ = par.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(12):
        for k, v in joint(pobs).items():
            np.testing.assert_array_equal(obs[k], v)
        assert space.contains(obs)
        a = rng.uniform(-1, 1, team.action_space.shape).astype(np.float32)
        obs, *_ = team.step(a)
        per = a.reshape(2, -1)
        pobs, *_ = par.step({x: per[i] for i, x in enumerate(par.agents)})
    assert obs["rgb"].any()


def test_a_dead_drones_images_and_state_are_zeros_in_the_team_view():
    team = mjmarl.gym_env("coverage-16ag-hazards", camera="rgb", camera_width=8, camera_height=8)
    rng = np.random.default_rng(0)
    team.reset(seed=0)
    for _ in range(400):
        obs, _, term, trunc, info = team.step(
            rng.uniform(-1, 1, team.action_space.shape).astype(np.float32)
        )
        if term or trunc:
            team.reset()
        elif not info["alive"].all():
            break
    else:
        raise AssertionError("no drone died")
    dead = np.flatnonzero(~info["alive"])
    d = team.observation_space["state"].shape[0] // 16
    for i in dead:
        assert not obs["rgb"][i].any() and not obs["state"][i * d : (i + 1) * d].any()
    assert all(obs["rgb"][i].any() for i in np.flatnonzero(info["alive"]))

"""Actions for agents that have left ``agents``: ignored by default (checked,
counted, warned once), refused with ``strict_actions=True``; unknown names, NaN and
wrong shapes still raise.  The team view (``gym_env``) follows the same rules."""

import warnings

import numpy as np
import pytest

import mjmarl
from mjmarl.wrappers.pettingzoo import FinishedAgentActionWarning


def first_death(env, seed=0, max_tries=400):
    """Step ``env`` (coverage with hazards) under random actions until a drone
    dies mid-episode; returns the rng for further actions."""
    rng = np.random.default_rng(seed)
    space = env.action_space(env.possible_agents[0])
    env.reset(seed=seed)
    for _ in range(max_tries):
        env.step({a: rng.uniform(-1, 1, space.shape).astype(np.float32) for a in env.agents})
        if not env.agents:
            env.reset()
        elif len(env.agents) < len(env.possible_agents):
            return rng
    raise AssertionError("no drone died")


def all_actions(env, rng):
    space = env.action_space(env.possible_agents[0])
    return {a: rng.uniform(-1, 1, space.shape).astype(np.float32) for a in env.possible_agents}


def test_finished_agents_actions_are_ignored_counted_and_warned_once():
    env = mjmarl.parallel_env("coverage-16ag-hazards")
    twin = mjmarl.parallel_env("coverage-16ag-hazards")
    rng = first_death(env)
    first_death(twin)
    dead = [a for a in env.possible_agents if a not in env.agents]
    acts = all_actions(env, rng)
    with pytest.warns(FinishedAgentActionWarning, match=dead[0]):
        obs, rew, term, trunc, infos = env.step(acts)
    # the same step as with the live agents' actions only
    live = {a: acts[a] for a in twin.agents}
    obs2, rew2, *_ = twin.step(live)
    assert rew == rew2 and obs.keys() == obs2.keys()
    for a in obs:
        np.testing.assert_array_equal(obs[a], obs2[a])
    assert all(infos[a]["ignored_actions"] == dead for a in infos)
    assert env.ignored_actions == len(dead)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # warned once per env: no second warning
        if env.agents:
            _, _, _, _, infos = env.step(all_actions(env, rng))
            assert env.ignored_actions > len(dead)
            n_gone = len(env.possible_agents) - len(env.agents)
            assert all(len(i["ignored_actions"]) <= n_gone for i in infos.values())
        if env.agents:  # only live agents' actions: nothing ignored, no info key
            _, _, _, _, infos = env.step({a: acts[a] for a in env.agents})
            assert all("ignored_actions" not in i for i in infos.values())


def test_strict_actions_refuses_finished_agents():
    env = mjmarl.parallel_env("coverage-16ag-hazards", strict_actions=True)
    rng = first_death(env)
    dead = [a for a in env.possible_agents if a not in env.agents]
    with pytest.raises(ValueError, match=rf"{dead[0]}.* are done and take no action"):
        env.step(all_actions(env, rng))


def test_finished_agents_actions_are_still_checked():
    env = mjmarl.parallel_env("coverage-16ag-hazards")
    rng = first_death(env)
    dead = next(a for a in env.possible_agents if a not in env.agents)
    acts = all_actions(env, rng)
    bad = dict(acts, **{dead: np.full_like(acts[dead], np.nan)})
    with pytest.raises(ValueError, match=rf"{dead}.*NaN"):
        env.step(bad)
    with pytest.raises(ValueError, match=rf"{dead}.*shape"):
        env.step(dict(acts, **{dead: np.zeros(7, np.float32)}))
    with pytest.raises(ValueError, match="unknown agent 'drone_99'"):
        env.step(dict(acts, drone_99=acts[dead]))
    live = env.agents[0]
    with pytest.raises(ValueError, match=rf"no action for agent\(s\) {live}"):
        env.step({a: v for a, v in acts.items() if a != live})
    assert env.ignored_actions == 0  # nothing was stepped


def test_team_env_runs_whole_episodes_with_deaths():
    env = mjmarl.gym_env("coverage-16ag-hazards", max_steps=120)
    obs, info = env.reset(seed=0)
    assert obs.shape == env.observation_space.shape and info["alive"].all()
    env.action_space.seed(0)
    total, died, ended = 0.0, False, False
    was_alive = np.ones(len(env.agents), bool)
    for _ in range(120):
        obs, rew, term, trunc, info = env.step(env.action_space.sample())
        total += rew
        assert obs.shape == env.observation_space.shape
        blocks = obs.reshape(len(env.agents), -1)
        # a drone's block holds its final observation at its death, zeros after
        assert not blocks[~info["alive"] & ~was_alive].any()
        was_alive = info["alive"]
        died |= not info["alive"].all()
        if term or trunc:
            ended = True
            assert info["episode_return"].sum() == pytest.approx(total, abs=1e-3)
            break
    assert died and ended and trunc  # 120 steps: the time limit
    with pytest.raises(ValueError, match="team action must have shape"):
        env.step(np.zeros(3, np.float32))

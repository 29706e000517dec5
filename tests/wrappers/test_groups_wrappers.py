"""The wrappers over a task of two agent groups (tests/groups_toy.py: scouts with
2 action channels and 3 observation entries fewer, and pickers): PettingZoo
agents named and spaced per group, actions padded into the engine's array and
checked per agent, copies keeping the groups; the SB3 VecEnv serving one group
(the others from ``others=`` or no-ops) or every agent on padded spaces; the
single-group presets unchanged."""

from __future__ import annotations

import copy
import pickle

import numpy as np
import pytest
from gymnasium import spaces
from pettingzoo.test import parallel_api_test

import mjmarl
from mjmarl.engine import seed_key

from ..groups_toy import SCOUT_DROP, TwoKinds

SCOUTS, PICKERS = ["scout_0", "scout_1"], ["picker_0", "picker_1"]


def toy(mode="unicycle", max_steps=40):
    return TwoKinds(TwoKinds.Config(n_agents=4, n_items=4, max_steps=max_steps, action_mode=mode))


def random_actions(env, rng):
    """One valid action per live agent, drawn from the agent's own space."""
    out = {}
    for a in env.agents:
        space = env.action_space(a)
        if isinstance(space, spaces.Discrete):
            out[a] = int(rng.integers(space.n))
        else:
            out[a] = rng.uniform(space.low, space.high).astype(np.float32)
    return out


def play(env, rng, n_steps):
    out = []
    for _ in range(n_steps):
        if not env.agents:
            env.reset()
        obs, rew, term, trunc, _ = env.step(random_actions(env, rng))
        out.append((obs, rew, term, trunc))
    return out


def assert_same(a, b):
    assert len(a) == len(b)
    for (o1, r1, t1, u1), (o2, r2, t2, u2) in zip(a, b, strict=True):
        assert r1 == r2 and t1 == t2 and u1 == u2 and o1.keys() == o2.keys()
        for k in o1:
            np.testing.assert_array_equal(o1[k], o2[k])


# ------------------------------------------------------------------ PettingZoo
def test_agents_spaces_and_observations_follow_the_groups():
    env = mjmarl.parallel_env(toy())
    assert env.possible_agents == SCOUTS + PICKERS
    assert env.group_map == {"scout": SCOUTS, "picker": PICKERS}
    d, a = env.core.task.obs_dim, env.core.task.act_dim
    scout_obs, picker_obs = env.observation_space("scout_0"), env.observation_space("picker_0")
    assert scout_obs is env.observation_space("scout_1") and scout_obs.shape == (d - SCOUT_DROP,)
    assert picker_obs.shape == (d,) and env.action_space("picker_1").shape == (a,)
    assert env.action_space("scout_0").shape == (2,)
    np.testing.assert_array_equal(env.action_space("scout_0").low, env.core.task.action_low[:2])
    assert env.state_space.shape == (env.core.task.state_dim,)  # the joint state
    obs, _ = env.reset(seed=4)
    # the engine's padded observation, cut to each agent's group
    ref = mjmarl.BatchEnv(toy(), 1)
    _, padded = ref.reset(seed_key(4)[None])
    split = ref.split_obs(np.asarray(padded))
    for group, agents in env.group_map.items():
        for j, agent in enumerate(agents):
            assert obs[agent] in env.observation_space(agent)
            np.testing.assert_array_equal(obs[agent], split[group][0, j])
    with pytest.raises(ValueError, match="unknown agent 'robot_0'"):
        env.observation_space("robot_0")
    # a single-group preset keeps one space object for every agent
    single = mjmarl.parallel_env("picking-2ag-easy")
    assert single.group_map == {"robot": ["robot_0", "robot_1"]}
    space = single.core.action_space
    assert single.action_space("robot_0") is single.action_space("robot_1") is space


@pytest.mark.parametrize("mode", ["unicycle", "discrete"])
def test_parallel_api_test_passes_with_spaces_per_group(mode):
    env = mjmarl.parallel_env(toy(mode, max_steps=30))
    if mode == "discrete":
        assert env.action_space("scout_0") == spaces.Discrete(5)
        assert env.action_space("picker_0") == spaces.Discrete(6)
    parallel_api_test(env, num_cycles=100)


def test_actions_are_padded_into_the_engine_and_runs_repeat():
    """300 steps (several episodes) equal the engine stepped with join_actions of the
    same per-group actions; a second run from the same seed repeats the first."""
    env = mjmarl.parallel_env(toy())
    ref = mjmarl.BatchEnv(toy(), 1, autoreset=False)
    rng = np.random.default_rng(0)
    env.reset(seed=7)
    state, _ = ref.reset(seed_key(7)[None])
    for _ in range(40):  # one whole episode against the engine
        acts = random_actions(env, rng)
        obs, rew, *_ = env.step(acts)
        joined = ref.join_actions(
            {g: np.stack([acts[a] for a in agents])[None] for g, agents in env.group_map.items()}
        )
        state, robs, rrew, *_ = ref.step(state, joined)
        split = ref.split_obs(np.asarray(robs))
        for g, agents in env.group_map.items():
            for j, a in enumerate(agents):
                np.testing.assert_array_equal(obs[a], split[g][0, j])
                assert rew[a] == float(np.asarray(rrew)[0, env._index[a]])
    assert not env.agents  # the episode ended at max_steps
    env.reset(seed=1)
    first = play(env, np.random.default_rng(1), 300)
    env.reset(seed=1)
    assert_same(play(env, np.random.default_rng(1), 300), first)


def test_bad_actions_name_the_agent_and_its_group_space():
    env = mjmarl.parallel_env(toy())
    env.reset(seed=0)
    good = random_actions(env, np.random.default_rng(0))
    cases = [
        ({"scout_0": np.zeros(3, np.float32)}, r"'scout_0' must have shape \(2,\), got \(3,\)"),
        ({"picker_1": np.zeros(2, np.float32)}, r"'picker_1' must have shape \(3,\), got \(2,\)"),
        ({"scout_1": np.array([0.0, np.nan], np.float32)}, "'scout_1' contains NaN"),
        ({"robot_0": np.zeros(3, np.float32)}, "unknown agent 'robot_0'"),
    ]
    for change, msg in cases:
        with pytest.raises(ValueError, match=msg):
            env.step({**good, **change})
    with pytest.raises(ValueError, match="no action for agent"):
        env.step({a: v for a, v in good.items() if a != "picker_0"})
    env.step(good)  # nothing above stepped the env
    disc = mjmarl.parallel_env(toy("discrete"))
    disc.reset(seed=0)
    ok = {"scout_0": 4, "scout_1": 0, "picker_0": 5, "picker_1": 5}
    disc.step(ok)  # 5 is the pickers' task action
    with pytest.raises(ValueError, match=r"'scout_1' must be an integer in 0\.\.4, got 5"):
        disc.step({**ok, "scout_1": 5})
    with pytest.raises(ValueError, match="need a preset name"):
        mjmarl.parallel_env(toy(), max_steps=3)


@pytest.mark.parametrize("how", ["pickle", "deepcopy"])
def test_copies_keep_the_groups_and_continue_the_episode(how):
    env = mjmarl.parallel_env(toy(max_steps=25))
    env.reset(seed=3)
    play(env, np.random.default_rng(0), 7)
    twin = pickle.loads(pickle.dumps(env)) if how == "pickle" else copy.deepcopy(env)
    assert twin.group_map == env.group_map and twin.possible_agents == env.possible_agents
    assert twin.action_space("scout_0") == env.action_space("scout_0")
    assert twin.observation_space("scout_0").shape == env.observation_space("scout_0").shape
    assert_same(play(twin, np.random.default_rng(1), 40), play(env, np.random.default_rng(1), 40))


def test_recorders_name_agents_per_group():
    from mjmarl.viz.render import FrameRenderer

    core = mjmarl.BatchEnv(toy(), 1)
    renderer = FrameRenderer(core, width=64, height=64)
    try:
        assert renderer.agent_names == SCOUTS + PICKERS
    finally:
        renderer.close()


# ------------------------------------------------------------------------ SB3
def vec(b=2, max_steps=30, mode="unicycle", **kw):
    from mjmarl.wrappers.sb3 import MjMarlVecEnv

    return MjMarlVecEnv(mjmarl.BatchEnv(toy(mode, max_steps), b), **kw)


def test_sb3_a_multi_group_task_needs_a_choice():
    with pytest.raises(ValueError, match=r"agent groups \['scout', 'picker'\].*group=.*pad=True"):
        vec()
    with pytest.raises(ValueError, match=r"unknown agent group 'robot'.*\['scout', 'picker'\]"):
        vec(group="robot")
    with pytest.raises(ValueError, match="not both"):
        vec(group="scout", pad=True)
    with pytest.raises(ValueError, match="different numbers of actions"):
        vec(mode="discrete", pad=True)
    with pytest.raises(ValueError, match="several agent groups"):
        mjmarl.sb3_vec_env("picking-2ag-easy", 1, others=lambda obs: {})
    single = mjmarl.sb3_vec_env("picking-2ag-easy", 2, group="robot")  # its one group
    assert single.num_envs == 4 and single.observation_space == single.core.observation_space


@pytest.mark.slow
def test_sb3_serves_one_group_with_the_others_from_a_policy_or_no_ops():
    """Slots are the pickers' (their spaces, observations, rewards); the scouts act
    through others= (given their own observations) or zeros, as the engine stepped
    with join_actions of the same actions shows, across an auto-reset."""
    seen = []

    def scouts_forward(obs):
        seen.append(obs["scout"].copy())
        return {"scout": np.tile(np.float32([0.3, 0.5]), (2, 2, 1))}

    for others in (None, scouts_forward):
        v = vec(group="picker", others=others, seed=3)
        assert v.num_envs == 4 and v.n_agents == 2 and v.group == "picker"
        assert v.observation_space.shape == (v.core.task.obs_dim,)
        assert [(v.get_attr("agent", i)[0], v.env_agent(i)) for i in (0, 3)] == [
            ("picker_0", (0, 2)),
            ("picker_1", (1, 3)),
        ]
        ref = mjmarl.BatchEnv(toy(max_steps=30), 2)
        state, robs = ref.reset(seed_key(3))
        obs = v.reset()
        rng = np.random.default_rng(0)
        done_seen = False
        for _ in range(35):
            split = ref.split_obs(np.asarray(robs))
            np.testing.assert_array_equal(obs, split["picker"].reshape(4, -1))
            acts = rng.uniform(-1, 1, (4, 3)).astype(np.float32)
            if others is None:
                theirs = np.zeros((2, 2, 2), np.float32)
            else:
                theirs = others({"scout": split["scout"]})["scout"]
            obs, rew, done, infos = v.step(acts)
            if others is not None:  # the env called others on the scouts' obs, as we did
                np.testing.assert_array_equal(seen.pop(), seen.pop())
            joined = ref.join_actions({"scout": theirs, "picker": acts.reshape(2, 2, 3)})
            state, robs, rrew, *_ = ref.step(state, joined)
            np.testing.assert_array_equal(rew, np.asarray(rrew)[:, 2:].reshape(-1))
            if done.any():
                done_seen = True
                assert infos[0]["terminal_observation"].shape == (v.core.task.obs_dim,)
        assert done_seen
    assert seen == []  # others was called once a step, on the scouts' current obs
    bad = vec(group="picker", others=lambda obs: {"picker": obs})
    bad.reset()
    with pytest.raises(ValueError, match=r"actions of the groups \['scout'\]"):
        bad.step(np.zeros((4, 3), np.float32))
    with pytest.raises(ValueError, match=r"shape \(num_slots, act_dim\) = \(4, 3\)"):
        v.step(np.zeros((4, 2), np.float32))


def test_sb3_scout_slots_and_padded_slots():
    v = vec(group="scout", mode="discrete")
    assert v.action_space == spaces.Discrete(5) and v.observation_space.shape[0] == 42
    v.reset()
    with pytest.raises(ValueError, match=r"discrete action 5 of slot 1 .*'scout_1'.* 0\.\.4"):
        v.step(np.array([0, 5, 0, 0]))
    v.step(np.array([0, 4, 1, 2]))
    p = vec(pad=True, seed=1)
    assert p.num_envs == 8 and p.observation_space == p.core.observation_space
    obs = p.reset()
    _, ref = mjmarl.BatchEnv(toy(max_steps=30), 2).reset(seed_key(1))
    np.testing.assert_array_equal(obs, np.asarray(ref).reshape(8, -1))
    assert (obs.reshape(2, 4, -1)[:, :2, -SCOUT_DROP:] == 0).all()  # the scouts' padding


def test_sb3_group_env_copy_continues():
    v = vec(group="picker", seed=2)
    v.reset()
    rng = np.random.default_rng(0)
    for _ in range(5):
        v.step(rng.uniform(-1, 1, (4, 3)).astype(np.float32))
    twin = pickle.loads(pickle.dumps(v))
    assert twin.group == "picker" and twin.num_envs == 4
    acts = np.random.default_rng(1).uniform(-1, 1, (30, 4, 3)).astype(np.float32)
    for a in acts:
        o1, r1, d1, _ = v.step(a)
        o2, r2, d2, _ = twin.step(a)
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_array_equal(r1, r2)
        np.testing.assert_array_equal(d1, d2)


def test_sb3_ppo_updates_the_pickers_policy():
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor

    env = VecMonitor(vec(group="picker", max_steps=16))
    model = PPO("MlpPolicy", env, n_steps=32, batch_size=64, n_epochs=2, seed=0, device="cpu")
    before = [p.detach().clone() for p in model.policy.parameters()]
    model.learn(256)
    assert model.num_timesteps == 256
    assert model.policy.observation_space.shape == (45,)  # the pickers' full observation
    assert model.policy.action_space.shape == (3,)
    after = list(model.policy.parameters())
    assert all(not torch.equal(a, b) for a, b in zip(before, after, strict=True))
    assert len(model.ep_info_buffer) > 0  # whole picker episodes were reported
    assert all(np.isfinite(e["r"]) for e in model.ep_info_buffer)

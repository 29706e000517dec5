"""Picking rules: levels, reach, pick flags, force_coop, sight, rewards, episode end."""

import numpy as np
import pytest

import mjmarl

from ..conftest import cached_batch, key, random_actions
from ..helpers import place

FAR = [(-1.5, -1.5, 0.0), (1.5, -1.5, 0.0), (-1.5, 1.5, 0.0), (1.5, 1.5, 0.0)]


def make(**kw):
    env = cached_batch("picking-4ag", 1, **kw)
    state, _ = env.reset(key(0))
    return env, state


def pick_actions(env, who):
    a = np.zeros(env.action_shape, np.float32)
    a[0, who, 2] = 1.0
    return a


def setup(env, state, robots, item_level, agent_level):
    # item 0 at the origin, the others in far corners next to no robot
    items = [(0.0, 0.0), (-1.6, 0.0), (1.6, 0.0), (0.0, 1.6)]
    return place(
        env, state, robots=robots, items=items, item_level=item_level, agent_level=agent_level
    )


def collected(info):
    return np.asarray(info["events"]["collected"])[0]


def test_single_level1_cannot_pick_level2_but_two_can():
    env, state = make()
    robots = [(0.35, 0.0, np.pi), (-0.35, 0.0, 0.0)] + FAR[2:]
    s = setup(env, state, robots, [2, 3, 3, 3], [1, 1, 1, 1])
    _, _, r, _, _, info = env.step(s, pick_actions(env, [0]))
    assert not collected(info)[0] and np.all(r == 0)
    _, _, r, _, _, info = env.step(s, pick_actions(env, [0, 1]))
    assert collected(info)[0]
    # LBF reward: item_level * own_level / (sum of levels * total item level)
    total = 2 + 3 + 3 + 3
    np.testing.assert_allclose(r[0, :2], [2 * 1 / (2 * total)] * 2, rtol=1e-6)
    np.testing.assert_allclose(r[0, 2:], 0.0)


def test_robot_outside_pick_radius_contributes_nothing():
    env, state = make(pick_radius=0.45)
    robots = [(0.35, 0.0, np.pi), (-0.60, 0.0, 0.0)] + FAR[2:]
    s = setup(env, state, robots, [2, 3, 3, 3], [1, 1, 1, 1])
    _, _, _, _, _, info = env.step(s, pick_actions(env, [0, 1]))
    assert not collected(info)[0]


def test_robots_not_picking_contribute_nothing():
    env, state = make()
    robots = [(0.35, 0.0, np.pi), (-0.35, 0.0, 0.0), (0.0, 0.35, -np.pi / 2)] + FAR[3:]
    s = setup(env, state, robots, [2, 3, 3, 3], [1, 1, 1, 1])
    _, _, r, _, _, info = env.step(s, pick_actions(env, [0]))  # 1 and 2 idle nearby
    assert not collected(info)[0] and np.all(r == 0)


def test_shared_reward_gives_everyone_the_team_sum():
    env, state = make(reward="shared")
    robots = [(0.35, 0.0, np.pi), (-0.35, 0.0, 0.0)] + FAR[2:]
    s = setup(env, state, robots, [2, 3, 3, 3], [1, 1, 1, 1])
    _, _, r, _, _, _ = env.step(s, pick_actions(env, [0, 1]))
    np.testing.assert_allclose(r[0], [2 / 11] * 4, rtol=1e-6)


def test_force_coop_items_never_picked_alone():
    env = mjmarl.make_batch("picking-4ag-coop", 16)
    state, _ = env.reset(key(3))
    ts = state.task
    assert np.all(ts.item_level > ts.agent_level.max(axis=1, keepdims=True))
    rng = np.random.default_rng(0)
    picks = 0
    for _ in range(300):
        a = random_actions(env, rng)
        a[..., 2] = 1.0  # always try to pick
        state, _, _, _, _, info = env.step(state, a)
        who = np.asarray(info["events"]["collectors"])  # (B, N, M)
        n_coll = who.sum(axis=1)[np.asarray(info["events"]["collected"])]
        assert np.all(n_coll >= 2)
        picks += n_coll.size
    # and a placed team does collect
    env1, st = make(force_coop=True, max_item_level=4)
    robots = [(0.35, 0.0, np.pi), (-0.35, 0.0, 0.0)] + FAR[2:]
    s = setup(env1, st, robots, [2, 4, 4, 4], [1, 1, 2, 2])
    _, _, _, _, _, info = env1.step(s, pick_actions(env1, [0]))
    assert not collected(info)[0]
    _, _, _, _, _, info = env1.step(s, pick_actions(env1, [0, 1]))
    assert collected(info)[0]


def test_sight_masks_items_beyond_sight():
    env, state = make(sight=1.0, obs_items=4)
    robots = [(0.0, -0.8, np.pi / 2)] + FAR[1:]
    items = [(0.0, 0.0), (0.0, 1.5), (-1.6, 1.6), (1.6, 1.6)]
    s = place(env, state, robots=robots, items=items)
    _, obs, _, _, _, _ = env.step(s, np.zeros(env.action_shape, np.float32))
    item_slots = obs[0, 0, 7 : 7 + 16].reshape(4, 4)
    assert item_slots[0, 3] == 1.0  # the item 0.8 m ahead is seen ...
    np.testing.assert_allclose(item_slots[0, :2], [0.8, 0.0], atol=0.02)  # ahead, robot frame
    assert np.all(item_slots[1:] == 0.0)  # ... the one 2.3 m away and the corners are not


def test_full_clear_team_return_is_one_and_terminates():
    env, state = make()
    items = [(-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)]
    state = place(env, state, items=items)
    ret = np.zeros(4)
    offsets = [(0.33, 0, np.pi), (-0.33, 0, 0), (0, 0.33, -np.pi / 2), (0, -0.33, np.pi / 2)]
    for j in range(4):
        x, y = items[j]
        # gather every robot around item j; the far items stay out of reach
        robots = [(x + dx, y + dy, yaw) for dx, dy, yaw in offsets]
        state = place(env, state, robots=robots)
        a = np.zeros(env.action_shape, np.float32)
        a[..., 2] = 1.0
        state, _, r, term, trunc, info = env.step(state, a)
        assert collected(info)[j]
        ret += r[0]
    assert abs(ret.sum() - 1.0) < 1e-5
    assert np.all(term[0]) and info["done"][0]


def test_reward_terms_sum_to_reward(preset):
    extra = {} if preset.startswith("delivery") else {"step_penalty": 0.01}
    env = mjmarl.make_batch(preset, 4, **extra)
    state, _ = env.reset(key(5))
    rng = np.random.default_rng(1)
    for _ in range(100):
        a = random_actions(env, rng)
        state, _, r, _, _, info = env.step(state, a)
        total = sum(np.asarray(v) for v in info["reward_terms"].values())
        np.testing.assert_allclose(total, r, rtol=1e-6, atol=1e-7)


def test_truncation_at_max_steps_and_auto_reset():
    env = mjmarl.make_batch("picking-4ag", 2, max_steps=30)
    state, _ = env.reset(key(2))
    z = np.zeros(env.action_shape, np.float32)
    for t in range(1, 31):
        state, obs, r, term, trunc, info = env.step(state, z)
        assert bool(trunc[0]) == (t == 30)
    assert np.all(np.asarray(state.t) == 0)  # auto-reset
    assert not np.array_equal(info["final_obs"], obs)  # final obs kept apart from the new one


@pytest.mark.parametrize("n_agents,n_items", [(2, 2), (5, 3)])
def test_levels_collectable_by_team(n_agents, n_items):
    env = mjmarl.make_batch("picking-4ag", 64, n_agents=n_agents, n_items=n_items, obs_agents=1)
    state, _ = env.reset(key(9))
    ts = state.task
    team = ts.agent_level.sum(axis=1, keepdims=True)
    assert np.all(ts.item_level <= team) and np.all(ts.item_level >= 1)
    assert np.all((ts.agent_level >= 1) & (ts.agent_level <= 2))

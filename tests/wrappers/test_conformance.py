"""Checks the trusted suites make (dm_control, PettingZoo), for every preset in the registry."""

from __future__ import annotations

import jax
import numpy as np
import pytest

import mjmarl

from ..conftest import cached_batch, camera_presets, key, random_actions, state_obs

STEPS = 250  # x 8 envs = 2000 random steps of every agent

#: the scout-pick-2d4r presets' second teammate slot (both presets' robots see 0.6 m)
_SCOUT_2D4R_TEAMMATE = {
    i: "second teammate slot: a teammate within the robots' 0.6 m sight: never in 2000 random steps"
    for i in range(34, 40)
}
#: observation elements that 2000 random steps leave constant, and why (dm_control's
#: suite allows documented exceptions); indices follow each task's documented layout
CONSTANT_OK = {
    "scout-pick-2d4r": _SCOUT_2D4R_TEAMMATE,
    "scout-pick-2d4r-nocomm": _SCOUT_2D4R_TEAMMATE,
    "scout-pick-1d2r-nocomm": {
        i: "teammate slot x, y, cos, sin: "
        + "the one teammate seldom within 0.8 m sight in 2000 random steps"
        for i in range(18, 22)
    },
    "picking-2ag-easy": {
        6: "own level: max_agent_level = 1",
        9: "item slot 0 level: max_item_level = 1",
        10: "item slot 0 mask: the 3 m arena is within sight everywhere",
        19: "robot slot 0 level: max_agent_level = 1",
        20: "robot slot 0 mask: the other robot is always within sight",
    },
    "delivery-tiny-2ag": {14: "slot 0 mask: a shelf slot is within sight everywhere"},
    "delivery-small-4ag": {
        14: "slot 0 mask: a shelf slot is within sight everywhere",
        50: "robot slot 1 carrying: random actions rarely load a shelf near two robots",
        56: "robot slot 2 carrying: as above",
    },
    "delivery-medium-8ag": {16: "slot 0 mask: a shelf slot is within sight everywhere"},
}
CONSTANT_OK["delivery-small-4ag-twostage"] = CONSTANT_OK["delivery-small-4ag"]


def rollout_obs(env, seed, steps=STEPS):
    state, obs = env.reset(key(seed))
    rng = np.random.default_rng(seed)
    out, prev = [np.asarray(obs)], obs
    for _ in range(steps):
        if env.discrete:
            a = rng.integers(0, env.action_space.n, env.action_shape).astype(np.int32)
        else:
            a = random_actions(env, rng)
        state, obs, *_ = env.step(state, a)
        assert not np.shares_memory(np.asarray(obs), np.asarray(prev))
        out.append(np.asarray(obs))
        prev = obs
    return np.stack(out)


def test_observations_finite_typed_inside_space_and_varying(preset):
    if preset in camera_presets():
        pytest.skip("camera presets: images are checked in tests/sensors/test_camera.py")
    env = cached_batch(preset, 8)
    env.warmup()
    compiled = env.compile_counts()
    assert set(compiled) == {"reset", "post", "autoreset", "mask"}
    obs = rollout_obs(env, 0)
    # no recompiles after warm-up (chex.assert_max_traces's concern): steps, auto-resets
    # and the divergence mask reuse the compiled functions
    assert env.compile_counts() == compiled
    space = env.observation_space
    assert obs.dtype == space.dtype == np.float32
    assert np.isfinite(obs).all()
    flat = obs.reshape(-1, obs.shape[-1])
    assert (flat >= space.low).all() and (flat <= space.high).all()
    # no element is constant over 2000 random steps of every agent (dm_control's check)
    const = set(np.flatnonzero(flat.min(0) == flat.max(0)).tolist())
    unexpected = const - set(CONSTANT_OK.get(preset, {}))
    assert not unexpected, f"{preset}: observation elements {sorted(unexpected)} never change"


def test_two_resets_differ_and_same_seed_repeats(preset):
    env = cached_batch(preset, 2)
    _, a = env.reset(key(1))
    _, b = env.reset(key(2))
    _, c = env.reset(key(1))
    a, b, c = (state_obs(x) for x in (a, b, c))
    assert not np.array_equal(np.asarray(a), np.asarray(b))
    np.testing.assert_array_equal(np.asarray(a), np.asarray(c))


@pytest.mark.parametrize("name", ["picking-4ag", "delivery-tiny-2ag", "coverage-16ag-hazards"])
def test_pettingzoo_episode_protocol(name):
    """Truncation at exactly max_steps; terminations never revive an agent;
    possible_agents never changes; dict keys keep the agents' order."""
    env = mjmarl.parallel_env(name, max_steps=40)
    possible = list(env.possible_agents)
    for seed in (0, 1):
        obs, infos = env.reset(seed=seed)
        assert list(obs) == possible == env.agents
        gone: set[str] = set()
        rng = np.random.default_rng(seed)
        for t in range(1, 41):
            acts = {
                a: rng.uniform(env.action_space(a).low, env.action_space(a).high).astype(np.float32)
                for a in env.agents
            }
            obs, rew, term, trunc, info = env.step(acts)
            assert list(obs) == list(rew) == list(term) == list(trunc) == list(acts)
            assert not gone & set(env.agents)  # the dead stay dead
            gone |= {a for a in term if term[a]}
            assert env.possible_agents == possible
            if t < 40:
                assert not any(trunc.values())
            if not env.agents:
                break
        if t == 40 and not all(term.values()):
            assert all(trunc.values()) and env.agents == []  # truncated at exactly max_steps
    env.close()


@pytest.mark.slow
def test_jitted_episode_is_finite_and_x64_does_not_change_dtypes():
    """chex-style checks of the JAX path: a jitted episode is finite; dtypes are the
    same whether or not jax_enable_x64 is on."""
    import chex

    env = mjmarl.make_batch("coverage-4ag", 2, backend="mjx", max_steps=5)
    state, obs = env.reset(jax.random.PRNGKey(0))

    def policy(o, k):
        return jax.random.uniform(k, env.action_shape, minval=-1.0, maxval=1.0)

    state, obs, traj = env.rollout(state, obs, policy, 6, jax.random.PRNGKey(1))
    chex.assert_tree_all_finite((state.task, obs, traj))
    dtypes = jax.tree.map(lambda x: x.dtype, (obs, traj["reward"], state.t, state.ret))
    with jax.enable_x64(True):
        env64 = mjmarl.make_batch("coverage-4ag", 2, max_steps=5)
        s64, o64 = env64.reset(jax.random.PRNGKey(0))
        s64, o64, r64, *_ = env64.step(s64, np.zeros(env64.action_shape, np.float32))
        d64 = jax.tree.map(lambda x: np.asarray(x).dtype, (o64, r64, s64.t, s64.ret))
    assert dtypes == d64

"""The PettingZoo env, the batched core and the SB3 adapter give the same rollouts for
the same seed and actions, final/terminal observations included."""

from __future__ import annotations

import jax
import numpy as np
import pytest

import mjmarl

MAX_STEPS = 25


@pytest.mark.parametrize("name", ["picking-4ag", "coverage-16ag-hazards"])
def test_pettingzoo_equals_batched_core(name):
    pz = mjmarl.parallel_env(name, max_steps=MAX_STEPS)
    core = mjmarl.make_batch(name, 1, max_steps=MAX_STEPS)
    rng = np.random.default_rng(0)
    for seed in (3, 4):
        obs_pz, _ = pz.reset(seed=seed)
        state, obs = core.reset(jax.random.PRNGKey(seed)[None])  # the wrapper's seeding
        for a in pz.agents:
            np.testing.assert_array_equal(
                obs_pz[a], np.asarray(obs)[0, pz.possible_agents.index(a)]
            )
        while pz.agents:
            acts = rng.uniform(core.action_space.low, core.action_space.high, core.action_shape)
            acts = acts.astype(np.float32)
            live = list(pz.agents)
            obs_pz, rew, term, trunc, _ = pz.step(
                {a: acts[0, pz.possible_agents.index(a)] for a in live}
            )
            state, obs, reward, terminated, truncated, info = core.step(state, acts)
            for a in live:
                i = pz.possible_agents.index(a)
                # PettingZoo returns the terminal observation on the last step
                np.testing.assert_array_equal(obs_pz[a], np.asarray(info["final_obs"])[0, i])
                assert rew[a] == pytest.approx(float(np.asarray(reward)[0, i]))
                assert term[a] == bool(np.asarray(terminated)[0, i])
            if not pz.agents:
                assert bool(info["done"][0])


def test_sb3_adapter_equals_batched_core():
    pytest.importorskip("stable_baselines3")
    name, B = "picking-2ag-easy", 3
    vec = mjmarl.sb3_vec_env(name, B, seed=0, max_steps=MAX_STEPS)
    core = mjmarl.make_batch(name, B, max_steps=MAX_STEPS)
    vec.seed(11)
    obs_v = vec.reset()
    state, obs = core.reset(jax.random.PRNGKey(11))
    N = core.n_agents
    np.testing.assert_array_equal(obs_v, np.asarray(obs).reshape(B * N, -1))
    rng = np.random.default_rng(1)
    for _ in range(MAX_STEPS + 5):  # crosses one auto-reset
        acts = rng.uniform(core.action_space.low, core.action_space.high, core.action_shape)
        acts = acts.astype(np.float32)
        obs_v, rew_v, done_v, infos = vec.step(acts.reshape(B * N, -1))
        state, obs, reward, _, truncated, info = core.step(state, acts)
        np.testing.assert_array_equal(obs_v, np.asarray(obs).reshape(B * N, -1))
        np.testing.assert_allclose(rew_v, np.asarray(reward).reshape(-1), rtol=0, atol=1e-7)
        final = np.asarray(info["final_obs"]).reshape(B * N, -1)
        for s in np.flatnonzero(done_v):
            np.testing.assert_array_equal(infos[s]["terminal_observation"], final[s])
            b = s // N
            assert infos[s]["TimeLimit.truncated"] == bool(np.asarray(truncated)[b])
    vec.close()

"""The PettingZoo env, the batched core and the SB3 adapter give the same rollouts for
the same seed and actions, final/terminal observations included."""

from __future__ import annotations

import copy

import jax
import numpy as np
import pytest

import mjmarl

MAX_STEPS = 25


@pytest.mark.parametrize("name", ["picking-4ag", "coverage-16ag-hazards", "delivery-tiny-2ag"])
@pytest.mark.slow
def test_pettingzoo_equals_batched_core(name):
    """Also: what the env returned stays as it was over later steps (its core
    writes each step's outputs into two reused buffers, see
    ``make_batch(..., reuse_outputs=True)``; the plain core here builds fresh arrays), and
    after an episode's last step ``state()`` and the physics are that step's (its
    core does not auto-reset, see ``autoreset=False``)."""
    pz = mjmarl.parallel_env(name, max_steps=MAX_STEPS)
    core = mjmarl.make_batch(name, 1, max_steps=MAX_STEPS)
    assert pz.core.backend.reuse_outputs and not core.backend.reuse_outputs
    assert not pz.core.backend.autoreset and core.backend.autoreset
    rng = np.random.default_rng(0)
    returned, expected = [], []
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
            out = pz.step({a: acts[0, pz.possible_agents.index(a)] for a in live})
            obs_pz, rew, term, trunc, infos = out
            state, obs, reward, terminated, truncated, info = core.step(state, acts)
            # after the last step the env stays at it (no auto-reset)
            final = info["final_state"] if pz.agents == [] else state
            np.testing.assert_array_equal(pz.state(), np.asarray(final.global_state)[0])
            np.testing.assert_array_equal(
                pz.core.qpos(pz._state)[0], np.asarray(core.qpos(final))[0]
            )
            for a in live:
                i = pz.possible_agents.index(a)
                # PettingZoo returns the terminal observation on the last step
                np.testing.assert_array_equal(obs_pz[a], np.asarray(info["final_obs"])[0, i])
                assert rew[a] == pytest.approx(float(np.asarray(reward)[0, i]))
                assert term[a] == bool(np.asarray(terminated)[0, i])
                assert trunc[a] == bool(np.asarray(truncated)[0])
                assert infos[a]["reward_terms"] == pytest.approx(
                    {k: float(np.asarray(v)[0, i]) for k, v in info["reward_terms"].items()}
                )
            returned.append((out, pz.state()))
            expected.append(copy.deepcopy((out, pz.state())))
            if not pz.agents:
                assert bool(info["done"][0])
    for (got, gs), (want, ws) in zip(returned, expected, strict=True):
        np.testing.assert_array_equal(gs, ws)
        for g, w in zip(got, want, strict=True):
            assert g.keys() == w.keys()
            for a in g:
                if isinstance(g[a], np.ndarray):
                    np.testing.assert_array_equal(g[a], w[a])
                else:
                    assert g[a] == w[a]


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

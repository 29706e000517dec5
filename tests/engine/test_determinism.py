"""Same seed => same trajectories; different seeds differ; batch i == single env."""

import jax
import numpy as np
import pytest

import mjmarl

from ..conftest import key, random_actions


def rollout(env, seed, steps, action_seed):
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(action_seed)
    space = {a: env.action_space(a) for a in env.possible_agents}  # its group's

    def flat(obs, agents):  # agents of several groups see vectors of different lengths
        # (a camera env's dict observations: every entry, images bit for bit)
        return np.concatenate([np.ravel(v) for a in agents for v in entries(obs[a])])

    traj = [flat(obs, env.possible_agents)]
    for _ in range(steps):
        if not env.agents:
            obs, _ = env.reset()
            traj.append(flat(obs, env.possible_agents))
            continue
        acts = {a: rng.uniform(space[a].low, space[a].high).astype(np.float32) for a in env.agents}
        obs, rew, term, trunc, _ = env.step(acts)
        traj.append(
            np.concatenate(
                [
                    flat(obs, sorted(obs)),
                    [rew[a] for a in sorted(rew)],
                    [term[a] for a in sorted(term)],
                    [trunc[a] for a in sorted(trunc)],
                ]
            )
        )
    return traj


def entries(obs) -> list:
    """An agent's observation as a list of arrays (a dict's values, in order)."""
    return [np.asarray(v, np.float64) for v in obs.values()] if isinstance(obs, dict) else [obs]


def test_same_seed_same_500_steps(preset):
    env_a, env_b = mjmarl.parallel_env(preset), mjmarl.parallel_env(preset)
    # camera presets render every step: one seed of 500 steps
    for seed in range(1 if env_a.core.camera is not None else 5):
        a = rollout(env_a, seed, 500, seed + 100)
        b = rollout(env_b, seed, 500, seed + 100)
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(x, y)


def test_reset_with_seed_reproduces_within_one_env():
    env = mjmarl.parallel_env("picking-4ag")
    a = rollout(env, 7, 300, 1)
    b = rollout(env, 7, 300, 1)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)


def test_different_seeds_different_spawns(preset):
    env = mjmarl.parallel_env(preset)
    spawns = set()
    for seed in range(5):
        env.reset(seed=seed)
        spawns.add(env.state().tobytes())
    assert len(spawns) == 5


@pytest.mark.slow
def test_batch_env_i_equals_single_env_with_same_key():
    keys = jax.random.split(key(42), 8)
    batch = mjmarl.make_batch("picking-4ag", 8)
    single = mjmarl.make_batch("picking-4ag", 1)
    sb, ob = batch.reset(keys)
    ss = [single.reset(keys[i : i + 1]) for i in range(8)]
    rng = np.random.default_rng(0)
    for _ in range(300):  # crosses the 250-step episode end: auto-reset included
        acts = random_actions(batch, rng)
        sb, ob, rb, tb, trb, ib = batch.step(sb, acts)
        for i in range(8):
            s, o, r, t, tr, inf = single.step(ss[i][0], acts[i : i + 1])
            ss[i] = (s, o)
            np.testing.assert_array_equal(o[0], ob[i])
            np.testing.assert_array_equal(r[0], rb[i])
            np.testing.assert_array_equal(inf["final_obs"][0], ib["final_obs"][i])
            np.testing.assert_array_equal(s.phys[0], sb.phys[i])


@pytest.mark.parametrize("preset", ["coverage-8ag-k2", "delivery-small-4ag"])
@pytest.mark.slow
def test_sliced_and_gathered_robot_reads_agree(preset):
    """A batch of SLICE_FROM_ENVS envs reads the robots' qpos by slicing, a single
    env by gathering (see mjmarl.util.arrays.take): env i steps the same either way."""
    from mjmarl.util.arrays import SLICE_FROM_ENVS

    n = SLICE_FROM_ENVS
    keys = jax.random.split(key(7), n)
    batch = mjmarl.make_batch(preset, n, max_steps=25)
    single = mjmarl.make_batch(preset, 1, max_steps=25)
    sb, _ = batch.reset(keys)
    picks = (0, n // 2 + 1, n - 1)
    ss = {i: single.reset(keys[i : i + 1])[0] for i in picks}
    rng = np.random.default_rng(3)
    for _ in range(30):  # crosses the episode end
        acts = random_actions(batch, rng)
        sb, ob, rb, *_ = batch.step(sb, acts)
        for i in picks:
            ss[i], o, r, *_ = single.step(ss[i], acts[i : i + 1])
            np.testing.assert_array_equal(o[0], ob[i])
            np.testing.assert_array_equal(r[0], rb[i])
            np.testing.assert_array_equal(ss[i].phys[0], sb.phys[i])


def test_step_is_a_function_of_its_inputs():
    env = mjmarl.make_batch("picking-4ag", 2)
    state, _ = env.reset(key(1))
    acts = random_actions(env, np.random.default_rng(1))
    out1 = env.step(state, acts)
    env.step(out1[0], acts)  # stepping something else in between
    out2 = env.step(state, acts)
    np.testing.assert_array_equal(out1[1], out2[1])
    np.testing.assert_array_equal(out1[0].phys, out2[0].phys)


def test_no_randomness_from_global_state():
    """Seeded runs ignore (and leave alone) NumPy's and Python's global generators."""
    import random

    def run(global_seed):
        np.random.seed(global_seed)
        random.seed(global_seed)
        before = (np.random.get_state()[1].copy(), random.getstate())
        env = mjmarl.parallel_env("coverage-4ag", max_steps=20)
        traj = rollout(env, seed=3, steps=60, action_seed=4)  # auto-resets twice
        env.close()
        after = (np.random.get_state()[1], random.getstate())
        np.testing.assert_array_equal(before[0], after[0])  # the global generators
        assert before[1] == after[1]  # were not drawn from
        return traj

    a, b = run(0), run(12345)
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)

"""Coverage rules: k drones cover a target, hazards kill, comm levels, episode end."""

import numpy as np
import pytest

import mjmarl

from ..conftest import cached_batch, key, random_actions


def setup(env, state, drones, targets=None, hazards=None):
    q = np.array(env.qpos(state)[0])
    for i, (x, y) in enumerate(drones):
        q[env.task.drones.qpos[i, :2]] = (x, y)
    state = env.replace_phys(state, 0, qpos=q, qvel=np.zeros(env.task.model.nv))
    ts = state.task
    # forget what was seen at the random spawn: the scene is rearranged
    rep = {
        k: np.zeros_like(np.asarray(getattr(ts, k)))
        for k in ("seen_target", "known_covered", "seen_hazard")
    }
    if targets is not None:
        t = np.array(ts.target_xy)
        t[0, : len(targets)] = targets
        rep["target_xy"] = t
    if hazards is not None:
        h = np.array(ts.hazard_xy)
        h[0, : len(hazards)] = hazards
        rep["hazard_xy"] = h
    return state._replace(task=ts._replace(**rep))


def still(env):
    return np.zeros(env.action_shape, env.action_dtype)


FAR_T = [(2.0, 2.0), (-2.0, 2.0), (2.0, -2.0), (-2.0, -2.0), (0.0, 2.2), (0.0, -2.2)]
ONE = [(0, 0)] + FAR_T[:5]  # target 0 at the origin, the others far away


def test_k_target_not_covered_by_k_minus_1_but_by_k():
    env = cached_batch("coverage-4ag", 1, agents_per_target=2)
    state, _ = env.reset(key(0))
    s = setup(
        env, state, [(0.2, 0.0), (1.2, 1.2), (-1.2, 1.2), (1.2, -1.2)], targets=[(0, 0)] + FAR_T[:5]
    )
    s1, _, r, *_, info = env.step(s, still(env))
    assert not np.asarray(info["events"]["covered"])[0, 0]
    s = setup(
        env,
        state,
        [(0.2, 0.0), (-0.2, 0.0), (1.2, 1.2), (-1.2, -1.2)],
        targets=[(0, 0)] + FAR_T[:5],
    )
    s1, _, r, *_, info = env.step(s, still(env))
    assert np.asarray(info["events"]["covered"])[0, 0]
    np.testing.assert_allclose(r[0], 1.0)  # shared: every live drone gets +1
    assert np.asarray(s1.task.covered)[0, 0]


def test_split_reward_goes_to_coverers():
    env = cached_batch("coverage-4ag", 1, agents_per_target=2, cover_reward="split")
    state, _ = env.reset(key(0))
    s = setup(
        env,
        state,
        [(0.2, 0.0), (-0.2, 0.0), (1.2, 1.2), (-1.2, -1.2)],
        targets=[(0, 0)] + FAR_T[:5],
    )
    _, _, r, *_ = env.step(s, still(env))
    np.testing.assert_allclose(r[0], [0.5, 0.5, 0.0, 0.0])


def test_hazard_kills_drone_which_leaves_agents_and_gets_no_reward():
    env = cached_batch("coverage-4ag", 1, n_hazards=1, hazard_radius=0.25)
    state, _ = env.reset(key(1))
    s = setup(
        env,
        state,
        [(0.0, 0.0), (1.2, 1.2), (-1.2, 1.2), (1.2, -1.2)],
        targets=FAR_T,
        hazards=[(0.05, 0.0)],
    )
    s1, obs, r, term, *_ = env.step(s, still(env))
    assert term[0, 0] and not term[0, 1:].any()
    assert r[0, 0] == pytest.approx(-1.0)  # death penalty
    assert np.all(obs[0, 0] == 0)
    a = random_actions(env, np.random.default_rng(0))
    for _ in range(20):
        s1, obs, r, term, *_ = env.step(s1, a)
        assert term[0, 0] and r[0, 0] == 0 and np.all(obs[0, 0] == 0)  # never revived
    z = env.qpos(s1)[0][env.task.drones.qpos[0, 2]]
    assert z < 0  # fell out of the arena


@pytest.mark.parametrize("strict", [True, False])
def test_pettingzoo_dead_drone_leaves_agents(strict):
    env = mjmarl.parallel_env("coverage-16ag-hazards", strict_actions=strict)
    env.reset(seed=0)
    core = env.core
    hz = np.asarray(env._state.task.hazard_xy)[0, 0]
    q = np.array(core.qpos(env._state)[0])
    q[core.task.drones.qpos[3, :2]] = hz
    env._state = core.replace_phys(env._state, 0, qpos=q)
    _, rew, term, _, _ = env.step({a: np.zeros(2, np.float32) for a in env.agents})
    assert term["drone_3"] and "drone_3" not in env.agents
    assert rew["drone_3"] == pytest.approx(-1.0)
    actions = {a: np.zeros(2, np.float32) for a in env.possible_agents}
    if strict:  # a dead drone takes no action
        with pytest.raises(ValueError, match="drone_3"):
            env.step(actions)
    else:  # its action is ignored (and counted)
        with pytest.warns(UserWarning, match="drone_3"):
            *_, infos = env.step(actions)
        assert infos["drone_0"]["ignored_actions"] == ["drone_3"]


@pytest.mark.parametrize("comm", ["none", "covered", "positions"])
def test_comm_levels_change_exactly_the_documented_fields(comm):
    base = cached_batch("coverage-4ag", 1, comm="none", sight=1.0)
    env = cached_batch("coverage-4ag", 1, comm=comm, sight=1.0)
    state, _ = base.reset(key(2))
    # drone 0 covers target 0 (at the origin); drone 1 is far away and has seen nothing
    drones = [(0.0, 0.0), (2.0, 2.0), (-2.0, 2.0), (2.0, -2.0)]
    targets = [(0.0, 0.0), (-2.2, -2.2), (-2.2, 0.0), (0.0, -2.2), (2.2, 0.0), (-1.0, -2.2)]
    s = setup(base, state, drones, targets=targets)
    _, o_none, *_ = base.step(s, still(base))
    _, o, *_ = env.step(s, still(env))
    k_t, k_h, k_a = env.task.k_t, env.task.k_h, env.task.k_a
    own = slice(0, 5)
    tgt = slice(5, 5 + 4 * k_t)
    mates = slice(5 + 4 * k_t + 3 * k_h, 5 + 4 * k_t + 3 * k_h + 3 * k_a)
    rest = slice(mates.stop, None)
    d1 = o[0, 1]
    n1 = o_none[0, 1]
    np.testing.assert_array_equal(d1[rest], n1[rest])
    if comm == "none":
        np.testing.assert_array_equal(d1, n1)
        assert d1[4] == 0 and np.all(d1[tgt] == 0)
    else:
        assert d1[4] == pytest.approx(1 / 6) and n1[4] == 0  # knows 1 of 6 targets is covered
        assert d1[tgt][3] == 1 and d1[tgt][2] == 1  # slot 0 holds the covered target, masked in
        np.testing.assert_allclose(d1[tgt][:2], [-2.0, -2.0], atol=0.05)
    if comm == "positions":
        assert d1[mates][2] == 1 and n1[mates][2] == 0  # teammates beyond sight are seen
    else:
        np.testing.assert_array_equal(d1[mates], n1[mates])
    np.testing.assert_array_equal(d1[own][:4], n1[own][:4])


def test_all_covered_terminates():
    env = cached_batch("coverage-4ag", 1, n_targets=2)
    state, _ = env.reset(key(3))
    s = setup(
        env,
        state,
        [(0.0, 0.0), (1.0, 1.0), (-2.0, -2.0), (2.0, -2.0)],
        targets=[(0.0, 0.0), (1.0, 1.0)],
    )
    _, _, r, term, _, info = env.step(s, still(env))
    assert np.all(term[0]) and info["done"][0]
    np.testing.assert_allclose(r[0], 2.0)


def test_bad_coverage_configs():
    with pytest.raises(ValueError, match="agents_per_target=5 > n_agents=4"):
        mjmarl.make_task("coverage-4ag", agents_per_target=5)
    with pytest.raises(ValueError, match="hazards and drone spawns would overlap"):
        mjmarl.make_task("coverage-4ag", n_hazards=2, hazard_radius=0.5)
    with pytest.raises(ValueError, match="spawn cells"):
        mjmarl.make_task("coverage-4ag", n_targets=100)

"""Pickling and copies of the three env types (PettingZoo, BatchEnv, SB3 VecEnv,
plus the gymnasium team view): a copy carries the episode and steps on exactly as
the original, the two stay independent, and a copy made in another process (as
SuperSuit's and SB3's multiprocess vector envs make them) agrees too."""

import copy
import pickle
import subprocess
import sys
from pathlib import Path

import cloudpickle
import numpy as np
import pytest

import mjmarl
from mjmarl.engine import seed_key

from ..helpers import assert_trees_equal

PLUGIN_TOML = Path(__file__).parents[1] / "plugin" / "rendezvous.toml"
COPIES = {
    "pickle": lambda env: pickle.loads(pickle.dumps(env)),
    "cloudpickle": lambda env: cloudpickle.loads(cloudpickle.dumps(env)),
    "deepcopy": copy.deepcopy,
}


def random_actions(env, rng):
    """One valid action per live agent of a PettingZoo env."""
    space = env.action_space(env.possible_agents[0])
    if hasattr(space, "n"):
        return {a: int(rng.integers(space.n)) for a in env.agents}
    return {a: rng.uniform(-1, 1, space.shape).astype(np.float32) for a in env.agents}


def play(env, rng, n_steps):
    """``n_steps`` steps (resetting with the env's own seeds at episode ends): the
    list of (obs, rewards, terminations, truncations, agents) per step."""
    out = []
    for _ in range(n_steps):
        if not env.agents:
            env.reset()
        obs, rew, term, trunc, _ = env.step(random_actions(env, rng))
        out.append((obs, rew, term, trunc, list(env.agents)))
    return out


def assert_same(a, b):
    assert len(a) == len(b)
    for (o1, r1, t1, u1, ag1), (o2, r2, t2, u2, ag2) in zip(a, b, strict=True):
        assert ag1 == ag2 and t1 == t2 and u1 == u2 and r1 == r2
        assert o1.keys() == o2.keys()
        for k in o1:
            np.testing.assert_array_equal(o1[k], o2[k])


@pytest.mark.parametrize("how", sorted(COPIES))
@pytest.mark.parametrize("name", ["picking-4ag", "coverage-16ag-hazards"])
def test_parallel_env_copy_continues_the_episode(name, how):
    # max_steps small so the runs cross episode ends (and the env's own reseeding)
    env = mjmarl.parallel_env(name, max_steps=25)
    env.reset(seed=3)
    play(env, np.random.default_rng(0), 7)  # mid-episode
    twin = COPIES[how](env)
    assert twin.agents == env.agents and twin is not env and twin.core is not env.core
    np.testing.assert_array_equal(twin.state(), env.state())
    ref = play(env, np.random.default_rng(1), 60)
    assert_same(play(twin, np.random.default_rng(1), 60), ref)


def test_parallel_env_copies_are_independent_and_unreset_envs_copy():
    env = mjmarl.parallel_env("picking-4ag", max_steps=30, strict_actions=True)
    fresh = pickle.loads(pickle.dumps(env))  # before any reset
    assert fresh.agents == [] and fresh.strict_actions and fresh.overrides == {"max_steps": 30}
    with pytest.raises(ValueError, match="before reset"):
        fresh.step({})
    env.reset(seed=0)
    twin = copy.deepcopy(env)
    before = env.state().copy()
    play(twin, np.random.default_rng(0), 10)
    np.testing.assert_array_equal(env.state(), before)  # stepping the copy left env alone
    # both reset with the same seed give the same episode
    o1, _ = env.reset(seed=9)
    o2, _ = twin.reset(seed=9)
    for a in o1:
        np.testing.assert_array_equal(o1[a], o2[a])


def test_copies_of_a_never_seeded_env_play_different_episodes():
    env = mjmarl.parallel_env("picking-4ag")
    a, b = pickle.loads(pickle.dumps(env)), copy.deepcopy(env)
    starts = [e.reset()[0]["robot_0"] for e in (env, a, b)]
    assert not np.array_equal(starts[0], starts[1]) and not np.array_equal(starts[1], starts[2])
    env.reset(seed=1)  # seeded: copies replay the sequence
    c = copy.deepcopy(env)
    np.testing.assert_array_equal(env.reset()[0]["robot_0"], c.reset()[0]["robot_0"])


def test_render_settings_travel_and_the_copy_renders():
    env = mjmarl.parallel_env("picking-4ag", render_mode="rgb_array", render_size=(64, 48))
    env.reset(seed=0)
    frame = env.render()
    twin = pickle.loads(pickle.dumps(env))
    assert twin.render_mode == "rgb_array" and twin.render_size == (64, 48)
    # the copy holds the very same scene, bit for bit ...
    assert_trees_equal(env.core.state_to_host(env._state), twin.core.state_to_host(twin._state))
    # ... and renders it: Mesa's software rasteriser once shaded a few edge pixels
    # of one item differently in a second GL context (CI, 18 of 3,072 pixels), so
    # the frames are compared up to a handful of pixels, not bit for bit
    copy_frame = twin.render()
    assert copy_frame.shape == frame.shape == (48, 64, 3)
    assert np.count_nonzero(np.any(copy_frame != frame, axis=-1)) <= 0.02 * 48 * 64
    env.close()
    twin.close()


def test_batch_env_pickles_as_its_recipe_and_states_travel_as_host_arrays():
    env = mjmarl.make_batch("picking-4ag", 3, threads=1, n_items=5)
    state, obs = env.reset(seed_key(4))
    rng = np.random.default_rng(0)
    acts = rng.uniform(-1, 1, (5,) + env.action_shape).astype(np.float32)
    state, *_ = env.step(state, acts[0])
    twin = pickle.loads(pickle.dumps(env))
    assert (twin.num_envs, twin.threads, twin.task.cfg) == (3, 1, env.task.cfg)
    assert twin.recipe == ("preset", "picking-4ag", {"n_items": 5})
    leaves = pickle.loads(pickle.dumps(env.state_to_host(state)))
    s1, s2 = state, twin.state_from_host(leaves)
    for a in acts[1:]:
        s1, o1, r1, *_ = env.step(s1, a)
        s2, o2, r2, *_ = twin.step(s2, a)
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_array_equal(r1, r2)
    with pytest.raises(ValueError, match="does not fit"):
        mjmarl.make_batch("picking-4ag", 2).state_from_host(leaves)


def test_batch_env_built_from_a_task_pickles_its_class_and_config():
    task = mjmarl.make_task("delivery-tiny-2ag", max_steps=40)
    env = mjmarl.BatchEnv(task, 2)
    twin = copy.deepcopy(env)
    assert type(twin.task) is type(task) and twin.task.cfg == task.cfg
    o1 = env.reset(seed_key(1))[1]
    o2 = twin.reset(seed_key(1))[1]
    np.testing.assert_array_equal(o1, o2)


def test_sb3_vec_env_copy_continues_with_dead_agents_and_slot_attributes():
    vec = mjmarl.sb3_vec_env("coverage-16ag-hazards", 2, seed=5)
    vec.reset()
    vec.set_attr("tag", "mine", indices=[3])
    rng = np.random.default_rng(0)
    shape = (vec.num_envs,) + vec.action_space.shape
    for _ in range(300):  # until a drone is dead (random drones die after ~100 steps)
        vec.step(rng.uniform(-1, 1, shape).astype(np.float32))
        if not vec.alive.all():
            break
    assert not vec.alive.all(), "no drone died: the dead-agent mask was not exercised"
    twin = pickle.loads(pickle.dumps(vec))
    assert twin.get_attr("tag", [3]) == ["mine"]
    with pytest.raises(AttributeError, match="slot 2"):
        twin.get_attr("tag", [2])
    np.testing.assert_array_equal(twin.alive, vec.alive)
    for _ in range(30):
        a = rng.uniform(-1, 1, shape).astype(np.float32)
        o1, r1, d1, _ = vec.step(a)
        o2, r2, d2, _ = twin.step(a)
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_array_equal(r1, r2)
        np.testing.assert_array_equal(d1, d2)
        np.testing.assert_array_equal(twin.alive, vec.alive)


def test_parallel_env_copy_after_a_death_keeps_the_live_agents():
    env = mjmarl.parallel_env("coverage-16ag-hazards")
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    while len(env.agents) == len(env.possible_agents):
        env.step(random_actions(env, rng))
        assert env.agents, "the episode ended before a death"
    twin = copy.deepcopy(env)
    assert twin.agents == env.agents
    assert_same(play(twin, np.random.default_rng(2), 20), play(env, np.random.default_rng(2), 20))


def test_team_env_copy_continues():
    env = mjmarl.gym_env("picking-4ag", max_steps=20)
    env.reset(seed=2)
    rng = np.random.default_rng(0)
    acts = rng.uniform(-1, 1, (50,) + env.action_space.shape).astype(np.float32)
    env.step(acts[0])
    twin = copy.deepcopy(env)
    for a in acts[1:]:
        r1, r2 = env.step(a), twin.step(a)
        np.testing.assert_array_equal(r1[0], r2[0])
        assert r1[1:4] == r2[1:4]
        if r1[2] or r1[3]:
            env.reset(seed=7)
            twin.reset(seed=7)


CHILD = """
import pickle, sys
import numpy as np
env = pickle.load(open(sys.argv[1], "rb"))
rng = np.random.default_rng(1)
out = []
for _ in range(30):
    space = env.action_space(env.possible_agents[0])
    acts = {a: rng.uniform(-1, 1, space.shape).astype(np.float32) for a in env.agents}
    obs, rew, term, trunc, _ = env.step(acts)
    out.append((obs, rew))
    if not env.agents:
        env.reset()
pickle.dump(out, open(sys.argv[2], "wb"))
"""


@pytest.mark.slow
def test_a_plugin_task_env_unpickles_in_a_fresh_process(tmp_path, monkeypatch):
    """The task of a .py file next to its TOML (given as a relative path): the
    child process, in another working directory, loads the file itself."""
    monkeypatch.chdir(PLUGIN_TOML.parent)
    env = mjmarl.parallel_env(PLUGIN_TOML.name, max_steps=20)
    env.reset(seed=1)
    play(env, np.random.default_rng(0), 5)
    (tmp_path / "env.pkl").write_bytes(pickle.dumps(env))
    ref = [(o, r) for o, r, *_ in play(env, np.random.default_rng(1), 30)]
    subprocess.run(
        [sys.executable, "-c", CHILD, str(tmp_path / "env.pkl"), str(tmp_path / "out.pkl")],
        check=True,
        cwd=tmp_path,
    )
    got = pickle.loads((tmp_path / "out.pkl").read_bytes())
    for (o1, r1), (o2, r2) in zip(ref, got, strict=True):
        assert r1 == r2
        for a in o1:
            np.testing.assert_array_equal(o1[a], o2[a])

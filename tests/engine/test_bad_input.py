"""Bad input raises ValueError naming the problem (and the valid choices)."""

import numpy as np
import pytest

import mjmarl
from mjmarl.engine.registry import load_preset_file

from ..conftest import cached_batch, key


@pytest.fixture(scope="module")
def pz():
    env = mjmarl.parallel_env("picking-2ag-easy")
    return env


def fresh(pz):
    pz.reset(seed=0)
    return {a: np.zeros(3, np.float32) for a in pz.agents}


def test_wrong_action_shape_pz(pz):
    acts = fresh(pz)
    acts["robot_1"] = np.zeros(2, np.float32)
    with pytest.raises(ValueError, match=r"robot_1.*shape \(3,\)"):
        pz.step(acts)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_nonfinite_action_pz(pz, bad):
    acts = fresh(pz)
    acts["robot_0"] = np.array([0.0, bad, 0.0], np.float32)
    with pytest.raises(ValueError, match=r"robot_0.*NaN or inf"):
        pz.step(acts)


def test_unknown_and_missing_agent_pz(pz):
    acts = fresh(pz)
    acts["robot_7"] = np.zeros(3, np.float32)
    with pytest.raises(ValueError, match=r"unknown agent 'robot_7'.*robot_0, robot_1"):
        pz.step(acts)
    acts = fresh(pz)
    del acts["robot_1"]
    with pytest.raises(ValueError, match=r"no action for agent\(s\) robot_1"):
        pz.step(acts)


def test_wrong_dtype_pz(pz):
    acts = fresh(pz)
    acts["robot_0"] = np.array(["a", "b", "c"])
    with pytest.raises(ValueError, match=r"robot_0.*numeric"):
        pz.step(acts)


def test_not_a_dict_and_step_after_end(pz):
    pz.reset(seed=0)
    with pytest.raises(ValueError, match="dict"):
        pz.step([np.zeros(3)])
    while pz.agents:
        pz.step({a: np.zeros(3, np.float32) for a in pz.agents})
    with pytest.raises(ValueError, match="episode is over"):
        pz.step({})


def test_unknown_agent_space(pz):
    with pytest.raises(ValueError, match="unknown agent 'robot_9'"):
        pz.observation_space("robot_9")


def test_batched_action_checks():
    env = cached_batch("picking-4ag", 2)
    state, _ = env.reset(key(0))
    with pytest.raises(ValueError, match=r"shape .*\(2, 4, 3\), got \(2, 4, 2\)"):
        env.step(state, np.zeros((2, 4, 2), np.float32))
    a = np.zeros((2, 4, 3), np.float32)
    a[1, 2, 0] = np.nan
    with pytest.raises(ValueError, match="env 1, agent 2, channel 0"):
        env.step(state, a)
    with pytest.raises(ValueError, match="dtype"):
        env.step(state, np.zeros((2, 4, 3), bool))


def test_unknown_preset_suggests_closest():
    with pytest.raises(ValueError, match=r"preset 'picking-4a'.*Did you mean 'picking-4ag'"):
        mjmarl.make_batch("picking-4a")
    with pytest.raises(ValueError, match="Available presets: .*picking-8ag"):
        mjmarl.parallel_env("nonsense")


def test_unknown_override_key():
    with pytest.raises(ValueError, match=r"unknown config key 'n_agent'.*Did you mean 'n_agents'"):
        mjmarl.make_batch("picking-4ag", n_agent=3)


@pytest.mark.parametrize(
    "override,match",
    [
        ({"n_agents": 0}, r"n_agents=0 is invalid: it must be >= 1"),
        ({"n_agents": 2.5}, r"n_agents must be of type int"),
        ({"reward": "team"}, r"reward='team' is not allowed; choose one of 'individual', 'shared'"),
        ({"action_mode": "wheel"}, r"Did you mean 'wheels'"),
        ({"arena_size": (-1.0, 4.0)}, r"arena_size.*must be > 0.5"),
        ({"sight": float("nan")}, r"sight must be finite"),
        ({"force_coop": True, "max_item_level": 2}, r"force_coop needs max_item_level > "),
        ({"n_agents": 30, "n_items": 30}, r"spawn cells"),
        ({"max_steps": "10"}, r"max_steps must be of type int"),
    ],
)
def test_bad_config_values(override, match):
    with pytest.raises(ValueError, match=match):
        mjmarl.make_task("picking-4ag", **override)


def test_num_envs_and_backend_checked():
    with pytest.raises(ValueError, match="num_envs"):
        mjmarl.make_batch("picking-4ag", 0)
    with pytest.raises(ValueError, match=r"unknown backend 'cpux'.*Did you mean 'cpu'"):
        mjmarl.make_batch("picking-4ag", 1, backend="cpux")


def test_bad_reset_key():
    env = cached_batch("picking-4ag", 2)
    with pytest.raises(ValueError, match="PRNGKey"):
        env.reset(3)


def test_malformed_and_missing_preset_files(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("task = 'picking\n")
    with pytest.raises(ValueError, match="not valid TOML"):
        load_preset_file(bad)
    with pytest.raises(ValueError, match="does not exist"):
        load_preset_file(tmp_path / "missing.toml")
    other = tmp_path / "other.toml"
    other.write_text("task = 'pickin'\n")
    with pytest.raises(ValueError, match=r"task 'pickin'.*Did you mean 'picking'"):
        load_preset_file(other)
    typo = tmp_path / "typo.toml"
    typo.write_text("task = 'picking'\n[config]\nn_agnts = 2\n")
    with pytest.raises(ValueError, match="unknown config key 'n_agnts'"):
        mjmarl.make_task(str(typo))


from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from hypothesis.extra.numpy import arrays  # noqa: E402


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(arrays(np.float32, (2, 4, 3), elements=st.floats(-1e6, 1e6, width=32)))
def test_extreme_finite_actions_are_clipped_into_valid_obs(actions):
    env = cached_batch("picking-4ag", 2)
    state, _ = env.reset(key(0))
    for _ in range(3):
        state, obs, rew, *_ = env.step(state, actions)
        assert np.all(np.isfinite(obs)) and np.all(np.isfinite(rew))
        assert all(env.observation_space.contains(o) for o in obs.reshape(-1, obs.shape[-1]))


@settings(max_examples=30, deadline=None)
@given(
    arrays(
        np.float32,
        st.tuples(st.integers(1, 3), st.integers(1, 5), st.integers(1, 4)),
        elements=st.floats(allow_nan=True, allow_infinity=True, width=32),
    )
)
def test_random_action_arrays_step_or_raise_valueerror(actions):
    env = cached_batch("picking-4ag", 2)
    state, _ = env.reset(key(0))
    ok_shape = actions.shape == env.action_shape
    finite = bool(np.all(np.isfinite(actions)))
    if ok_shape and finite:
        env.step(state, actions)
    else:
        with pytest.raises(ValueError):
            env.step(state, actions)

"""Agent groups in the engine: the padded layout, its split and join, per-group checks."""

import jax.numpy as jnp
import numpy as np
import pytest

import mjmarl
from mjmarl.engine import seed_key
from mjmarl.tasks import Picking
from mjmarl.tasks.groups import AgentGroup, check_groups, padded_bounds

from ..groups_toy import SCOUT_DROP, TwoKinds


def _env(mode="unicycle", n=4, b=2):
    return mjmarl.BatchEnv(TwoKinds(Picking.Config(n_agents=n, action_mode=mode)), b)


def test_a_task_of_one_kind_has_one_group_named_after_its_agents():
    env = mjmarl.make_batch("coverage-4ag", 1)
    (g,) = env.groups
    assert (g.name, g.start, g.count, g.obs_dim) == ("drone", 0, 4, env.task.obs_dim)
    assert env.agent_names == [f"drone_{i}" for i in range(4)]
    state, obs = env.reset(seed_key(0))
    (part,) = env.split_obs(obs).values()
    np.testing.assert_array_equal(np.asarray(part), np.asarray(obs))


def test_groups_split_obs_by_their_own_columns_and_pad_with_zeros():
    env = _env(n=5)
    scout, picker = env.groups
    assert (scout.count, picker.count, scout.start, picker.start) == (2, 3, 0, 2)
    assert env.agent_names == ["scout_0", "scout_1", "picker_0", "picker_1", "picker_2"]
    d = env.task.obs_dim
    assert (scout.obs_dim, picker.obs_dim) == (d - SCOUT_DROP, d)
    state, obs = env.reset(seed_key(3))
    parts = env.split_obs(obs)
    assert parts["scout"].shape == (2, 2, d - SCOUT_DROP)
    assert parts["picker"].shape == (2, 3, d)
    np.testing.assert_array_equal(np.asarray(obs)[:, :2, d - SCOUT_DROP :], 0.0)
    np.testing.assert_array_equal(parts["picker"], np.asarray(obs)[:, 2:])
    with pytest.raises(ValueError, match="must end in"):
        env.split_obs(np.zeros((2, 5, d + 1)))


def test_join_actions_pads_the_channels_a_group_does_not_read():
    env = _env()
    rng = np.random.default_rng(0)
    scouts = rng.uniform(-1, 1, (2, 2, 2)).astype(np.float32)
    pickers = rng.uniform(-1, 1, (2, 2, 3)).astype(np.float32)
    a = env.join_actions({"picker": pickers, "scout": scouts})
    assert a.shape == env.action_shape and a.dtype == np.float32
    np.testing.assert_array_equal(a[:, :2, :2], scouts)
    np.testing.assert_array_equal(a[:, :2, 2], 0.0)
    np.testing.assert_array_equal(a[:, 2:], pickers)


@pytest.mark.parametrize(
    "bad, match",
    [
        ({"scout": np.zeros((2, 2, 2))}, r"group\(s\) \['picker'\] are missing"),
        (
            {"scout": np.zeros((2, 2, 2)), "picker": np.zeros((2, 2, 3)), "drone": 0},
            r"unknown agent group\(s\) \['drone'\]",
        ),
        ({"scout": np.zeros((2, 2, 3)), "picker": np.zeros((2, 2, 3))}, "'scout' must have shape"),
        (np.zeros((2, 4, 3)), "takes a dict"),
    ],
)
def test_join_actions_names_what_is_wrong(bad, match):
    with pytest.raises(ValueError, match=match):
        _env().join_actions(bad)


def test_discrete_actions_are_checked_against_each_agents_group():
    env = _env("discrete")
    state, _ = env.reset(seed_key(0))
    ok = env.join_actions({"scout": np.full((2, 2), 4), "picker": np.full((2, 2), 5)})
    env.step(state, ok)
    with pytest.raises(ValueError, match=r"agent 1 \(scout_1\) is outside 0..4"):
        env.step(state, env.join_actions({"scout": np.array([[0, 5]] * 2), "picker": ok[:, 2:]}))


def test_the_toy_task_ignores_a_scouts_padding_channel():
    """The padded channel is the task's to ignore: the toy task masks it."""
    task = _env().task
    a = jnp.ones((4, 3), jnp.float32)
    np.testing.assert_array_equal(np.asarray(task._no_scout_picks(a))[:, 2], [-1, -1, 1, 1])


def test_padded_bounds_cover_every_group_with_zero_for_padding():
    g1 = AgentGroup(
        "a",
        0,
        1,
        np.array([-2.0], np.float32),
        np.array([1.0], np.float32),
        np.zeros(1, np.float32),
        np.ones(1, np.float32),
    )
    g2 = AgentGroup(
        "b",
        1,
        2,
        np.array([-1.0, 3.0], np.float32),
        np.array([0.5, 4.0], np.float32),
        -np.ones(2, np.float32),
        np.ones(2, np.float32),
    )
    lo, hi = padded_bounds((g1, g2), "obs")
    np.testing.assert_array_equal(lo, [-2.0, 0.0])
    np.testing.assert_array_equal(hi, [1.0, 4.0])
    check_groups((g1, g2), 3, discrete=False)
    with pytest.raises(ValueError, match="cover 3 agents, the task has 4"):
        check_groups((g1, g2), 4, discrete=False)
    with pytest.raises(ValueError, match="tile the agent axis"):
        check_groups((g2, g1), 3, discrete=False)
    with pytest.raises(ValueError, match="distinct"):
        check_groups((g1, g1._replace(start=1)), 2, discrete=False)
    with pytest.raises(ValueError, match="n_discrete"):
        check_groups((g1, g2), 3, discrete=True)

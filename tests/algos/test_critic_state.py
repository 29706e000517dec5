"""The agent-specific critic input (``--critic-input agent-specific``): which observation
columns it drops, its shape, that it differs per agent, and that runs keep it."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjmarl.algos.mappo import Args, Runner, Setup
from mjmarl.algos.ppo import checkpoint as ckpt
from mjmarl.algos.ppo.critic_state import duplicated_columns, probe
from mjmarl.algos.ppo.state import critic_input
from mjmarl.engine import make_batch

PRESET = "picking-2ag-easy"


def test_duplicated_columns_are_state_copies_and_the_agent_id():
    """Synthetic samples of 2 agents: column 0 is each agent's x (state columns 0 and 3),
    1 a relative offset (in no state column), 2 a flag the samples never change,
    3-4 the one-hot id; only 0 and the id go."""
    rng = np.random.default_rng(0)
    m = 50
    gs = rng.normal(size=(m, 6))
    obs = np.zeros((m, 2, 5))
    obs[:, 0, 0], obs[:, 1, 0] = gs[:, 0], gs[:, 3]
    obs[:, :, 1] = rng.normal(size=(m, 2))
    obs[:, :, 2] = 0.0
    obs[:, 0, 3] = obs[:, 1, 4] = 1.0
    alive = np.ones((m, 2), bool)
    assert duplicated_columns(obs, gs, alive) == {0: "state[0, 3]", 3: "agent id", 4: "agent id"}
    # dead agents' samples do not count: garbage there does not hide a duplicate
    obs[:5, 1, 0] = 99.0
    alive[:5, 1] = False
    assert 0 in duplicated_columns(obs, gs, alive)
    # a column equal to the state for one agent only is agent-specific: kept
    obs[:, 1, 0] = rng.normal(size=m)
    assert 0 not in duplicated_columns(obs, gs, np.ones((m, 2), bool))


@pytest.mark.slow
def test_agent_specific_input_on_picking_drops_the_own_pose_and_id():
    """picking-2ag-easy (obs: own x, y, cos, sin, forward speed, yaw rate, level, then item
    and teammate slots, then the id; state 8 per robot, 4 per item): the own x, y, cos,
    sin and yaw rate are state copies; the forward speed is not (the state has vx, vy),
    nor the level (always 1 on this preset: never seen to vary, kept); every relative
    slot is kept."""
    env = make_batch(PRESET, 4)
    setup = Setup.make(Args(critic_input="agent-specific", num_envs=4), env)
    d, s, n = env.task.obs_dim, env.task.state_dim, env.n_agents
    dropped = set(range(d)) - set(setup.critic_obs_columns)
    assert dropped == {0, 1, 2, 3, 5, d - 2, d - 1}, sorted(dropped)
    assert setup.critic_dim == s + (d - len(dropped)) + n
    global_setup = Setup.make(Args(num_envs=4), env)
    assert global_setup.critic_dim == s + n and global_setup.critic_obs_columns == ()
    # the input: state, kept columns, id; no kept column copies a state column
    obs, gs, alive = probe(env.task)
    x = np.asarray(critic_input(setup, jnp.asarray(obs), jnp.asarray(gs)))
    assert x.shape == obs.shape[:2] + (setup.critic_dim,)
    np.testing.assert_array_equal(x[..., :s], np.broadcast_to(gs[:, None], (len(gs), n, s)))
    np.testing.assert_array_equal(x[..., -n:], np.broadcast_to(np.eye(n), (len(gs), n, n)))
    own = x[..., s:-n]
    np.testing.assert_array_equal(own, obs[..., list(setup.critic_obs_columns)])
    assert duplicated_columns(own, gs, alive) == {}
    # each agent's input holds its own view: agents differ beyond their ids
    assert np.mean(np.any(own[:, 0] != own[:, 1], -1)) > 0.9


@pytest.mark.slow
def test_a_checkpoint_keeps_the_agent_specific_columns(tmp_path):
    """The checkpoint stores the kept columns; a policy loads with them, and a resume whose
    env keeps other columns is refused."""
    args = Args(
        critic_input="agent-specific", num_envs=2, num_steps=4, total_timesteps=8,
        num_minibatches=1, update_epochs=1,
    )  # fmt: skip
    runner = Runner(PRESET, args, {"max_steps": 5})
    ts, carry = runner.init()
    path = tmp_path / ckpt.CHECKPOINT_NAME
    ckpt.save(path, runner, ts, carry, 0.0)
    meta = ckpt.read_meta(path)
    assert tuple(meta["critic_obs_columns"]) == runner.setup.critic_obs_columns
    assert meta["critic_dim"] == runner.setup.critic_dim
    env = make_batch(PRESET, 2, max_steps=5)
    state, obs = env.reset(jax.random.PRNGKey(0))
    np.testing.assert_array_equal(
        ckpt.load_policy(path, env)(state, obs), runner.greedy(ts, 0)(state, obs)
    )
    ts2, _, _ = ckpt.restore(path, runner, ts, carry)
    for a, b in zip(jax.tree.leaves(ts2.params), jax.tree.leaves(ts.params), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    runner.setup = dataclasses.replace(runner.setup, critic_obs_columns=(4, 7))
    with pytest.raises(ckpt.CheckpointError, match="keeps observation columns"):
        ckpt.restore(path, runner, ts, carry)


def test_agent_specific_needs_a_centralised_critic():
    with pytest.raises(ValueError, match="--critic-input agent-specific needs a centralised"):
        Args(algo="ippo", critic_input="agent-specific")

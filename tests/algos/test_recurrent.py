"""GRU policies (``--recurrent``): hidden-state resets, a memory task only a recurrent
policy solves, and a recurrent run's checkpoint and resume."""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjmarl.algos.mappo import Args, Runner, Setup, Transition, act, init_train_state, learn
from mjmarl.algos.ppo import checkpoint as ckpt
from mjmarl.algos.ppo.networks import Policy, RecurrentCritic, unroll
from mjmarl.algos.ppo.state import GreedyPolicy, act_recurrent, init_rnn, next_reset

from ..helpers import assert_trees_equal

PRESET = "picking-2ag-easy"


def test_a_reset_forgets_everything_before_it():
    """Unrolled over a sequence with a reset at step 3, the GRU's outputs from step 3 on are
    those of the tail alone from a zero carry; without the reset they depend on the head."""
    critic = RecurrentCritic((8, 16))
    h0 = jnp.zeros((2, 16))
    params = critic.init(jax.random.PRNGKey(0), h0, jnp.zeros((2, 5)), jnp.zeros((2,), bool))
    xs = jax.random.normal(jax.random.PRNGKey(1), (6, 2, 5))
    resets = jnp.zeros((6, 2), bool).at[3, 0].set(True)  # sequence 0 resets at step 3
    start = jax.random.normal(jax.random.PRNGKey(2), (2, 16))  # a carry from before
    _, carries, v = unroll(critic, params, start, xs, resets)
    _, _, tail = unroll(critic, params, h0, xs[3:], jnp.zeros((3, 2), bool))
    np.testing.assert_allclose(v[3:, 0], tail[:, 0], rtol=1e-5, atol=1e-6)
    assert not np.allclose(v[3:, 1], tail[:, 1], atol=1e-3)  # sequence 1 remembers
    assert carries.shape == (6, 2, 16)
    # an agent's state resets after its episode ends and while it is dead
    term = np.array([[False, True], [False, False]])
    done = np.array([False, True])
    np.testing.assert_array_equal(next_reset(term, done), [[False, True], [True, True]])


def test_greedy_recurrent_policy_resets_at_episode_starts():
    """The deterministic policy of a recurrent run carries each agent's state between calls
    and starts afresh where ``state.t == 0``."""
    args = Args(recurrent=True, hidden=(16,), num_envs=2, num_minibatches=1, norm_obs=False)
    policy = Policy(False, 2, (16,), -0.5, (-1.0, -1.0), (1.0, 1.0), recurrent=True)
    setup = Setup.build(args, policy, 1, 3, 1)
    ts = init_train_state(setup, jax.random.PRNGKey(0))
    # a head that reads the carry strongly, so that memory shows in the mean
    ts.params["actor"]["params"]["RecurrentNet_0"]["Dense_0"]["kernel"] *= 300.0

    class S:  # what GreedyPolicy reads of an env state
        def __init__(self, t):
            self.t = np.array(t)

    g = GreedyPolicy(setup, ts.params["actor"], ts.obs_stats, np.float32)
    obs = np.random.default_rng(0).normal(size=(2, 1, 3)).astype(np.float32)
    first = g(S([0, 0]), obs)
    second = g(S([1, 1]), obs)  # same obs, a carry from the first step
    assert not np.allclose(first, second)
    mixed = g(S([0, 2]), obs)  # env 0 starts an episode, env 1 goes on
    np.testing.assert_allclose(mixed[0], first[0], rtol=1e-6)
    assert not np.allclose(mixed[1], first[1])


# ------------------------------------------------------------------ a memory task
CUE_DELAY = 4  # steps per episode: the cue shows at step 0, the answer counts at step 3


def _memory_update(setup: Setup, ts, env):
    """One rollout of the memory task and its learn step.  Each episode shows a cue of +-1
    at its first step (then zeros); the last step pays 1 if the action (Discrete(2)) is
    1 for a positive cue, 0 for a negative one.  Without memory the best is 0.5."""
    b = setup.args.num_envs
    t, cue, key, rnn = env

    def obs_of(t, cue):
        first = (t == 0).astype(jnp.float32)
        return jnp.stack([cue * first, first], -1)[:, None, :]  # (B, 1, 2)

    def step(c, _):
        ts, t, cue, key, rnn = c
        obs, gs = obs_of(t, cue), jnp.zeros((b, 1))
        if setup.recurrent:
            reset = rnn.reset
            ts, raw, a, rnn = act_recurrent(setup, ts, obs, gs, rnn)
        else:
            reset = None
            ts, raw, a = act(setup, ts, obs)
        last = t == CUE_DELAY - 1
        r = jnp.where(last, (a[:, 0] == (cue > 0)).astype(jnp.float32), 0.0)[:, None]
        key, k = jax.random.split(key)
        new_cue = jnp.where(jax.random.bernoulli(k, 0.5, (b,)), 1.0, -1.0)
        t2, cue2 = jnp.where(last, 0, t + 1), jnp.where(last, new_cue, cue)
        term, alive = last[:, None], jnp.ones((b, 1), bool)
        tr = Transition(obs, gs, raw, r, term, last, obs_of(t + 1, cue), gs, alive, r, r, reset)
        if setup.recurrent:
            rnn = rnn._replace(reset=next_reset(term, last))
        return (ts, t2, cue2, key, rnn), tr

    (ts, t, cue, key, rnn2), traj = jax.lax.scan(
        step, (ts, t, cue, key, rnn), None, setup.args.num_steps
    )
    ts, metrics = learn(setup, ts, traj, rnn)
    return ts, (t, cue, key, rnn2), metrics


def _train_memory(recurrent: bool, updates: int):
    args = Args(
        recurrent=recurrent, num_envs=32, num_steps=2 * CUE_DELAY,
        total_timesteps=32 * 2 * CUE_DELAY * updates, num_minibatches=2, update_epochs=4,
        learning_rate=3e-3, hidden=(32,), norm_obs=False, gamma=0.99,
    )  # fmt: skip
    setup = Setup.build(args, Policy(True, 2, (32,), recurrent=recurrent), 1, 2, 1)
    ts = init_train_state(setup, jax.random.PRNGKey(0))
    b = args.num_envs
    cue = jnp.where(jax.random.bernoulli(jax.random.PRNGKey(1), 0.5, (b,)), 1.0, -1.0)
    rnn = init_rnn(setup, (b, 1)) if recurrent else None
    env = (jnp.zeros((b,), jnp.int32), cue, jax.random.PRNGKey(2), rnn)
    update = jax.jit(partial(_memory_update, setup))
    returns = []
    for _ in range(updates):
        ts, env, m = update(ts, env)
        returns.append(float(m["charts/episode_return"]))
    return float(np.mean(returns[-10:]))


@pytest.mark.slow
def test_only_the_gru_policy_solves_the_memory_task():
    """Measured (seed 0, 120 updates of 64 episodes): the GRU policy's mean return over
    the last 10 updates is about 1.0, the MLP's stays at the 0.5 of guessing."""
    gru, mlp = _train_memory(True, 120), _train_memory(False, 120)
    print(f"memory task: GRU {gru:.3f}, MLP {mlp:.3f}")
    assert gru > 0.9 and mlp < 0.65, (gru, mlp)


# ------------------------------------------------------------------ a recurrent run


@pytest.mark.slow
def test_recurrent_run_checkpoint_and_resume(tmp_path):
    """A CPU run with --recurrent: its rollout resets hidden states after each episode's
    end; the checkpoint (which holds the hidden states) resumes exactly and its policy
    loads with the same actions."""
    args = Args(
        recurrent=True, num_envs=4, num_steps=8, total_timesteps=3 * 32, num_minibatches=2,
        update_epochs=1, hidden=(16, 16),
    )  # fmt: skip
    over = {"max_steps": 5}
    runner = Runner(PRESET, args, over)
    ts, carry = runner.init()
    assert np.asarray(carry.rnn.reset).all()  # every agent starts afresh
    ts1, carry1, traj = runner._rollout_cpu(ts, carry)
    reset, term, done = (np.asarray(x)[0] for x in (traj.reset, traj.terminated, traj.done))
    assert reset[0].all()
    np.testing.assert_array_equal(reset[1:], term[:-1] | done[:-1, :, None])
    assert done[4].all() and reset[5].all() and not reset[1:5].any()  # 5-step episodes
    # update, checkpoint, update  ==  restore, update
    ts, _ = runner._learn(ts1, traj, carry.rnn)
    carry = carry1
    path = tmp_path / ckpt.CHECKPOINT_NAME
    ckpt.save(path, runner, ts, carry, 0.0)
    ts_a, carry_a, _ = runner.update(ts, carry)
    again = Runner(PRESET, args, over)
    t0, c0 = again.init()
    ts_r, carry_r, _ = ckpt.restore(path, again, t0, c0)
    ts_b, carry_b, _ = again.update(ts_r, carry_r)
    assert_trees_equal((ts_a, carry_a.rnn), (ts_b, carry_b.rnn))
    from mjmarl.engine import make_batch

    env = make_batch(PRESET, 2, **over)
    state, obs = env.reset(jax.random.PRNGKey(0))
    direct, loaded = runner.greedy(ts, 0), ckpt.load_policy(path, env)  # the saved seed
    for _ in range(6):  # across an episode end (t == 0 again after 5 steps)
        a, b = direct(state, obs), loaded(state, obs)
        np.testing.assert_array_equal(a, b)
        state, obs, *_ = env.step(state, a)


@pytest.mark.slow
def test_recurrent_mjx_update_runs_on_cpu():
    """The fused MJX update with GRUs (rollout scan carrying the hidden states, then the
    sequence minibatches), twice: the donated carry goes round."""
    args = Args(
        recurrent=True, backend="mjx", num_envs=2, num_steps=4, total_timesteps=16,
        num_minibatches=2, update_epochs=1, hidden=(16, 16),
    )  # fmt: skip
    runner = Runner(PRESET, args, {"max_steps": 3})
    ts, carry = runner.init()
    for _ in range(2):
        ts, carry, metrics = runner.update(ts, carry)
    assert np.asarray(ts.update).tolist() == [2]
    # 8 steps of 3-step episodes: the next step (t = 2) goes on, no reset pending
    np.testing.assert_array_equal(np.asarray(carry.state.t), [[2, 2]])
    assert not np.asarray(carry.rnn.reset).any() and np.asarray(carry.rnn.actor).any()
    for name, v in metrics.items():
        assert np.isfinite(np.asarray(v)).all(), name

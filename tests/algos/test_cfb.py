"""CPPO-CFB's counterfactual baseline: closed forms on a matrix game, the sampled estimate
for boxes, and learning a one-step cooperative matrix game (the climbing game)."""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjmarl.algos.mappo import Args, Setup, Transition, act, init_train_state, learn
from mjmarl.algos.ppo import cfb
from mjmarl.algos.ppo.networks import Policy

#: Claus & Boutilier's climbing game (/10): the optimum (0, 0) is guarded by -3 on
#: both sides, so independent learners drift to the safe (2, 2) or (1, 1)
CLIMB = np.array([[1.1, -3.0, 0.0], [-3.0, 0.7, 0.6], [0.0, 0.0, 0.5]], np.float32)


def _linear_policy(probs: np.ndarray) -> tuple[Policy, dict]:
    """A Categorical policy without hidden layers whose action probabilities for the
    observation one-hot(i) are ``probs[i]``."""
    policy = Policy(True, probs.shape[1], ())
    params = policy.init(jax.random.PRNGKey(0), probs.shape[0])
    params = jax.tree.map(jnp.zeros_like, params)
    params["params"]["MLP_0"]["Dense_0"]["kernel"] = jnp.log(jnp.asarray(probs))
    return policy, params


def _table_q(payoff):
    """Q of the matrix game, fed exactly: agent i's input is (one-hot id, own action,
    the other's action); Q = payoff[u0, u1] whichever agent asks."""
    p = jnp.asarray(payoff)
    k = p.shape[0]

    def q_of(x):
        ident, own, other = x[..., :2], x[..., 2 : 2 + k], x[..., 2 + k :]
        q0 = jnp.einsum("...a,ab,...b->...", own, p, other)  # agent 0: own = u0
        q1 = jnp.einsum("...a,ab,...b->...", other, p, own)  # agent 1: own = u1
        return jnp.where(ident[..., 0] > 0.5, q0, q1)

    return q_of


def test_discrete_baseline_is_the_closed_form_on_a_matrix_game():
    """For every joint action (u0, u1) of a 3x3 game with fixed policies p0, p1:
    A_0 = P[u0, u1] - sum_a p0[a] P[a, u1] and A_1 = P[u0, u1] - sum_a p1[a] P[u0, a]."""
    rng = np.random.default_rng(0)
    payoff = rng.normal(size=(3, 3)).astype(np.float32)
    probs = np.array([[0.2, 0.5, 0.3], [0.6, 0.1, 0.3]], np.float32)
    policy, params = _linear_policy(probs)
    u = np.array([(a, b) for a in range(3) for b in range(3)], np.int32)  # (9, 2) joint actions
    obs = jnp.broadcast_to(jnp.eye(2), (9, 2, 2))
    enc = cfb.encode(policy, jnp.asarray(u), jnp.ones((9, 2), bool))
    cand, weight = cfb.candidates(policy, params, obs, None, 1)
    assert cand.shape == (3, 9, 2, 3) and weight.shape == (3, 9, 2)
    np.testing.assert_allclose(weight[:, 0], probs.T, rtol=1e-6)  # the policy's probabilities
    q_of = _table_q(payoff)
    q_taken = q_of(cfb.q_input(obs, enc, enc))
    adv = q_taken - cfb.baseline(q_of, obs, enc, cand, weight)
    want_q = payoff[u[:, 0], u[:, 1]]
    want_a0 = want_q - probs[0] @ payoff[:, u[:, 1]]
    want_a1 = want_q - (payoff[u[:, 0], :] * probs[1]).sum(-1)
    np.testing.assert_allclose(q_taken, np.stack([want_q, want_q], -1), rtol=1e-6)
    np.testing.assert_allclose(adv, np.stack([want_a0, want_a1], -1), rtol=1e-5, atol=1e-6)
    # the same through the closed-form helper on every alternative's Q
    q_alt = jax.vmap(lambda own: q_of(cfb.q_input(obs, own, enc)))(cand)
    np.testing.assert_allclose(cfb.counterfactual_advantage(q_taken, q_alt, weight), adv)
    # the baseline of each agent averages over its own action under its own policy only:
    # its expectation under that policy is 0
    for i in range(2):
        a = np.asarray(adv[:, i]).reshape(3, 3)  # [u0, u1]
        mean = probs[0] @ a if i == 0 else a @ probs[1]
        np.testing.assert_allclose(mean, 0.0, atol=1e-6)


def test_joint_action_input_puts_the_own_action_first_then_the_others():
    enc = jnp.arange(3 * 2, dtype=jnp.float32).reshape(1, 3, 2)  # 3 agents, E = 2
    j = np.asarray(cfb.joint_actions(enc, enc))[0]
    np.testing.assert_array_equal(j[0], [0, 1, 2, 3, 4, 5])
    np.testing.assert_array_equal(j[1], [2, 3, 0, 1, 4, 5])
    np.testing.assert_array_equal(j[2], [4, 5, 0, 1, 2, 3])
    dead = cfb.encode(Policy(True, 4, ()), jnp.array([[1, 3]]), jnp.array([[True, False]]))
    np.testing.assert_array_equal(dead, [[[0, 1, 0, 0], [0, 0, 0, 0]]])  # dead: no action


def test_sampled_baseline_of_a_gaussian_policy_estimates_the_expectation():
    """Boxes: Q linear in the own (clipped) action, a narrow Gaussian far from the clip:
    the K-sample baseline is unbiased and converges to Q at the policy's mean."""
    policy = Policy(False, 2, (), -2.0, (-1.0, -1.0), (1.0, 1.0))  # std 0.135
    params = policy.init(jax.random.PRNGKey(0), 1)
    params = jax.tree.map(jnp.zeros_like, params)
    params["params"]["log_std"] = jnp.full((2,), -2.0)
    params["params"]["MLP_0"]["Dense_0"]["bias"] = jnp.array([0.3, -0.2])  # the mean
    obs = jnp.zeros((5, 1, 1))
    w = jnp.array([2.0, -1.0])

    def q_of(x):  # c_in (1), own action (2): Q = w . a
        return x[..., 1:3] @ w

    enc = jnp.zeros((5, 1, 2))
    exact = float(w @ jnp.array([0.3, -0.2]))
    big = cfb.baseline(
        q_of, obs, enc, *cfb.candidates(policy, params, obs, jax.random.key(1), 4096)
    )
    np.testing.assert_allclose(big, exact, atol=0.01)
    small = [
        cfb.baseline(q_of, obs, enc, *cfb.candidates(policy, params, obs, jax.random.key(s), 8))
        for s in range(200)
    ]
    assert float(np.std(small)) > 0.01  # a real estimate: it varies ...
    np.testing.assert_allclose(np.mean(small), exact, atol=0.01)  # ... around the expectation


def _matrix_game_update(setup: Setup, payoff, ts):
    """One rollout of ``num_steps`` one-step episodes of the matrix game and its learn step."""
    b, n = setup.args.num_envs, 2
    obs = jnp.broadcast_to(jnp.eye(n), (b, n, n))
    p = jnp.asarray(payoff)

    def step(ts, _):
        ts, raw, actions = act(setup, ts, obs)
        r = jnp.broadcast_to(p[actions[:, 0], actions[:, 1]][:, None], (b, n))
        ones, zs = jnp.ones((b, n), bool), jnp.zeros((b, 1))
        tr = Transition(obs, zs, raw, r, ones, ones[:, 0], obs, zs, ones, r, r)
        return ts, tr

    ts, traj = jax.lax.scan(step, ts, None, setup.args.num_steps)
    return learn(setup, ts, traj)


def _train_matrix_game(algo: str, payoff, updates: int, seed: int = 0, **kw):
    kw = dict(
        algo=algo, num_envs=32, num_steps=4, total_timesteps=32 * 4 * updates,
        num_minibatches=2, update_epochs=4, learning_rate=3e-3, ent_coef=0.01,
        hidden=(32,), norm_obs=False,
    ) | kw  # fmt: skip
    args = Args(**kw)
    policy = Policy(True, payoff.shape[0], args.hidden)
    setup = Setup.build(args, policy, 2, 2, 1)
    ts = init_train_state(setup, jax.random.PRNGKey(seed))
    update = jax.jit(partial(_matrix_game_update, setup, payoff))
    for _ in range(updates):
        ts, metrics = update(ts)
    logits = policy.module.apply(ts.params["actor"], jnp.eye(2))
    return setup, ts, np.asarray(jax.nn.softmax(logits, -1)), metrics


@pytest.mark.slow
def test_cppo_cfb_learns_the_climbing_game_and_its_q():
    """Measured (seeds 0-2, 150 updates of 128 one-step episodes): CPPO-CFB settles on
    the equilibrium (1, 1) (payoff 0.7; MAPPO the same; with ``--cfb-advantage q`` one
    seed in three finds the optimum 1.1, two the safe 0.5); a random policy earns
    -0.34.  The test asserts a pure equilibrium on the diagonal and the critic's
    Q(s, u) of that joint action equal to its payoff."""
    from mjmarl.algos.ppo import normalize as norm

    setup, ts, probs, _ = _train_matrix_game("cppo-cfb", CLIMB, 100)
    a0, a1 = probs.argmax(-1)
    played = float(probs[0] @ CLIMB @ probs[1])  # expected payoff of the final policies
    assert played > float(CLIMB.mean()) + 0.8, (probs, played)
    assert a0 == a1 and probs.max(-1).min() > 0.8, probs
    eye = jnp.eye(3)
    for i, ident in enumerate(eye[:2]):  # gs (0), id, own action, the other's
        x = jnp.concatenate([jnp.zeros(1), ident[:2], eye[a0], eye[a1]])
        q = norm.denormalize(ts.value_stats, setup.critic.apply(ts.params["critic"], x[None]))
        np.testing.assert_allclose(q[0], CLIMB[a0, a1], atol=0.1, err_msg=f"agent {i}")


@pytest.mark.slow
def test_cppo_cfb_trains_on_a_preset_and_its_checkpoint_loads(tmp_path):
    """``mjmarl train --algo cppo-cfb`` on picking-2ag-easy with continuous actions (the
    sampled baseline; the matrix game runs the exact one): a run folder whose checkpoint
    drives the same greedy policy."""
    from mjmarl.algos.ppo.checkpoint import load_policy, read_meta
    from mjmarl.engine import make_batch
    from mjmarl.tools import runs

    args = Args(
        algo="cppo-cfb", total_timesteps=2 * 8 * 16, num_envs=8, num_steps=16,
        num_minibatches=2, update_epochs=2, eval_episodes=4, video=False, progress=False,
        cfb_samples=3, set=("max_steps=12",), out_dir=str(tmp_path),
    )  # fmt: skip
    r = runs.train("cppo-cfb", "picking-2ag-easy", args)
    assert r.finished and np.isfinite(r.eval_returns).all()
    meta = read_meta(r.checkpoint)
    assert meta["algo"] == "cppo-cfb"
    critic = r.result.train_state.params["critic"]["params"]["MLP_0"]["Dense_0"]["kernel"]
    assert critic.shape[1] == meta["critic_dim"] + 2 * 3  # critic input, the joint action
    env = make_batch("picking-2ag-easy", 3, max_steps=12)
    state, obs = env.reset(jax.random.PRNGKey(0))
    np.testing.assert_array_equal(
        load_policy(tmp_path, env)(state, obs), r.result.policy(0)(state, obs)
    )

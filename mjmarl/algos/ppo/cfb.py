"""The counterfactual baseline of ``--algo cppo-cfb`` (COMA's baseline inside PPO).

The critic is a **centralised Q-function** ``Q(s, u)``: the MLP of
:class:`~.networks.Critic` on agent ``i``'s critic input (the global state with
its one-hot id, or the agent-specific state of ``--critic-input``) followed by
the joint action, **own action first, then the other agents' in agent order**
(:func:`joint_actions`).  Actions enter as one-hot vectors (``Discrete(k)``)
or as the clipped normalised Gaussian sample ``clip(u, -1, 1)`` (boxes); a
dead agent's action is all zeros.

Agent ``i``'s **counterfactual baseline** is the expectation of ``Q`` over its
own action under its policy, the others' actions fixed::

    b_i(s, u) = sum_a pi_i(a | o_i) Q(s, (u_-i, a))       (discrete: exact, k terms)
    b_i(s, u) ~ 1/K sum_k Q(s, (u_-i, a_k)), a_k ~ pi_i     (boxes: K samples, --cfb-samples)

and its advantage is ``A_i = Q(s, u) - b_i(s, u)`` (``--cfb-advantage q``), or,
the default ``return``, ``G_i - b_i(s, u)`` with ``G_i`` the Q(lambda) return
below: the same baseline (it does not depend on agent ``i``'s own action, so
the policy gradient stays unbiased) subtracted from a lower-bias estimate of
``Q(s, u)``.  Either way the other agents' actions are held fixed, which is
what credits agent ``i`` with its own contribution to a shared reward.

**Training Q.** ``Q(s_t, u_t)`` is fitted to the GAE recursion of
:func:`~.gae.gae` with ``values = Q(s_t, u_t)`` and
``next_values = b(s_{t+1}, u'_{t+1})``, where ``u'`` are actions sampled from
the current policy at the state reached (``final_obs``; the rollout's own next
actions are not known there at truncations and at the rollout's end)::

    G_t = r_t + gamma * b_{t+1} + gamma * lambda * (G_{t+1} - Q(s_{t+1}, u_{t+1}))

an expected-SARSA(lambda) target of ``Q^pi`` (0 after a termination, cut at
resets).  Value normalisation, value clipping and the PPO loss are MAPPO's:
the minibatch's critic input simply holds the joint action too.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from mjmarl.algos.ppo import normalize as norm
from mjmarl.algos.ppo.state import normalized_inputs


def action_dim(policy) -> int:
    """Width of one agent's action encoding: k (one-hot) or the action channels."""
    return int(policy.n)


def encode(policy, raw, alive):
    """Actions as critic inputs, (..., N, E): one-hot or ``clip(raw, -1, 1)``; zero where
    ``alive`` (..., N) is False."""
    if policy.discrete:
        enc = jax.nn.one_hot(raw, policy.n, dtype=jnp.float32)
    else:
        enc = jnp.clip(raw, -1.0, 1.0).astype(jnp.float32)
    return jnp.where(alive[..., None], enc, 0.0)


def others_index(n: int) -> np.ndarray:
    """(N, N - 1) indices of the other agents of each agent, in agent order."""
    return np.array([[j for j in range(n) if j != i] for i in range(n)], np.int32).reshape(n, n - 1)


def others(enc):
    """The other agents' encoded actions of each agent, flat: (..., N, E) -> (..., N, (N-1) E)."""
    n = enc.shape[-2]
    sel = enc[..., others_index(n), :]  # (..., N, N - 1, E)
    return sel.reshape(sel.shape[:-2] + (-1,))


def joint_actions(own, enc):
    """Each agent's joint action input: its ``own`` (..., N, E) encoding, then the others'
    from ``enc`` (..., N, E): (..., N, N E)."""
    return jnp.concatenate([own, others(enc)], -1)


def q_input(c_in, own, enc):
    """Critic inputs (..., N, C) followed by the joint actions of :func:`joint_actions`."""
    return jnp.concatenate([c_in, joint_actions(own, enc)], -1)


def candidates(policy, actor_params, obs_in, key, n_samples: int):
    """Agent ``i``'s own alternative actions and their weights in the baseline:
    ``(enc (M, ..., N, E), weight (M, ..., N))``; M = k actions with their
    probabilities (discrete), or ``n_samples`` samples of the policy with weight 1/M."""
    if policy.discrete:
        logits = policy.module.apply(actor_params, obs_in)  # (..., N, k)
        probs = jax.nn.softmax(logits, -1)
        return _one_hots(policy.n, logits.shape), jnp.moveaxis(probs, -1, 0)
    keys = jax.random.split(key, n_samples)
    raw = jax.vmap(lambda k: policy.sample(actor_params, obs_in, k))(keys)
    enc = jnp.clip(raw, -1.0, 1.0).astype(jnp.float32)
    return enc, jnp.full(raw.shape[:-1], 1.0 / n_samples, jnp.float32)


def _one_hots(k: int, shape) -> jax.Array:
    """(k, *shape) where entry m is the one-hot of action m on the last axis (of size k)."""
    eye = jnp.eye(k, dtype=jnp.float32).reshape((k,) + (1,) * (len(shape) - 1) + (k,))
    return jnp.broadcast_to(eye, (k,) + tuple(shape))


def baseline(q_of, c_in, enc, cand, weight):
    """``sum_m weight_m Q(s, (u_-i, cand_m))`` per agent, (..., N).

    ``q_of(x)`` is Q on inputs ``x`` (..., N, C + N E) in real units; ``cand``
    (M, ..., N, E) and ``weight`` (M, ..., N) come from :func:`candidates`."""
    q_cf = jax.vmap(lambda own: q_of(q_input(c_in, own, enc)))(cand)  # (M, ..., N)
    return jnp.sum(weight * q_cf, 0)


def counterfactual_advantage(q_taken, q_alternatives, weight):
    """``Q(s, u) - sum_m weight_m Q(s, (u_-i, a_m))``: q_taken (..., N), q_alternatives and
    weight (M, ..., N).  The closed form the baseline computes (tests use it)."""
    return q_taken - jnp.sum(weight * q_alternatives, 0)


def values_and_baselines(setup, ts, traj, c_in, c_next, obs_in, key):
    """``(Q(s_t, u_t), b(s_t, u_t), b(s_{t+1}, u'), q inputs)`` of a rollout, real units.

    ``c_in`` / ``c_next``: normalised critic inputs of the steps and of the states
    reached; ``u'`` are actions sampled from the policy at ``final_obs``."""
    policy, critic = setup.policy, setup.critic
    actor_p, critic_p = ts.params["actor"], ts.params["critic"]
    m = setup.args.cfb_samples

    def q_of(x):
        return norm.denormalize(ts.value_stats, critic.apply(critic_p, x))

    k_next, k_cand, k_cand_next = jax.random.split(key, 3)
    enc = encode(policy, traj.raw_action, traj.alive)
    q_in = q_input(c_in, enc, enc)
    q_taken = q_of(q_in)
    cand, weight = candidates(policy, actor_p, obs_in, k_cand, m)
    b = baseline(q_of, c_in, enc, cand, weight)

    next_in = normalized_inputs(setup, ts.obs_stats, traj.final_obs)
    raw_next = policy.sample(actor_p, next_in, k_next)
    enc_next = encode(policy, raw_next, ~traj.terminated)
    cand_n, weight_n = candidates(policy, actor_p, next_in, k_cand_next, m)
    b_next = baseline(q_of, c_next, enc_next, cand_n, weight_n)
    return q_taken, b, b_next, q_in

"""One PPO update of one seed from a rollout: values, GAE, value normalisation, and
``update_epochs`` epochs of shuffled minibatches of :func:`~.losses.ppo_loss` with Adam.

Recurrent runs unroll the GRUs over the rollout from its first hidden states and
shuffle whole agent sequences (:func:`~.losses.recurrent_ppo_loss`); cppo-cfb
values the steps with its Q critic and counterfactual baselines (:mod:`.cfb`).

With camera images the networks' passes over the whole rollout (the old log
probabilities, IPPO's values, cppo-cfb's baselines) run in chunks of
``T // num_minibatches`` steps (:func:`over_steps`), so that the image encoder's
activations are live for about one minibatch of samples at a time, as in the
minibatch updates, never for the whole rollout."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import optax

from mjmarl.algos.ppo import cfb
from mjmarl.algos.ppo import normalize as norm
from mjmarl.algos.ppo.gae import gae
from mjmarl.algos.ppo.losses import Minibatch, ppo_loss, recurrent_ppo_loss
from mjmarl.algos.ppo.networks import unroll
from mjmarl.algos.ppo.state import (
    RNNCarry,
    Setup,
    TrainState,
    Transition,
    critic_input,
    normalized_inputs,
    updated_stats,
)
from mjmarl.engine import multidevice as md


def _masked_var(x, mask):
    n = jnp.maximum(jnp.sum(mask), 1)
    mean = jnp.sum(jnp.where(mask, x, 0.0)) / n
    return jnp.sum(jnp.where(mask, (x - mean) ** 2, 0.0)) / n


def _split_samples(setup: Setup, mbs: Minibatch) -> Minibatch:
    """Several devices: each minibatch's samples split over the devices (axis 1 of
    the (num_minibatches, mb_size, ...) arrays), so that every device computes the
    loss of its share and XLA all-reduces the gradients.  One device: ``mbs``."""
    mesh = setup.mesh
    if mesh is None or mbs.mask.shape[1] % mesh.size:
        return mbs
    return jax.lax.with_sharding_constraint(mbs, md.env_sharding(mesh, 1))


def over_steps(setup: Setup, images: bool, fn, *xs):
    """``fn(*xs)`` of rollout inputs with a leading T axis (pytrees: dict observations,
    a Transition).  With ``images`` (the inputs hold camera images that ``fn`` encodes),
    ``fn`` runs on chunks of ``T // num_minibatches`` steps in turn (``lax.map``): about
    one minibatch of samples each.  One pass over the whole rollout would hold the
    first conv layer's float32 output of every sample at once: at B = 1,024, T = 64,
    4 agents and 64x64 RGB that is 16 GiB, and 3 such runs did not fit one 80 GB card
    (``tests/algos/test_camera_train.py`` checks the compiled learn step's temporary
    memory).  ``fn`` must treat steps independently (every caller's does); with
    ``images`` it always sees one step's inputs (vmapped), also when one chunk holds
    the whole rollout (``num_minibatches=1``).  Without images: one call of the
    whole rollout, as before."""
    if not images:
        return fn(*xs)
    t = jax.tree.leaves(xs)[0].shape[0]
    chunk = min(t, max(1, t // setup.args.num_minibatches))
    return jax.lax.map(lambda x: fn(*x), xs, batch_size=chunk)


def _recurrent_values(setup: Setup, ts: TrainState, traj: Transition, obs_in, c_in, c_next, rnn0):
    """``(values, next values, old log-probabilities)`` of a recurrent rollout: the GRUs
    unrolled from the rollout's first carries ``rnn0``; a state reached is valued by one
    more critic step from the carry after the step that reached it."""
    policy, critic = setup.policy, setup.critic
    _, _, out = unroll(policy.module, ts.params["actor"], rnn0.actor, obs_in, traj.reset)
    old_logp, _ = policy.log_prob_entropy_from(out, traj.raw_action)
    _, carries, v = unroll(critic, ts.params["critic"], rnn0.critic, c_in, traj.reset)
    _, v_next = critic.apply(ts.params["critic"], carries, c_next, jnp.zeros_like(traj.reset))
    return norm.denormalize(ts.value_stats, v), norm.denormalize(ts.value_stats, v_next), old_logp


def _gradient_step(setup: Setup, carry, loss_fn, *loss_args):
    """One optimiser step on ``loss_fn(params, *loss_args, setup.loss)`` (returns
    ``(loss, metrics)``): ``((params, opt_state), metrics)`` with the total loss and
    gradient norm added to the metrics."""
    params, opt_state = carry
    grad_fn = jax.value_and_grad(loss_fn, has_aux=True)
    (loss, metrics), grads = grad_fn(params, *loss_args, setup.loss)
    updates, opt_state = setup.optimizer.update(grads, opt_state, params)
    params = optax.apply_updates(params, updates)
    metrics = {**metrics, "loss/total": loss, "loss/grad_norm": optax.tree.norm(grads)}
    return (params, opt_state), metrics


def _sequence_epochs(setup: Setup, ts: TrainState, samples: Minibatch, reset, rnn0, key):
    """``update_epochs`` epochs of minibatches of whole agent sequences (recurrent runs):
    the B * N sequences of T steps are shuffled and split into ``num_minibatches``
    (agent groups: the B env sequences, each of every agent)."""
    a = setup.args
    t = reset.shape[0]
    lead = reset.shape[1:-1] if setup.grouped else reset.shape[1:]
    n_seq = math.prod(lead)

    def seqs(x):  # (T, B, N, ...) -> (T, B * N, ...)
        return x.reshape((t, n_seq) + x.shape[1 + len(lead) :])

    samples, reset = jax.tree.map(seqs, samples), seqs(reset)
    h_a, h_c = (h.reshape((n_seq,) + h.shape[len(lead) :]) for h in (rnn0.actor, rnn0.critic))
    mb = n_seq // a.num_minibatches

    def minibatch_step(carry, batch):
        mbatch, r, ha, hc = batch
        return _gradient_step(
            setup, carry, recurrent_ppo_loss, mbatch, r, ha, hc, setup.policy, setup.critic
        )

    def epoch(carry, k):
        perm = jax.random.permutation(k, n_seq)

        def split_t(x):  # (T, n_seq, ...) -> (num_minibatches, T, mb, ...)
            x = x[:, perm].reshape((t, a.num_minibatches, mb) + x.shape[2:])
            return jnp.swapaxes(x, 0, 1)

        def split(x):  # (n_seq, ...) -> (num_minibatches, mb, ...)
            return x[perm].reshape((a.num_minibatches, mb) + x.shape[1:])

        batches = (jax.tree.map(split_t, samples), split_t(reset), split(h_a), split(h_c))
        return jax.lax.scan(minibatch_step, carry, batches)

    (params, opt_state), metrics = jax.lax.scan(
        epoch, (ts.params, ts.opt_state), jax.random.split(key, a.update_epochs)
    )
    return params, opt_state, metrics


def _sample_epochs(setup: Setup, ts: TrainState, samples: Minibatch, key):
    """``update_epochs`` epochs of ``num_minibatches`` shuffled minibatches of samples
    (agent groups: a sample is one env step of every agent, the agent axis kept)."""
    a = setup.args
    mask = samples.mask
    lead = mask.ndim - 1 if setup.grouped else mask.ndim
    n = math.prod(mask.shape[:lead])
    samples = jax.tree.map(lambda x: x.reshape((n,) + x.shape[lead:]), samples)
    mb_size = n // a.num_minibatches

    def minibatch_step(carry, mb: Minibatch):
        return _gradient_step(setup, carry, ppo_loss, mb, setup.policy, setup.critic)

    def epoch(carry, key):
        perm = jax.random.permutation(key, n)
        mbs = jax.tree.map(
            lambda x: x[perm].reshape((a.num_minibatches, mb_size) + x.shape[1:]), samples
        )
        return jax.lax.scan(minibatch_step, carry, _split_samples(setup, mbs))

    (params, opt_state), metrics = jax.lax.scan(
        epoch, (ts.params, ts.opt_state), jax.random.split(key, a.update_epochs)
    )
    return params, opt_state, metrics


def learn(setup: Setup, ts: TrainState, traj: Transition, rnn0: RNNCarry | None = None):
    """One PPO update of one seed from a rollout ``traj`` (leading axes T, B).

    ``rnn0``: a recurrent run's hidden states before the rollout's first step.
    Returns ``(new train state, metrics)``; see the module docs for the steps.
    """
    a = setup.args
    actor_p, critic_p = ts.params["actor"], ts.params["critic"]
    mask = traj.alive

    # values of every step and of every state reached, then GAE in real units
    obs_in = normalized_inputs(setup, ts.obs_stats, traj.obs)
    c_raw = critic_input(setup, traj.obs, traj.global_state)
    local = a.algo == "ippo"  # the critic input is the agent's observation
    c_in = normalized_inputs(setup, ts.critic_stats, c_raw, local)
    c_next = normalized_inputs(
        setup,
        ts.critic_stats,
        critic_input(setup, traj.final_obs, traj.final_global_state),
        local,
    )
    key = ts.key
    images = setup.layout is not None and setup.layout.has_images
    if setup.recurrent:
        values, next_values, old_logp = _recurrent_values(
            setup, ts, traj, obs_in, c_in, c_next, rnn0
        )
    elif setup.cfb:  # Q(s, u) and the counterfactual baselines (mjmarl.algos.ppo.cfb)
        key, sub = jax.random.split(key)

        def q_values(traj, c_in, c_next, obs_in, k):
            return cfb.values_and_baselines(setup, ts, traj, c_in, c_next, obs_in, k)

        # with images a key per step (over_steps maps the steps); else the one key
        sub = jax.random.split(sub, traj.reward.shape[0]) if images else sub
        values, base, next_values, c_in = over_steps(
            setup, images, q_values, traj, c_in, c_next, obs_in, sub
        )
    else:

        def value(x):
            return norm.denormalize(ts.value_stats, setup.critic.apply(critic_p, x))

        values = over_steps(setup, images and local, value, c_in)
        next_values = over_steps(setup, images and local, value, c_next)
    ended = traj.terminated | traj.done[..., None]
    advantages, returns = gae(
        traj.reward, values, next_values, traj.terminated, ended, a.gamma, a.gae_lambda
    )
    if setup.cfb:
        advantages = (returns if a.cfb_advantage == "return" else values) - base
    if not setup.recurrent:
        old_logp, _ = over_steps(
            setup,
            images,
            lambda o, u: setup.policy.log_prob_entropy(actor_p, o, u),
            obs_in,
            traj.raw_action,
        )

    # value normalisation: targets in the units of the updated return statistics
    value_stats = norm.update(ts.value_stats, returns, mask) if a.norm_value else ts.value_stats
    samples = Minibatch(
        obs=obs_in,
        critic_in=c_in,
        raw_action=traj.raw_action,
        old_logp=old_logp,
        old_value=norm.normalize(value_stats, values),
        target=norm.normalize(value_stats, returns),
        advantage=advantages,
        mask=mask,
    )
    key, sub = jax.random.split(key)
    if setup.recurrent:
        params, opt_state, metrics = _sequence_epochs(setup, ts, samples, traj.reset, rnn0, sub)
    else:
        params, opt_state, metrics = _sample_epochs(setup, ts, samples, sub)
    metrics = jax.tree.map(jnp.mean, metrics)

    # statistics of the inputs, for the next rollout (live agents only)
    obs_stats, critic_stats = ts.obs_stats, ts.critic_stats
    if a.norm_obs:
        obs_stats = updated_stats(setup, obs_stats, traj.obs, mask)
        critic_stats = updated_stats(setup, critic_stats, c_raw, mask)

    episodes = jnp.sum(traj.done)

    def per_episode(x):  # mean over the episodes that ended in the rollout
        return jnp.sum(jnp.where(traj.done, x, 0.0)) / jnp.maximum(episodes, 1)

    if setup.shaping_terms:  # the task's own return, as evaluations report it
        metrics["charts/task_return"] = per_episode(jnp.sum(traj.episode_task_return, -1))
    kinds = [("return", traj.episode_return)]
    if setup.shaping_terms:
        kinds.append(("task_return", traj.episode_task_return))
    for g in setup.groups:  # each group's part of the team return
        for name, ret in kinds:
            metrics[f"{name}/{g.name}"] = per_episode(jnp.sum(ret[..., g.start : g.stop], -1))
    frac = 1.0 - ts.update.astype(jnp.float32) / a.num_updates
    metrics.update(
        {
            "charts/episode_return": per_episode(jnp.sum(traj.episode_return, -1)),
            "charts/episodes": episodes,
            "charts/step_reward": jnp.sum(jnp.where(mask, traj.reward, 0.0))
            / jnp.maximum(jnp.sum(mask), 1),
            "charts/alive_frac": jnp.mean(mask.astype(jnp.float32)),
            "charts/explained_variance": 1.0
            - _masked_var(returns - values, mask) / (_masked_var(returns, mask) + 1e-8),
            "charts/learning_rate": a.learning_rate * (frac if a.anneal_lr else 1.0),
            "charts/value_mean": value_stats.mean,
            "charts/value_std": jnp.sqrt(value_stats.var),
        }
    )
    new = TrainState(params, opt_state, obs_stats, critic_stats, value_stats, key, ts.update + 1)
    return new, metrics

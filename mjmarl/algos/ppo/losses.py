"""The PPO loss of one minibatch, as a pure function (Brax's ``losses.py`` shape).

``ppo_loss(params, batch, policy, critic, cfg) -> (loss, metrics)`` where
``batch`` is a :class:`Minibatch` of flat samples (one sample = one agent at
one step of one env) and ``params = {"actor": ..., "critic": ...}``:

- **clipped surrogate**: ``-min(ratio * A, clip(ratio, 1 - eps, 1 + eps) * A)``
  with ``ratio = exp(logp_new - logp_old)``;
- **advantage normalisation** (``cfg.norm_adv``): ``A`` standardised over the
  minibatch's live samples;
- **value loss**: ``0.5 * (V - target)^2`` in normalised value units, or with
  ``cfg.clip_vloss`` the larger of that and the loss of ``V`` clipped to
  ``old_value +- eps`` (PPO's value clipping);
- **entropy bonus**: ``- ent_coef * entropy``.

``loss = policy_loss + vf_coef * value_loss - ent_coef * entropy``.

:func:`recurrent_ppo_loss` is the same loss of a minibatch of whole agent
sequences, the GRU networks unrolled over the rollout (``--recurrent``).

**Death masking**: every mean is over the samples whose ``mask`` is true
(an agent that is dead while its env goes on contributes nothing).  Masked
samples are removed with ``jnp.where`` rather than multiplied by 0, so their
gradient is exactly zero even if their inputs are garbage.

``metrics``: ``loss/policy``, ``loss/value``, ``loss/entropy`` (mean
entropy), ``loss/approx_kl`` (``E[(ratio - 1) - log ratio]``, CleanRL's
estimator) and ``loss/clip_frac`` (fraction of samples with
``|ratio - 1| > eps``).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from mjmarl.algos.ppo.networks import Critic, Policy, unroll


class Minibatch(NamedTuple):
    """Flat samples of one minibatch (leading axis: samples)."""

    obs: jax.Array  # normalised actor inputs (M, D)
    critic_in: jax.Array  # normalised critic inputs (M, C)
    raw_action: jax.Array  # raw actions taken (M, A) float or (M,) int
    old_logp: jax.Array  # (M,) log-probability under the rollout's policy
    old_value: jax.Array  # (M,) the rollout critic's value, in the new normalised units
    target: jax.Array  # (M,) value target (GAE return), normalised
    advantage: jax.Array  # (M,) GAE advantage, real units
    mask: jax.Array  # (M,) bool: the agent was alive at this step


@dataclasses.dataclass(frozen=True)
class LossConfig:
    """Coefficients of :func:`ppo_loss`."""

    clip_coef: float = 0.2
    clip_vloss: bool = True
    vf_coef: float = 0.5
    ent_coef: float = 0.0
    norm_adv: bool = True


def masked_mean(x, mask):
    """Mean of ``x`` over ``mask``; 0 (with zero gradient) when nothing is selected."""
    return jnp.sum(jnp.where(mask, x, 0.0)) / jnp.maximum(jnp.sum(mask), 1)


def ppo_loss(params, batch: Minibatch, policy: Policy, critic: Critic, cfg: LossConfig):
    """``(loss, metrics)`` of one minibatch (see the module docs)."""
    logp, entropy = policy.log_prob_entropy(params["actor"], batch.obs, batch.raw_action)
    value = critic.apply(params["critic"], batch.critic_in)
    return loss_terms(logp, entropy, value, batch, cfg)


def recurrent_ppo_loss(
    params, batch: Minibatch, reset, h_actor, h_critic, policy: Policy, critic, cfg: LossConfig
):
    """:func:`ppo_loss` of a minibatch of agent sequences: ``batch`` fields are
    (T, M, ...), ``reset`` (T, M), the GRU carries ``h_actor``/``h_critic`` (M, H) those
    before each sequence's first step; the networks are unrolled over T (truncated BPTT)."""
    _, _, out = unroll(policy.module, params["actor"], h_actor, batch.obs, reset)
    logp, entropy = policy.log_prob_entropy_from(out, batch.raw_action)
    _, _, value = unroll(critic, params["critic"], h_critic, batch.critic_in, reset)
    return loss_terms(logp, entropy, value, batch, cfg)


def loss_terms(logp, entropy, value, batch: Minibatch, cfg: LossConfig):
    """``(loss, metrics)`` from the new log-probabilities, entropies and values of the
    samples of ``batch`` (any common shape)."""
    mask = batch.mask
    log_ratio = jnp.where(mask, logp - batch.old_logp, 0.0)
    ratio = jnp.exp(log_ratio)

    adv = batch.advantage
    if cfg.norm_adv:
        mean = masked_mean(adv, mask)
        std = jnp.sqrt(masked_mean((adv - mean) ** 2, mask))
        adv = (adv - mean) / (std + 1e-8)
    adv = jnp.where(mask, adv, 0.0)
    surrogate = jnp.minimum(
        ratio * adv, jnp.clip(ratio, 1.0 - cfg.clip_coef, 1.0 + cfg.clip_coef) * adv
    )
    policy_loss = -masked_mean(surrogate, mask)

    v_loss = (value - batch.target) ** 2
    if cfg.clip_vloss:
        clipped = batch.old_value + jnp.clip(value - batch.old_value, -cfg.clip_coef, cfg.clip_coef)
        v_loss = jnp.maximum(v_loss, (clipped - batch.target) ** 2)
    value_loss = 0.5 * masked_mean(v_loss, mask)

    mean_entropy = masked_mean(entropy, mask)
    loss = policy_loss + cfg.vf_coef * value_loss - cfg.ent_coef * mean_entropy
    metrics = {
        "loss/policy": policy_loss,
        "loss/value": value_loss,
        "loss/entropy": mean_entropy,
        "loss/approx_kl": masked_mean((ratio - 1.0) - log_ratio, mask),
        "loss/clip_frac": masked_mean(
            (jnp.abs(ratio - 1.0) > cfg.clip_coef).astype(jnp.float32), mask
        ),
    }
    return loss, metrics

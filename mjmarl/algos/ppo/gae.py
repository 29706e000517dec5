"""Generalised advantage estimation that keeps termination and truncation apart.

For one agent's step ``t`` of a rollout (all arrays time-major, ``(T, ...)``):

- ``values[t]`` is ``V(s_t)``;
- ``next_values[t]`` is ``V`` of the state the step *reached*, before any
  auto-reset: the critic applied to ``info["final_obs"]`` /
  ``info["final_global_state"]``.  For the last step of the rollout it is the
  bootstrap of the unfinished trajectory; at a time-limit truncation it is the
  bootstrap of the cut episode;
- ``terminated[t]``: the agent's episode really ended (every item collected, a
  drone died): nothing follows, so the step bootstraps with 0;
- ``ended[t]``: the agent's trajectory stops after this step for any reason
  (terminated, or its env reset after a truncation).  The advantage trace is
  cut there, because step ``t + 1`` belongs to another episode.

    delta_t = r_t + gamma * (1 - terminated_t) * next_values_t - values_t
    A_t     = delta_t + gamma * lambda * (1 - ended_t) * A_{t+1}       (A_T = 0)
    R_t     = A_t + values_t                                     (value target)

So a truncated step bootstraps with ``V(final_obs)`` and a terminated one with
0, as Brax's ``compute_gae`` and Gymnasium's guidance on truncation do.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def gae(rewards, values, next_values, terminated, ended, gamma: float, lam: float):
    """``(advantages, returns)`` of a time-major rollout (see the module docs).

    Every argument has the same shape ``(T, ...)``; ``terminated`` and ``ended``
    may be bool.  Computed with a reverse ``lax.scan`` over ``T``.
    """
    not_term = 1.0 - terminated.astype(values.dtype)
    carry_on = 1.0 - ended.astype(values.dtype)
    deltas = rewards + gamma * not_term * next_values - values

    def backward(adv_next, step):
        delta, cont = step
        adv = delta + gamma * lam * cont * adv_next
        return adv, adv

    _, adv = jax.lax.scan(backward, jnp.zeros_like(values[0]), (deltas, carry_on), reverse=True)
    return adv, adv + values

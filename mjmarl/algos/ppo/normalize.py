"""Running mean / variance statistics, for observation and value normalisation.

:class:`RunningStats` holds the mean, the (population) variance and the
sample count of everything seen so far; :func:`update` merges a batch into
them exactly (Chan et al.'s parallel algorithm, as in Gymnasium's
``RunningMeanStd``), optionally over the masked entries of the batch only
(dead agents do not count).

**Value normalisation** (the trainers' choice, MAPPO's ``ValueNorm`` without
its exponential forgetting): the critic predicts values in *normalised*
units.  Each update

1. de-normalises the critic's predictions with the statistics of the returns
   seen so far, to compute GAE in real units;
2. merges this rollout's returns (the value targets) into the statistics;
3. fits the critic to the targets normalised with the *updated* statistics
   (the old predictions used by value clipping are re-expressed in the same
   units).

Unlike PopArt, the critic's output layer is not rescaled when the statistics
move; with exact running statistics they move less and less as the count
grows, so the mismatch fades (counts are float32: exact to 2^24 samples,
then rounded, which only slows the statistics further).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

EPS = 1e-8


class RunningStats(NamedTuple):
    """Mean and variance of every feature (shape ``shape``) over ``count`` samples."""

    mean: jax.Array
    var: jax.Array
    count: jax.Array  # () float32


def init(shape: tuple[int, ...] = ()) -> RunningStats:
    """Statistics before any data: mean 0, variance 1 (normalising is the identity)."""
    return RunningStats(
        jnp.zeros(shape, jnp.float32), jnp.ones(shape, jnp.float32), jnp.zeros((), jnp.float32)
    )


def update(stats: RunningStats, x, mask=None) -> RunningStats:
    """``stats`` merged with the rows of ``x`` (shape ``(..., *stats.mean.shape)``).

    ``mask`` (the leading shape of ``x``, bool) selects the rows that count;
    a batch with no selected row leaves ``stats`` unchanged.
    """
    feat = stats.mean.ndim
    x = x.reshape((-1,) + x.shape[x.ndim - feat :]).astype(jnp.float32)
    w = jnp.ones((x.shape[0],), jnp.float32) if mask is None else mask.reshape(-1).astype(x.dtype)
    w = w.reshape((-1,) + (1,) * feat)
    n = jnp.sum(w)
    safe_n = jnp.maximum(n, 1.0)
    b_mean = jnp.sum(w * x, 0) / safe_n
    b_var = jnp.sum(w * (x - b_mean) ** 2, 0) / safe_n
    total = stats.count + n
    safe_total = jnp.maximum(total, 1.0)
    delta = b_mean - stats.mean
    mean = stats.mean + delta * n / safe_total
    m2 = stats.var * stats.count + b_var * n + delta**2 * stats.count * n / safe_total
    var = m2 / safe_total  # with count 0 the prior (0, 1) has no weight
    keep = n == 0
    return RunningStats(jnp.where(keep, stats.mean, mean), jnp.where(keep, stats.var, var), total)


def normalize(stats: RunningStats, x, clip: float | None = None):
    """``(x - mean) / std``, optionally clipped to ``[-clip, clip]``."""
    y = (x - stats.mean) / jnp.sqrt(stats.var + EPS)
    return y if clip is None else jnp.clip(y, -clip, clip)


def denormalize(stats: RunningStats, y):
    """The inverse of :func:`normalize` (without clipping)."""
    return y * jnp.sqrt(stats.var + EPS) + stats.mean

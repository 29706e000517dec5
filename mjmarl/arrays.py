"""Array helpers of the task code: code that runs under NumPy and JAX alike (``Task.act``
and its helpers), and traced reductions that XLA:CPU runs faster (``*_along``)."""

from __future__ import annotations

import functools
import operator

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "all_along",
    "any_along",
    "array_namespace",
    "clip",
    "max_along",
    "min_along",
    "set_last",
    "sum_along",
]

#: traced reductions along an axis of at most this many entries are written as a
#: chain of elementwise ops (why and what it measured: :func:`_along`)
SMALL_AXIS = 4


def array_namespace(x):
    """``numpy`` for a NumPy array, else ``jax.numpy`` (a tracer inside ``jit``).

    ``Task.act`` takes its module of array functions from its ``action``
    (``xp = array_namespace(action)``) and indexes with ``...`` in front, so one
    body serves the CPU engine's host call on a (B, N, A) NumPy batch and the
    MJX backend's per-env trace.  Measured at B = 1 (PettingZoo, 2 cores): the
    jitted act cost 33-36 us of a 240-270 us step, the NumPy one a few.
    """
    return np if isinstance(x, np.ndarray) else jnp


def set_last(arr, idx, val):
    """``arr`` with ``arr[..., idx] = val`` cast to ``arr``'s dtype: in place for a
    NumPy ``arr`` (which the caller owns), a new array under JAX."""
    if isinstance(arr, np.ndarray):
        arr[..., idx] = val
        return arr
    return arr.at[..., idx].set(jnp.asarray(val, arr.dtype))


def clip(x, lo, hi):
    """``x`` clipped to [lo, hi] as ``minimum(maximum(x, lo), hi)``: what ``jnp.clip``
    computes, and under NumPy a few times faster than ``np.clip`` on small arrays."""
    xp = array_namespace(x)
    return xp.minimum(xp.maximum(x, lo), hi)


def _along(name: str, op, x, axis: int):
    """``jnp.<name>(x, axis)``, as a chain of ``op`` over the entries of a small axis.

    XLA:CPU runs every reduction as a kernel of its own, which also ends the
    fusion of the ops before it; the same result written as ``op`` over the
    axis's entries fuses with its neighbours.  Over axes of <= :data:`SMALL_AXIS`
    entries (the agents of a small team, a few stations) the chain is cheaper at
    every batch size measured; over longer axes it grows the kernels and is
    slower at B = 1024, so those stay reductions.  Measured, post-physics task
    logic alone, in-process A/B, bit-identical outputs: at B = 1 (min us per
    call) delivery-tiny-2ag 55 -> 49, delivery-small-4ag 58 -> 51,
    picking-2ag-easy 41 -> 36, coverage-4ag 37 -> 35; at B = 1024 -25 %, -21 %,
    +24 % and +11 % (a fraction of a percent of those steps, mostly physics)."""
    x = jnp.asarray(x)
    axis = axis % x.ndim
    n = x.shape[axis]
    ref = getattr(jnp, name)
    if not 2 <= n <= SMALL_AXIS:
        return ref(x, axis=axis)
    dtype = jax.eval_shape(lambda a: ref(a, axis=axis), x).dtype
    parts = [jax.lax.index_in_dim(x, i, axis, keepdims=False).astype(dtype) for i in range(n)]
    return functools.reduce(op, parts)


def any_along(x, axis: int):
    """``jnp.any(x, axis)`` (traced; small axes unrolled, see :func:`_along`)."""
    return _along("any", operator.or_, x, axis)


def all_along(x, axis: int):
    """``jnp.all(x, axis)`` (traced; small axes unrolled, see :func:`_along`)."""
    return _along("all", operator.and_, x, axis)


def sum_along(x, axis: int):
    """``jnp.sum(x, axis)`` with its dtype (traced; small axes unrolled, see
    :func:`_along`; a float sum adds the entries in order)."""
    return _along("sum", operator.add, x, axis)


def min_along(x, axis: int):
    """``jnp.min(x, axis)`` (traced; small axes unrolled, see :func:`_along`)."""
    return _along("min", jnp.minimum, x, axis)


def max_along(x, axis: int):
    """``jnp.max(x, axis)`` (traced; small axes unrolled, see :func:`_along`)."""
    return _along("max", jnp.maximum, x, axis)

"""Array code that runs under NumPy and JAX alike (``Task.act`` and its helpers)."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

__all__ = ["array_namespace", "clip", "set_last"]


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

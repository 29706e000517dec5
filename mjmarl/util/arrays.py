"""Array helpers of the task code: code that runs under NumPy and JAX alike (``Task.act``
and its helpers), and traced reductions that XLA:CPU runs faster (``*_along``)."""

from __future__ import annotations

import contextvars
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
    "take",
    "traced_for",
]

#: traced reductions along an axis of at most this many entries are written as a
#: chain of elementwise ops (why: :func:`_along`)
SMALL_AXIS = 4

#: traces for at least this many envs per call read regular index blocks by
#: slicing, smaller ones by gathering (why: :func:`take`)
SLICE_FROM_ENVS = 64

_gather_blocks = contextvars.ContextVar("mjmarl_gather_blocks", default=False)


def array_namespace(x):
    """``numpy`` for a NumPy array, else ``jax.numpy`` (a tracer inside ``jit``).

    ``Task.act`` takes its module of array functions from its ``action``
    (``xp = array_namespace(action)``) and indexes with ``...`` in front, so one
    body serves the CPU engine's host call on a (B, N, A) NumPy batch and the
    MJX backend's per-env trace (at B = 1 the NumPy call costs a fraction of a
    jitted one).
    """
    return np if isinstance(x, np.ndarray) else jnp


def pad_last(x, width: int):
    """``x`` with zeros (of its dtype) appended on its last axis up to ``width``
    entries (NumPy or JAX, like ``x``): a group's entries in the padded layout of
    :mod:`mjmarl.tasks.groups`."""
    extra = width - x.shape[-1]
    if extra == 0:
        return x
    xp = array_namespace(x)
    return xp.concatenate([x, xp.zeros(x.shape[:-1] + (extra,), x.dtype)], -1)


def set_last(arr, idx, val):
    """``arr`` with ``arr[..., idx] = val`` cast to ``arr``'s dtype: in place for a
    NumPy ``arr`` (which the caller owns), a new array under JAX."""
    if isinstance(arr, np.ndarray):
        arr[..., idx] = val
        return arr
    return arr.at[..., idx].set(jnp.asarray(val, arr.dtype))


@functools.lru_cache(maxsize=256)
def _block_plan(table: bytes, shape: tuple[int, int], size: int):
    """``(start, stride)`` when the (N, w) int32 index table (its bytes) is one
    regular block of a length-``size`` axis -- row i holds ``start + stride * i + j``
    for j < w, with ``stride >= w`` and the N strides within the axis -- else None."""
    idx = np.frombuffer(table, np.int32).reshape(shape)
    n, w = shape
    start = int(idx[0, 0])
    stride = int(idx[1, 0] - idx[0, 0]) if n > 1 else w
    want = start + stride * np.arange(n)[:, None] + np.arange(w)[None, :]
    if stride < w or start < 0 or start + stride * n > size or not np.array_equal(idx, want):
        return None
    return start, stride


def take(a, idx: np.ndarray):
    """``a[..., idx]`` for a static (N, w) NumPy index table, e.g. each robot's
    qpos entries.  Traced for a batch of at least :data:`SLICE_FROM_ENVS` envs
    (see :func:`traced_for`; the MJX backend always), a table that is one
    regular block (consecutive entries per row, a fixed stride between rows:
    the joints of identical robots) is read as a slice and a reshape; otherwise,
    and under NumPy, as the gather ``a[..., idx]``.  Same values either way.

    Why: a gather of a vmapped (B, nq) array puts the batch axis last in
    XLA:CPU's layout of its result, so every later (B, N, M) op of the robots'
    positions read them with a stride of B entries (a cache line per element).
    For a few envs the gather is kept: it is one kernel that the rest waits on,
    and without it XLA:CPU handed independent small kernels to other threads,
    which costs more than they do.  Figures: docs/performance.md.
    """
    idx = np.asarray(idx)
    plan = None
    if idx.ndim == 2 and idx.dtype == np.int32 and not isinstance(a, np.ndarray):
        if not _gather_blocks.get():
            plan = _block_plan(idx.tobytes(), idx.shape, a.shape[-1])
    if plan is None:
        return a[..., idx]
    start, stride = plan
    n, w = idx.shape
    rows = a[..., start : start + stride * n].reshape(a.shape[:-1] + (n, stride))
    return rows if stride == w else rows[..., :w]


def traced_for(num_envs: int, fn):
    """``fn``, whose traces (under ``jax.jit``/``vmap``) are for batches of
    ``num_envs`` envs: below :data:`SLICE_FROM_ENVS`, :func:`take` gathers while
    it is traced.  The CPU engine wraps its jitted task logic in it."""
    gather = num_envs < SLICE_FROM_ENVS

    @functools.wraps(fn)
    def traced(*args):
        token = _gather_blocks.set(gather)
        try:
            return fn(*args)
        finally:
            _gather_blocks.reset(token)

    return traced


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
    B = 1; over longer axes it grows the kernels and is slower at B = 1024, so
    those stay reductions (bit-identical outputs; figures: docs/performance.md)."""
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

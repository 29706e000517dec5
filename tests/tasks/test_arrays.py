"""The traced ``*_along`` reductions equal jnp's, on every shape, axis and dtype."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mjmarl.util import arrays

PAIRS = [
    (arrays.any_along, jnp.any),
    (arrays.all_along, jnp.all),
    (arrays.sum_along, jnp.sum),
    (arrays.min_along, jnp.min),
    (arrays.max_along, jnp.max),
]
DTYPES = [np.bool_, np.int32, np.uint32, np.float32]


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    shape=st.lists(st.integers(1, 6), min_size=1, max_size=3),
    which=st.integers(0, len(PAIRS) - 1),
    dtype=st.sampled_from(DTYPES),
    axis_seed=st.integers(0, 100),
    seed=st.integers(0, 2**31 - 1),
    specials=st.booleans(),
)
def test_along_equals_jnp_reduction(shape, which, dtype, axis_seed, seed, specials):
    rng = np.random.default_rng(seed)
    if dtype == np.bool_:
        x = rng.random(shape) < 0.5
    elif dtype == np.float32:
        x = rng.normal(size=shape).astype(np.float32)
        if specials:  # NaN, infinities and signed zeros propagate as jnp's do
            flat = x.reshape(-1)
            flat[rng.integers(0, flat.size, 2)] = rng.choice([np.nan, np.inf, -np.inf, -0.0], 2)
    else:
        x = rng.integers(0, 50, shape).astype(dtype)
    axis = axis_seed % len(shape) - (len(shape) if axis_seed % 2 else 0)  # negative axes too
    ours, ref = PAIRS[which]
    # traced, as the task logic runs it; compared bit for bit, dtype included
    got = jax.jit(lambda a: ours(a, axis))(x)
    want = jax.jit(lambda a: ref(a, axis=axis))(x)
    assert got.dtype == want.dtype and got.shape == want.shape
    np.testing.assert_array_equal(np.asarray(got), np.asarray(want))


def test_small_axes_become_elementwise_ops_and_long_ones_stay_reductions():
    def reductions(fn, shape):
        hlo = jax.jit(fn).lower(jnp.zeros(shape, bool)).as_text()
        return hlo.count("stablehlo.reduce")

    n = arrays.SMALL_AXIS
    assert reductions(lambda a: arrays.any_along(a, 1), (3, n)) == 0
    assert reductions(lambda a: arrays.sum_along(a, 0), (n, 7)) == 0
    assert reductions(lambda a: arrays.any_along(a, 1), (3, n + 1)) == 1
    assert reductions(lambda a: jnp.any(a, axis=1), (3, n)) == 1  # what it replaces


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    n=st.integers(1, 5),
    w=st.integers(1, 4),
    gap=st.integers(0, 2),
    start=st.integers(0, 3),
    extra=st.integers(-1, 2),
    shuffle=st.booleans(),
    batch=st.booleans(),
)
def test_take_equals_fancy_indexing(n, w, gap, start, extra, shuffle, batch):
    """Regular blocks (sliced), blocks that overrun the axis and irregular tables
    (gathered) give ``a[..., idx]``, under NumPy and traced, batched or not."""
    stride = w + gap
    size = max(start + stride * n + extra, start + stride * (n - 1) + w)
    idx = (start + stride * np.arange(n)[:, None] + np.arange(w)[None, :]).astype(np.int32)
    if shuffle and idx.size > 1:
        idx = np.random.default_rng(n * 7 + w).permutation(idx.reshape(-1)).reshape(idx.shape)
    shape = (3, size) if batch else (size,)
    a = np.arange(np.prod(shape), dtype=np.float32).reshape(shape)
    want = a[..., idx]
    np.testing.assert_array_equal(arrays.take(a, idx), want)
    np.testing.assert_array_equal(np.asarray(jax.jit(lambda x: arrays.take(x, idx))(a)), want)


def test_take_slices_regular_blocks_instead_of_gathering():
    idx = (2 + 4 * np.arange(5)[:, None] + np.arange(3)[None, :]).astype(np.int32)  # stride 4
    hlo = jax.jit(lambda x: arrays.take(x, idx)).lower(jnp.zeros(24)).as_text()
    assert "gather" not in hlo
    irregular = idx[::-1].copy()
    hlo = jax.jit(lambda x: arrays.take(x, irregular)).lower(jnp.zeros(24)).as_text()
    assert "gather" in hlo


def test_traced_for_few_envs_gathers_and_leaves_other_traces_alone():
    idx = (4 * np.arange(3)[:, None] + np.arange(3)[None, :]).astype(np.int32)
    f = lambda x: arrays.take(x, idx)  # noqa: E731

    def hlo(fn, batch):
        return jax.jit(jax.vmap(fn)).lower(jnp.zeros((batch, 12))).as_text()

    assert "gather" in hlo(arrays.traced_for(arrays.SLICE_FROM_ENVS - 1, f), 1)
    assert "gather" not in hlo(arrays.traced_for(arrays.SLICE_FROM_ENVS, f), 2)
    assert "gather" not in hlo(f, 1)  # the choice ends with its trace
    with pytest.raises(ZeroDivisionError):  # ... also when the trace raises
        jax.jit(arrays.traced_for(1, lambda x: 1 // 0))(1)
    assert "gather" not in hlo(f, 1)

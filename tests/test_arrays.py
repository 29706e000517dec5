"""The traced ``*_along`` reductions equal jnp's, on every shape, axis and dtype."""

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mjmarl import arrays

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

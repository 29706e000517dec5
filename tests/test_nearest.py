"""The nearest-k slot selection matches a sorted reference, for small and large M."""

import jax.numpy as jnp
import numpy as np
import pytest

from mjmarl.tasks.base import nearest, nearest_index


@pytest.mark.parametrize("m,k", [(5, 3), (16, 4), (17, 4), (64, 6), (40, 0)])
def test_nearest_matches_reference(m, k):
    rng = np.random.default_rng(m)
    dist = rng.integers(0, 6, (7, m)).astype(np.float32)  # many ties: broken by index
    visible = rng.random((7, m)) < 0.6
    feats = rng.normal(size=(7, m, 3)).astype(np.float32)
    out, ok = nearest(jnp.asarray(dist), jnp.asarray(visible), jnp.asarray(feats), k)
    assert out.shape == (7, k, 3) and ok.shape == (7, k)
    for r in range(7):
        order = [j for j in np.lexsort((np.arange(m), dist[r])) if visible[r, j]][:k]
        expect = np.zeros((k, 3), np.float32)
        expect[: len(order)] = feats[r, order]
        np.testing.assert_array_equal(np.asarray(out[r]), expect)
        np.testing.assert_array_equal(np.asarray(ok[r]), np.arange(k) < len(order))


def test_nearest_index_orders_real_distances_and_empties_slots():
    rng = np.random.default_rng(0)
    m, k = 48, 6
    # distinct distances (no two within the key's tie resolution of ~1e-5)
    dist = np.stack([rng.permutation(m) * 0.37 + 0.1 for _ in range(5)]).astype(np.float32)
    visible = np.ones((5, m), bool)
    visible[4, 3:] = False  # only 3 visible: 3 empty slots
    idx, ok = nearest_index(jnp.asarray(dist), jnp.asarray(visible), k)
    for r in range(5):
        order = [j for j in np.argsort(dist[r], kind="stable") if visible[r, j]][:k]
        np.testing.assert_array_equal(np.asarray(idx[r, : len(order)]), order)
        np.testing.assert_array_equal(np.asarray(ok[r]), np.arange(k) < len(order))
    assert (np.asarray(idx[4, 3:]) == 0).all()  # empty slots hold index 0

"""The nearest-k slot selection matches a sorted reference, for small and large M."""

import jax.numpy as jnp
import numpy as np
import pytest

from mjmarl.tasks.base import nearest, nearest_index, nearest_scored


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


@pytest.mark.parametrize("m,k", [(5, 3), (12, 4), (48, 6), (64, 4), (9, 0)])
def test_nearest_scored_gives_the_picked_distances(m, k):
    """Same selection as nearest_index; the scores are the picked entries of dist
    (exact by ranks, rounded down within 2**(ceil(log2 M) - 23) by rounds), +inf
    when empty."""
    rng = np.random.default_rng(m + k)
    dist = rng.uniform(0, 600, (9, m)).astype(np.float32)
    dist[0, : m // 2] = dist[0, 0]  # ties
    visible = rng.random((9, m)) < 0.7
    visible[1] = False
    idx, ok, score = nearest_scored(jnp.asarray(dist), jnp.asarray(visible), k)
    idx0, ok0 = nearest_index(jnp.asarray(dist), jnp.asarray(visible), k)
    np.testing.assert_array_equal(np.asarray(idx), np.asarray(idx0))
    np.testing.assert_array_equal(np.asarray(ok), np.asarray(ok0))
    idx, ok, score = map(np.asarray, (idx, ok, score))
    assert score.shape == (9, k) and score.dtype == np.float32
    assert np.isposinf(score[~ok]).all()
    exact = np.take_along_axis(dist, idx, -1)[ok]
    if m <= 2 * k:
        np.testing.assert_array_equal(score[ok], exact)
    else:
        assert (score[ok] <= exact).all()
        np.testing.assert_allclose(
            score[ok], exact, rtol=2.0 ** ((m - 1).bit_length() - 23), atol=0
        )


def test_coverage_reads_known_covered_flags_from_the_selection_scores():
    """The covered flag of each target slot is the drone's known_covered entry of
    the target in that slot (nearest uncovered first), for a preset selecting by
    rounds (48 targets, 6 slots) and one by ranks (6 targets, 4 slots)."""
    import jax

    import mjmarl
    from mjmarl.tasks.base import Phys

    for preset in ("coverage-64ag", "coverage-4ag"):
        core = mjmarl.make_batch(preset, 2)
        task = core.task
        state, _ = core.reset(jax.random.PRNGKey(3))
        rng = np.random.default_rng(0)
        ts = jax.tree.map(lambda x: np.asarray(x[0]), state.task)
        n, t = task.cfg.n_agents, task.cfg.n_targets
        known = rng.random((n, t)) < 0.5
        ts = ts._replace(seen_target=np.ones((n, t), bool), known_covered=known)
        row = np.asarray(state.phys[0])
        sl_q, sl_v = core.physics.sl_qpos, core.physics.sl_qvel
        phys = Phys(row[sl_q].astype(np.float32), row[sl_v].astype(np.float32))
        obs, _ = jax.jit(task.observe)(ts, phys)
        obs = np.asarray(obs)
        xy = np.asarray(task.drones.position(phys.qpos))[:, :2]
        d2 = ((xy[:, None] - ts.target_xy[None]) ** 2).sum(-1)
        at = 5  # own pose, velocity, covered fraction come first
        for i in range(n):
            order = np.lexsort((d2[i], known[i]))[: task.k_t]
            slots = obs[i, at : at + 4 * task.k_t].reshape(task.k_t, 4)
            np.testing.assert_array_equal(slots[:, 2], known[i, order].astype(np.float32))
            np.testing.assert_allclose(slots[:, :2], ts.target_xy[order] - xy[i], atol=1e-5)

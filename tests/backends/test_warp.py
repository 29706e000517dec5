"""Warp backend (MuJoCo Warp through MJX, run on the CPU here): agreement with the
CPU backend, batch rows equal single envs, determinism, API, overflow.

Warp compiles its kernels and XLA the fused step on the CPU (~30-60 s per scene
on 2 cores), so the slow tests share few scenes at B = 2: one scripted episode
per task with the MJX tests' controllers (positions within their ``POS_TOL``,
identical events), and one picking-4ag env for the rest.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import mjmarl
from mjmarl.backends.warp import WarpBackend, WarpPhysics, constraint_rows

from .test_mjx import picking_controller, run_both, run_delivery

B = 2


# ------------------------------------------------------------------ no compile
def test_impl_warp_on_mjx_points_to_the_warp_backend():
    with pytest.raises(ValueError, match='backend="warp"'):
        mjmarl.make_batch("picking-2ag-easy", 2, backend="mjx", impl="warp")


def test_constraint_rows_count_cone_rows_and_other_constraints():
    # picking: condim-3 pyramidal contacts (4 rows each), no other constraint
    picking = mjmarl.make_batch("picking-4ag", 1).task.model
    assert constraint_rows(picking, 16) == 64
    # delivery: limited lift joints add one row each
    delivery = mjmarl.make_batch("delivery-tiny-2ag", 1).task.model
    assert constraint_rows(delivery, 10) == 40 + int(delivery.jnt_limited.sum()) > 40
    m = mujoco.MjModel.from_xml_string(
        """<mujoco><option cone="elliptic"/><worldbody>
        <body name="a"><freejoint/><geom size=".1" condim="6"/></body>
        </worldbody><equality><weld body1="a"/></equality></mujoco>"""
    )
    assert constraint_rows(m, 3) == 6 * 3 + 6  # elliptic: condim rows; a weld: 6


def test_trainer_accepts_warp_on_one_device_only():
    from mjmarl.algos.mappo import Args

    assert Args(backend="warp").backend == "warp"
    with pytest.raises(ValueError, match="--devices 2 needs --backend mjx"):
        Args(backend="warp", devices=2)
    assert "sharded" not in WarpBackend.capabilities and "pure" in WarpBackend.capabilities


def test_determinism_option_reaches_warps_model():
    """``warp_deterministic`` (default on) sets all of Warp's determinism flags in
    the model the fused step takes; off clears them.  No step runs (no compile)."""
    from mujoco_warp import DeterminismType

    on = mjmarl.make_batch("picking-2ag-easy", 2, backend="warp")
    off = mjmarl.make_batch("picking-2ag-easy", 2, backend="warp", warp_deterministic=False)
    assert int(on.physics.mjx_model.opt._impl.deterministic) == int(DeterminismType.ALL)
    assert int(off.physics.mjx_model.opt._impl.deterministic) == 0
    assert on.physics.naconmax == 2 * on.task.warp_contacts


# ------------------------------------------------------------------ agreement
@pytest.mark.slow
def test_picking_agrees_and_collects():
    events, worst = run_both("picking-4ag", 60, picking_controller, backend="warp")
    assert events["collected"] >= 2, events


def coverage_controller(env, state, t):
    """Drone i flies to target i, the drones beyond the targets hover, the last
    drone flies into the first hazard.  (Drones sent to one target collide, and
    contact between them is chaotic: float32 Warp and float64 C part by
    centimetres per second within a few steps of touching.)"""
    ts = state.task
    xy = np.stack([env.qpos(state)[:, env.task.drones.qpos[:, k]] for k in (0, 1)], -1)
    targets = np.asarray(ts.target_xy)
    goals = xy.copy()
    n = min(targets.shape[1], env.n_agents)
    goals[:, :n] = targets[:, :n]
    goals[:, -1] = np.asarray(ts.hazard_xy)[:, 0]
    return np.clip(2.0 * (goals - xy), -1.0, 1.0).astype(np.float32)


@pytest.mark.slow
def test_coverage_agrees_covers_and_kills():
    events, worst = run_both("coverage-16ag-hazards", 60, coverage_controller, backend="warp")
    assert events["covered"] >= 2 and events["died"] >= 2, events


@pytest.mark.slow
def test_delivery_agrees_loads_delivers():
    """The MJX test's episode up to its second teleport: teleported back over its
    slot, the loaded robot's raised lift plate (a sphere) starts deep inside the
    shelf board (a box); there Warp's sphere-box contact and MuJoCo C's push the
    plate apart differently (0.2 m of lift within 2 steps), so the unloading part
    is not compared."""
    events = run_delivery(backend="warp", n_steps=80)
    assert events["loaded"] >= 2 and events["delivered"] == 2, events


# ------------------------------------------------------- one shared picking env
@pytest.fixture(scope="module")
def env():
    return mjmarl.make_batch("picking-4ag", B, backend="warp", max_steps=6)


def random_actions(env, n, seed=0):
    rng = np.random.default_rng(seed)
    lo, hi = env.action_space.low, env.action_space.high
    return [rng.uniform(lo, hi, env.action_shape).astype(np.float32) for _ in range(n)]


def run(env, key, actions):
    state, obs = env.reset(key)
    out = []
    for a in actions:
        state, obs, reward, term, trunc, info = env.step(state, jnp.asarray(a))
        out.append((env.qpos(state), np.asarray(obs), np.asarray(reward), info["events"]))
    return state, out


@pytest.mark.slow
def test_api_matches_the_cpu_backend(env):
    """Spaces, shapes, dtypes and info keys of reset and step are the CPU backend's."""
    cpu = mjmarl.make_batch("picking-4ag", B, max_steps=6)
    assert env.observation_space == cpu.observation_space
    assert env.action_space == cpu.action_space and env.action_shape == cpu.action_shape
    assert env.global_state_space == cpu.global_state_space
    assert env.supports("pure") and not env.supports("sharded")
    sw, ow = env.reset(jax.random.PRNGKey(0))
    sc, oc = cpu.reset(jax.random.PRNGKey(0))
    np.testing.assert_array_equal(np.asarray(ow), oc)
    a = random_actions(env, 1)[0]
    outs_w = env.step(sw, jnp.asarray(a))
    outs_c = cpu.step(sc, a)
    for w, c in zip(outs_w[1:5], outs_c[1:5], strict=True):  # obs, reward, term, trunc
        assert np.asarray(w).shape == np.asarray(c).shape
        assert np.asarray(w).dtype == np.asarray(c).dtype
    assert outs_w[1].shape == (B, env.n_agents, env.observation_space.shape[0])
    assert env.observation_space.contains(np.asarray(outs_w[1])[0, 0])
    info_w, info_c = outs_w[5], outs_c[5]
    assert set(info_w) <= set(info_c)  # the CPU backend adds host-side extras
    for k in info_w:
        assert jax.tree.structure(info_w[k]) == jax.tree.structure(info_c[k]), k
        for w, c in zip(jax.tree.leaves(info_w[k]), jax.tree.leaves(info_c[k]), strict=True):
            assert w.shape == np.shape(c) and w.dtype == np.asarray(c).dtype, k
    for leaf in ("t", "key", "ret", "global_state", "divergences"):
        w, c = np.asarray(getattr(outs_w[0], leaf)), np.asarray(getattr(outs_c[0], leaf))
        assert w.shape == c.shape and w.dtype == c.dtype, leaf
    assert env.physics.overflow(outs_w[0].phys).tolist() == [0] * B


@pytest.mark.slow
def test_same_seed_same_trajectory_and_rollout_matches_steps(env):
    actions = random_actions(env, 8)  # past max_steps = 6: an auto-reset inside
    s1, a = run(env, jax.random.PRNGKey(5), actions)
    s2, b = run(env, jax.random.PRNGKey(5), actions)
    for x, y in zip(a, b, strict=True):
        jax.tree.map(np.testing.assert_array_equal, x, y)  # bitwise, on the CPU
    assert np.asarray(s1.t).tolist() == [2] * B  # 8 steps: one episode of 6 ended
    assert env.compile_counts()["step"] == 1  # reset-born and stepped states alike
    # a rollout (one lax.scan) and the same actions through step() agree
    state, obs = env.reset(jax.random.PRNGKey(5))

    def policy(o, k):
        return jax.random.uniform(k, env.action_shape, jnp.float32, -1.0, 1.0)

    s_end, o_end, traj = env.rollout(state, obs, policy, 8, jax.random.PRNGKey(1))
    assert bool(traj["done"][5].all()) and not bool(traj["done"][:5].any())
    s, o = state, obs
    for t in range(8):
        s, o, r, *_ = env.step(s, traj["actions"][t])
        np.testing.assert_allclose(np.asarray(r), np.asarray(traj["reward"][t]), atol=1e-6)
    np.testing.assert_allclose(env.qpos(s), env.qpos(s_end), atol=1e-6)


@pytest.mark.slow
def test_batch_row_equals_the_single_env(env):
    keys = jax.random.split(jax.random.PRNGKey(9), B)
    one = mjmarl.make_batch("picking-4ag", 1, backend="warp", max_steps=6)
    actions = random_actions(env, 8, seed=1)
    _, batch = run(env, keys, actions)
    _, single = run(one, keys[1:], [a[1:] for a in actions])
    for (qb, ob, rb, eb), (qs, os_, rs, es) in zip(batch, single, strict=True):
        np.testing.assert_allclose(qb[1:], qs, atol=1e-6)
        np.testing.assert_allclose(ob[1:], os_, atol=1e-6)
        np.testing.assert_allclose(rb[1:], rs, atol=1e-6)
        for k in eb:
            np.testing.assert_array_equal(np.asarray(eb[k])[1:], np.asarray(es[k]), err_msg=k)


# ------------------------------------------------------------------ overflow
@pytest.mark.slow
def test_contact_overflow_is_a_divergence_never_a_silent_step():
    """One contact slot per env (two for the batch): four robots packed together
    in env 0 touch in more places than that; the step is undone and truncated
    in every env (the buffer is shared), Warp's flags (and its printed warnings)
    say why, and the next
    step, the robots apart again after the reset, is clean."""
    from mujoco_warp import OverflowType

    env = mjmarl.make_batch("picking-4ag", B, backend="warp", warp_contacts=1)
    assert isinstance(env.physics, WarpPhysics) and env.physics.naconmax == B
    state, _ = env.reset(jax.random.PRNGKey(0))
    q = env.qpos(state)[0].copy()
    xy = env.task.robots.qpos[:, :2]
    for i, (dx, dy) in enumerate([(0, 0), (0.2, 0), (0, 0.2), (0.2, 0.2)]):
        q[xy[i]] = [1.0 + dx, 1.0 + dy]  # robot radius 0.15: every neighbour overlaps
    state = env.replace_phys(state, 0, qpos=q)
    still = np.zeros(env.action_shape, np.float32)
    state, obs, reward, term, trunc, info = env.step(state, still)
    flags = env.physics.overflow(state.phys)
    assert np.asarray(info["diverged"]).all() and np.asarray(trunc).all()
    # the shared contact buffer's candidate pairs ran out in every env; env 0's
    # constraint rows (4: one contact's) too
    assert (flags & int(OverflowType.BROADPHASE)).all(), flags
    assert (flags & int(OverflowType.NEFC)).tolist() == [int(OverflowType.NEFC), 0], flags
    assert np.asarray(reward).sum() == 0 and np.asarray(state.divergences).tolist() == [1, 1]
    assert np.isfinite(np.asarray(obs)).all() and np.asarray(state.t).tolist() == [0, 0]
    state, obs, reward, term, trunc, info = env.step(state, still)
    assert not np.asarray(info["diverged"]).any()
    assert env.physics.overflow(state.phys).tolist() == [0, 0]

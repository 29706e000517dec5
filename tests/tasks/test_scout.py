"""Scout-and-pick: two agent groups in one scene, LBF picking, drone sightings shared
per ``comm``, per-robot speed limits, rewards, episode end, batched API, determinism,
CPU vs MJX, and the scripted baseline against random."""

import jax.numpy as jnp
import numpy as np
import pytest

import mjmarl
from mjmarl.baselines import scripted_policy
from mjmarl.evaluate import evaluate
from mjmarl.tasks.scout import DRONE_RGBA, ROBOT_RGBA

from ..conftest import cached_batch, key, random_actions
from ..helpers import place

SMALL = "scout-pick-1d2r"  # 2 robots (speed_range 0.5-1.0), 1 drone, 2 items, 3.5 m


def make(**kw):
    """The small preset's env, B = 2 (the rule tests set up and read env 0)."""
    env = cached_batch(SMALL, 2, **kw)
    state, _ = env.reset(key(0))
    return env, state


def forget(state):
    """``state`` with every agent's memory of items wiped."""
    ts = state.task
    return state._replace(
        task=ts._replace(
            robot_seen=np.zeros_like(ts.robot_seen), drone_seen=np.zeros_like(ts.drone_seen)
        )
    )


def seen_all(state):
    """``state`` with every item already seen by the drone (no spot reward to come)."""
    ts = state.task
    return state._replace(task=ts._replace(drone_seen=np.ones_like(ts.drone_seen)))


def put_drones(env, state, xy):
    q = np.array(env.qpos(state)[0])
    for i, p in enumerate(xy):
        q[env.task.drones.qpos[i, :2]] = p
    return env.replace_phys(state, 0, qpos=q, qvel=np.zeros(env.task.model.nv))


def actions(env, pick=(), drone_pick=False):
    """Zero motion; robots in ``pick`` press pick; drones' padded channel 2 at +1 if asked."""
    a = np.zeros(env.action_shape, np.float32)
    a[0, :, 2] = -1.0
    a[0, list(pick), 2] = 1.0
    if drone_pick:
        a[0, env.task.n_robots :, 2] = 1.0
    return a


def item_masks(env, obs):
    """(R, k) item-slot masks of the robots' observations."""
    t = env.task
    own = 7 + t.cfg.hetero_speed
    w = t.item_slot
    slots = np.asarray(obs)[0, : t.n_robots, own : own + w * t.k_items].reshape(t.n_robots, -1, w)
    return slots[..., 3]


def test_two_groups_padded_layout_split_and_join():
    env = cached_batch(SMALL, 2)
    robot, drone = env.groups
    assert (robot.name, robot.start, robot.count, drone.name, drone.start, drone.count) == (
        "robot",
        0,
        2,
        "drone",
        2,
        1,
    )
    assert env.agent_names == ["robot_0", "robot_1", "drone_0"]
    assert (robot.act_dim, drone.act_dim) == (3, 2) and drone.obs_dim < robot.obs_dim
    state, obs = env.reset(key(1))
    np.testing.assert_array_equal(np.asarray(obs)[:, 2, drone.obs_dim :], 0.0)
    parts = env.split_obs(obs)
    assert parts["robot"].shape == (2, 2, robot.obs_dim)
    assert parts["drone"].shape == (2, 1, drone.obs_dim)
    for g in env.groups:
        assert np.all(parts[g.name] >= g.obs_low) and np.all(parts[g.name] <= g.obs_high)
    a = env.join_actions(
        {"robot": np.zeros((2, 2, 3), np.float32), "drone": np.full((2, 1, 2), 0.5, np.float32)}
    )
    for _ in range(6):  # 0.15 m: no drone reaches a wall
        state, obs, *_ = env.step(state, a)
    vel = np.asarray(state.phys)[:, env.physics.sl_qvel][:, env.task.drones.dof[:, :2]]
    np.testing.assert_allclose(vel, 0.5, atol=0.02)  # drones fly the joined command
    z = env.qpos(state)[:, env.task.drones.qpos[:, 2]]
    np.testing.assert_allclose(z, env.task.cfg.drone_altitude, atol=0.02)


def test_a_drone_cannot_pick_even_on_top_of_an_item():
    env, state = make()
    robots = [(-1.4, -1.4, 0), (1.4, -1.4, 0)]
    s = place(env, state, robots=robots, items=[(0, 0), (1.4, 1.4)], item_level=[1, 1])
    s = seen_all(put_drones(env, s, [(0.0, 0.0)]))
    _, _, r, _, _, info = env.step(s, actions(env, drone_pick=True))
    assert not np.asarray(info["events"]["collected"])[0].any() and np.all(np.asarray(r)[0] == 0)


def test_robots_collect_only_with_enough_summed_level_and_share_the_reward():
    env, state = make()
    robots = [(0.35, 0.0, np.pi), (-0.35, 0.0, 0.0)]
    s = place(env, state, robots=robots, items=[(0, 0), (1.4, 1.4)], item_level=[2, 1])
    s = seen_all(place(env, s, agent_level=[1, 1]))
    _, _, r, _, _, info = env.step(s, actions(env, pick=[0]))
    assert not np.asarray(info["events"]["collected"])[0, 0] and np.all(np.asarray(r)[0] == 0)
    _, _, r, term, _, info = env.step(s, actions(env, pick=[0, 1]))
    assert np.asarray(info["events"]["collected"])[0].tolist() == [True, False]
    np.testing.assert_array_equal(np.asarray(info["events"]["collectors"])[0, :, 0], [1, 1, 0])
    # cooperative: every agent, the drone included, gets the team's LBF reward
    np.testing.assert_allclose(np.asarray(r)[0], [2 / 3] * 3, rtol=1e-6)
    terms = info["reward_terms"]
    np.testing.assert_allclose(sum(np.asarray(v) for v in terms.values()), np.asarray(r))
    assert not np.asarray(term).any()


def test_episode_ends_when_every_item_is_collected():
    env, state = make()
    robots = [(0.3, 0.0, np.pi), (1.1, 1.4, 0.0)]
    s = place(env, state, robots=robots, items=[(0, 0), (1.4, 1.4)], item_level=[1, 1])
    s, _, r, term, _, info = env.step(seen_all(s), actions(env, pick=[0, 1]))
    assert np.asarray(term)[0].all() and np.asarray(info["done"])[0]
    # a team return of 1.0 per agent: the max return
    np.testing.assert_allclose(np.asarray(r)[0].sum(), env.task.max_return(), rtol=1e-6)
    assert env.task.progress().goal == 2


@pytest.mark.parametrize("comm", ["none", "map", "positions"])
def test_robots_see_far_items_only_after_a_drone_saw_them_with_comm_on(comm):
    env, state = make(**({} if comm == "map" else {"comm": comm}))
    robots = [(-1.4, -1.4, 0.0), (-1.4, 1.4, 0.0)]  # 2.8 m apart, sight 0.8 m
    s = place(env, state, robots=robots, items=[(1.3, 1.3), (1.3, -1.3)])
    s = forget(put_drones(env, s, [(-1.4, 0.0)]))  # the drone sees neither item
    s, obs, *_ = env.step(s, actions(env))
    assert not item_masks(env, obs).any()
    s = put_drones(env, s, [(1.3, 1.0)])  # now it sees item 0 (within 1.2 m), not item 1
    s, obs, *_ = env.step(s, actions(env))
    assert np.asarray(s.task.drone_seen)[0, 0].tolist() == [True, False]
    masks = item_masks(env, obs)
    want = comm != "none"
    assert masks[:, 0].tolist() == [want, want] and not masks[:, 1:].any()
    # the drone's own item slot shows it in every mode
    d = env.task.groups[1]
    assert np.asarray(obs)[0, d.start, 5 + 3] == 1.0
    # teammates 2.8 m apart: in each other's slots only with comm=positions
    own = 7 + 1 + env.task.item_slot * env.task.k_items
    mate_mask = np.asarray(obs)[0, :2, own + 5]
    assert mate_mask.tolist() == [comm == "positions"] * 2


def test_item_slots_hold_distance_and_bearing_in_the_robot_frame():
    """Robot 0 at the origin facing +y; item 0 known 1.2 m to its right (world +x):
    slot 0 reads x, y = (0, -1.2) in the robot frame, level, mask, then distance 1.2 and
    bearing (cos, sin) = (0, -1).  An empty slot is all zeros.  ``item_bearing=False``
    gives picking's four entries per slot."""
    env, state = make()
    robots = [(0.0, 0.0, np.pi / 2), (-1.4, 1.4, 0.0)]
    s = place(env, state, robots=robots, items=[(1.2, 0.0), (1.4, -1.4)], item_level=[2, 1])
    s = forget(put_drones(env, s, [(1.2, 0.3)]))  # the drone sees item 0 only
    s, obs, *_ = env.step(s, actions(env))
    t = env.task
    assert t.item_slot == 7
    own = 7 + t.cfg.hetero_speed
    slots = np.asarray(obs)[0, 0, own : own + 7 * t.k_items].reshape(-1, 7)
    np.testing.assert_allclose(slots[0], [0.0, -1.2, 2, 1, 1.2, 0.0, -1.0], atol=2e-3)
    np.testing.assert_array_equal(slots[1:], 0.0)
    lo, hi = t.groups[0].obs_low, t.groups[0].obs_high
    assert (lo[own + 4 : own + 7] == [0, -1, -1]).all() and hi[own + 5] == 1.0
    env4 = cached_batch(SMALL, 2, item_bearing=False)
    assert env4.task.item_slot == 4
    assert env4.task.groups[0].obs_dim == t.groups[0].obs_dim - 3 * t.k_items


def test_heterogeneous_speed_limits_reach_observation_and_physics():
    env = cached_batch(SMALL, 2)
    state, obs = env.reset(key(2))
    speed = np.asarray(state.task.speed)
    lo, hi = env.task.cfg.speed_range
    assert np.all((speed >= lo) & (speed <= hi)) and np.ptp(speed) > 0.05
    np.testing.assert_allclose(np.asarray(obs)[:, :2, 7], speed, rtol=1e-6)
    levels = np.asarray(state.task.agent_level)
    np.testing.assert_array_equal(np.asarray(obs)[:, :2, 6], levels)
    a = np.zeros(env.action_shape, np.float32)
    a[:, :2, 0] = env.task.cfg.max_speed  # full forward: each robot caps at its own limit
    for _ in range(8):
        state, obs, *_ = env.step(state, a)
    fwd = np.asarray(obs)[:, :2, 4]
    np.testing.assert_allclose(fwd, speed, atol=0.05)
    slow = speed < env.task.cfg.max_speed - 0.1
    assert slow.any() and np.all(fwd[slow] < env.task.cfg.max_speed - 0.05)


def test_spot_reward_goes_to_drones_for_new_sightings():
    env, state = make()
    bonus = env.task.cfg.spot_reward
    assert bonus > 0
    s = place(env, state, robots=[(-1.4, -1.4, 0.0), (-1.4, 1.4, 0.0)], items=[(1.3, 1.3)])
    s = forget(put_drones(env, s, [(1.3, 1.1)]))
    s, _, r, _, _, info = env.step(s, actions(env))
    assert "spot" in env.task.shaping_terms
    assert np.asarray(info["events"]["spotted"])[0].tolist() == [True, False]
    np.testing.assert_allclose(np.asarray(r)[0], [0, 0, bonus])
    _, _, r, _, _, _ = env.step(s, actions(env))
    np.testing.assert_allclose(np.asarray(r)[0], 0.0)  # seen before: nothing new
    assert "spot_reward" in mjmarl.config.shaping_fields(type(env.task.cfg))


def test_visual_tells_the_groups_apart():
    env, state = make()
    task = env.task
    vis = task.visual(jnp_tree_np(state.task), env.qpos(state)[0])
    robot_geom = task.model.geom("robot0/body_vis").id
    drone_geom = task.model.geom("drone0/rotor_vis").id
    np.testing.assert_allclose(vis.geom_rgba[robot_geom], ROBOT_RGBA)
    np.testing.assert_allclose(vis.geom_rgba[drone_geom], DRONE_RGBA)
    names = {m.name for m in vis.markers}
    assert {"drone0/sight", "item0/known", "robot0/level", "item1/level"} <= names


def jnp_tree_np(ts):
    return type(ts)(*(np.asarray(x)[0] for x in ts))


@pytest.mark.parametrize(
    "bad, match",
    [
        ({"action_mode": "discrete"}, "discrete"),
        ({"lidar_rays": 8}, "no lidar"),
        ({"speed_range": (0.5, 3.0)}, "speed_range"),
        ({"min_agent_level": 3}, "min_agent_level"),
        ({"comm": "radio"}, "comm"),
        ({"sight": 0.3}, "pick_radius"),
    ],
)
def test_bad_config_names_the_field(bad, match):
    with pytest.raises(ValueError, match=match):
        mjmarl.make_task(SMALL, **bad)


@pytest.mark.slow
def test_same_seed_same_300_steps_on_cpu():
    env = cached_batch(SMALL, 2)
    for seed in (0, 5):
        runs = []
        for _ in range(2):
            rng = np.random.default_rng(seed)
            state, obs = env.reset(key(seed))
            out = []
            for _ in range(300):
                state, obs, r, term, trunc, info = env.step(state, random_actions(env, rng))
                out.append(np.concatenate([np.asarray(obs).ravel(), np.asarray(r).ravel()]))
            runs.append(np.stack(out))
        np.testing.assert_array_equal(runs[0], runs[1])
    assert not np.array_equal(runs[0][:5], _first_obs(env, 0))


def _first_obs(env, seed):
    _, obs = env.reset(key(seed))
    return np.asarray(obs).ravel()


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["mjx", "warp"])
def test_cpu_and_mjx_agree_on_a_scripted_episode(backend):
    """CPU and MJX-JAX, and CPU and MuJoCo Warp: the same positions, events, rewards and
    observations over 50 scripted steps of the mixed team."""
    from ..backends.test_mjx import run_both

    policies = {}

    def scripted(env, state, t):
        if "p" not in policies:
            policies["p"] = scripted_policy(env)
        return policies["p"](state, None)

    events, worst = run_both(SMALL, 50, scripted, backend=backend)
    assert events["collected"] >= 1, events  # items were collected on both alike


@pytest.mark.slow
def test_scripted_team_beats_random_on_the_default_preset():
    env = cached_batch("scout-pick-2d4r", 8, spot_reward=0.0)  # returns without shaping
    scripted = evaluate(env, scripted_policy(env), episodes=8, seed=0)
    rand = evaluate(env, "random", episodes=8, seed=0)
    assert scripted.max_return == 6.0
    assert scripted.mean_return >= 0.8 * scripted.max_return, scripted.returns
    assert rand.mean_return < 0.2 * scripted.mean_return, rand.returns
    assert scripted.metrics["collected_fraction"].mean() >= 0.8


def test_mjx_kernel_reads_padded_actions_like_the_cpu_act():
    """The host act (NumPy) and the traced one (JAX) write the same controls."""
    env = cached_batch(SMALL, 2)
    state, _ = env.reset(key(3))
    a = random_actions(env, np.random.default_rng(0))
    ts = state.task
    host = env.task.act(type(ts)(*(np.asarray(x) for x in ts)), a)
    traced = env.task.act(ts, jnp.asarray(a))
    np.testing.assert_allclose(np.asarray(traced), host, atol=1e-6)

"""Delivery rules: loading, unloading, blocking by contacts, requests, rewards."""

import numpy as np
import pytest

from ..conftest import cached_batch, key, random_actions


def env_state(**kw):
    env = cached_batch("delivery-tiny-2ag", 1, **kw)
    state, _ = env.reset(key(0))
    return env, state


def put(env, state, poses):
    q = np.array(env.qpos(state)[0])
    for i, pose in enumerate(poses):
        q[env.task.robots.qpos[i]] = pose
    return env.replace_phys(state, 0, qpos=q, qvel=np.zeros(env.task.model.nv))


def act(env, load=(), motion=None):
    a = np.zeros(env.action_shape, np.float32)
    a[0, :, 2] = -1.0
    for i in load:
        a[0, i, 2] = 1.0
    if motion is not None:
        for i, m in motion.items():
            a[0, i, :2] = m
    return a


def slot(env, j):
    return env.task.layout.slots[j]


def aisle(env):
    return env.task.layout.free


def test_load_only_under_a_shelf_and_unload_only_on_a_free_slot():
    env, state = env_state()
    free = aisle(env)
    s = put(env, state, [(*free[0], 0.0), (*free[-1], 0.0)])
    s1, *_, info = env.step(s, act(env, load=[0]))
    assert not np.asarray(info["events"]["loaded"])[0, 0]  # in an aisle: nothing
    assert np.all(np.asarray(s1.task.carried) == -1)
    s = put(env, state, [(*slot(env, 3), 0.0), (*free[-1], 0.0)])
    s2, *_, info = env.step(s, act(env, load=[0]))
    assert np.asarray(info["events"]["loaded"])[0, 0]
    assert int(np.asarray(s2.task.carried)[0, 0]) == 3
    assert int(np.asarray(s2.task.shelf_slot)[0, 3]) == -1
    # unloading on an occupied slot or in an aisle does nothing ...
    s3 = put(env, s2, [(*slot(env, 2), 0.0), (*free[-1], 0.0)])
    s4, *_, info = env.step(s3, act(env, load=[0]))
    assert not np.asarray(info["events"]["unloaded"])[0, 0]
    assert int(np.asarray(s4.task.carried)[0, 0]) == 3
    # ... on a free slot it stores the shelf there
    s5 = put(env, s4, [(*slot(env, 3), 0.0), (*free[-1], 0.0)])
    s6, *_, info = env.step(s5, act(env, load=[0]))
    assert np.asarray(info["events"]["unloaded"])[0, 0]
    assert int(np.asarray(s6.task.shelf_slot)[0, 3]) == 3
    assert int(np.asarray(s6.task.carried)[0, 0]) == -1


def drive_into_block(env, state, steps=40):
    """Robot 0 starts in the aisle left of slot 0 and drives +x into the block."""
    x0, y0 = slot(env, 0)
    start = (x0 - env.task.cfg.cell_size, y0, 0.0)
    free = aisle(env)
    s = put(env, state, [start, (*free[-1], 0.0)])
    for _ in range(steps):
        s, *_ = env.step(s, act(env, motion={0: (0.5, 0.0)}))
    return s, x0


@pytest.mark.parametrize("solver", ["newton", "cg"])
def test_unloaded_robot_passes_under_loaded_robot_is_stopped(solver):
    env, state = env_state(solver=solver)
    s, x0 = drive_into_block(env, state)
    x_unloaded = env.qpos(s)[0][env.task.robots.qpos[0, 0]]
    assert x_unloaded > x0 + 0.3  # drove under both shelves of the row
    # now carry a shelf (taken from another slot) and try again
    loaded = state._replace(
        task=state.task._replace(
            carried=np.array([[7, -1]], np.int32),
            shelf_slot=np.where(np.arange(8) == 7, -1, np.asarray(state.task.shelf_slot)),
        )
    )
    s, x0 = drive_into_block(env, loaded)
    x_loaded = env.qpos(s)[0][env.task.robots.qpos[0, 0]]
    # stopped by the contact between its raised plate and shelf 0's board
    assert x_loaded < x0 - 0.3
    assert x_loaded > x0 - 0.4


@pytest.mark.parametrize(
    "mode,expect", [("individual", [1.0, 0.0]), ("global", [1.0, 1.0]), ("two_stage", [0.5, 0.0])]
)
def test_delivery_rewards_and_request_replacement(mode, expect):
    env, state = env_state(reward=mode)
    req = np.asarray(state.task.requested)[0]
    j = int(np.flatnonzero(req)[0])
    ts = state.task._replace(
        carried=np.array([[j, -1]], np.int32),
        shelf_slot=np.where(np.arange(8) == j, -1, np.asarray(state.task.shelf_slot)),
    )
    st = env.task.layout.stations[0]
    s = put(env, state._replace(task=ts), [(*st, 0.0), (*aisle(env)[0], 0.0)])
    s1, _, r, *_, info = env.step(s, act(env))
    assert np.asarray(info["events"]["delivered"])[0, 0]
    np.testing.assert_allclose(r[0], expect)
    new_req = np.asarray(s1.task.requested)[0]
    assert not new_req[j] and new_req.sum() == req.sum()  # replaced, queue size constant
    stored = np.asarray(s1.task.shelf_slot)[0] >= 0
    assert np.all(stored[new_req])  # new requests are stored shelves
    if mode == "two_stage":  # putting the delivered shelf back earns the other half
        s2 = put(env, s1, [(*slot(env, j), 0.0), (*aisle(env)[0], 0.0)])
        _, _, r2, *_, info = env.step(s2, act(env, load=[0]))
        assert np.asarray(info["events"]["returned"])[0, 0]
        np.testing.assert_allclose(r2[0], [0.5, 0.0])


def test_shelves_conserved_and_requests_constant_under_random_play():
    env = cached_batch("delivery-small-4ag", 8)
    state, _ = env.reset(key(4))
    rng = np.random.default_rng(0)
    S = env.task.n_slots
    for _ in range(300):
        a = random_actions(env, rng)
        state, *_ = env.step(state, a)
        slot_of = np.asarray(state.task.shelf_slot)
        carried = np.asarray(state.task.carried)
        for b in range(8):
            stored = slot_of[b][slot_of[b] >= 0]
            held = carried[b][carried[b] >= 0]
            assert len(stored) + len(held) == S  # every shelf in exactly one place
            assert len(set(stored)) == len(stored)  # one shelf per slot
            assert set(held).isdisjoint(np.flatnonzero(slot_of[b] >= 0))
        assert np.all(np.asarray(state.task.requested).sum(axis=1) == env.task.cfg.queue)


def test_bad_delivery_configs():
    from mjmarl import make_task

    with pytest.raises(ValueError, match="request_queue_size"):
        make_task("delivery-tiny-2ag", request_queue_size=7)
    with pytest.raises(ValueError, match="robots do not fit"):
        make_task("delivery-tiny-2ag", n_agents=40)


def test_loading_takes_the_shelf_on_that_slot_while_another_is_carried():
    # shelf 3 is carried (slot 3 free); robot 1 loads at the last slot, which holds shelf 7:
    # a carried shelf's slot index (-1) must never alias the last slot
    env, state = env_state()
    ts = state.task._replace(
        carried=np.array([[3, -1]], np.int32),
        shelf_slot=np.where(np.arange(8) == 3, -1, np.asarray(state.task.shelf_slot)),
    )
    s = put(env, state._replace(task=ts), [(*aisle(env)[0], 0.0), (*slot(env, 7), 0.0)])
    s1, *_, info = env.step(s, act(env, load=[1]))
    assert np.asarray(info["events"]["loaded"])[0, 1]
    np.testing.assert_array_equal(np.asarray(s1.task.carried)[0], [3, 7])
    assert int(np.asarray(s1.task.shelf_slot)[0, 7]) == -1
    assert int(np.asarray(s1.task.shelf_slot)[0, 3]) == -1


@pytest.mark.parametrize("robot", ["planar", "wheeled"])
def test_carried_shelf_clears_its_own_lift_plate(robot):
    """A loaded robot's raised plate must not touch the board of the shelf it carries
    (the wheeled base sits 5 cm higher: the carried shelf rides higher with it)."""
    import jax.numpy as jnp
    import mujoco

    env = cached_batch("delivery-tiny-2ag", 1, robot=robot)
    state, _ = env.reset(key(0))
    q = jnp.asarray(env.qpos(state)[0])
    xy, yaw = env.task.robots.pose(q)
    xy = np.array(xy)
    xy[0] = slot(env, 0)
    q = np.asarray(env.task.robots.write_pose(q, jnp.asarray(xy), yaw))
    state = env.replace_phys(state, 0, qpos=q, qvel=np.zeros(env.task.model.nv))
    state, *_ = env.step(state, act(env, load=[0]))
    assert int(np.asarray(state.task.carried)[0, 0]) == 0
    for _ in range(30):
        state, *_ = env.step(state, act(env))
    model = env.task.model
    data = env.physics.to_mjdata(state.phys, 0, mujoco.MjData(model))
    plate, board = model.geom("robot0/lift/plate").id, model.geom("shelf0/board").id
    pairs = {frozenset((int(c.geom1), int(c.geom2))) for c in data.contact[: data.ncon]}
    assert frozenset((plate, board)) not in pairs
    base = model.body("robot0/base").id
    assert abs(data.xpos[base][2] - model.body_pos[base][2]) < 0.01  # not pressed down


def shaped_env(**kw):
    env = cached_batch("delivery-tiny-2ag", 1, shaping=2.0, request_queue_size=1, **kw)
    state, _ = env.reset(key(1))
    return env, state


def place(env, state, poses, **task):
    """Teleport the robots and tell the task where they are (no progress for the jump)."""
    xy = np.array([[p[0], p[1]] for p in poses], np.float32)[None]
    return put(env, state._replace(task=state.task._replace(xy=xy, **task)), poses)


def drive(env, s, steps, speed):
    """Robot 0 drives straight at ``speed``; its per-step progress and positions."""
    gains, xys = [], [np.asarray(env.qpos(s)[0])[env.task.robots.qpos[0, :2]]]
    for _ in range(steps):
        s, _, r, *_, info = env.step(s, act(env, motion={0: (speed, 0.0)}))
        terms = info["reward_terms"]
        np.testing.assert_allclose(r, terms["deliver"] + terms["return"] + terms["progress"])
        gains.append(float(np.asarray(terms["progress"])[0, 0]))
        xys.append(np.asarray(env.qpos(s)[0])[env.task.robots.qpos[0, :2]])
    return s, np.array(gains), np.array(xys)


def facing(src, dst):
    return float(np.arctan2(dst[1] - src[1], dst[0] - src[0]))


def test_shaping_rewards_progress_towards_the_requested_shelf():
    env, state = shaped_env()
    j = int(np.flatnonzero(np.asarray(state.task.requested)[0])[0])
    goal = slot(env, j)  # shelves start on the slot of their index
    free = aisle(env)
    far = free[np.argmax(np.linalg.norm(free - goal, axis=1))]
    other = free[np.argmax(np.linalg.norm(free - far, axis=1))]
    s = place(env, state, [(*far, facing(far, goal)), (*other, 0.0)])
    s, fwd, xy_f = drive(env, s, 12, 0.6)
    _, back, xy_b = drive(env, s, 12, -0.6)
    d = lambda p: float(np.linalg.norm(p - goal))  # noqa: E731
    assert np.all(fwd > 0)  # every step towards the shelf earns
    assert np.all(back[1:] < 0)  # every step away costs (the first still brakes)
    # the term telescopes: its sum is w x (distance gained), so going back and forth
    # earns only the net gain
    np.testing.assert_allclose(fwd.sum(), 2.0 * (d(xy_f[0]) - d(xy_f[-1])), atol=1e-4)
    total = fwd.sum() + back.sum()
    np.testing.assert_allclose(total, 2.0 * (d(xy_f[0]) - d(xy_b[-1])), atol=1e-4)
    # one step gains at most w * max_speed * dt
    dt = env.task.cfg.timestep * env.task.cfg.substeps
    assert fwd.max() <= 2.0 * env.task.cfg.max_speed * dt + 1e-6


def test_shaping_goal_is_the_station_while_carrying_a_requested_shelf():
    env, state = shaped_env()
    j = int(np.flatnonzero(np.asarray(state.task.requested)[0])[0])
    st = env.task.layout.stations[0]
    c = env.task.cfg.cell_size
    start = np.array([st[0] - 2 * c, st[1]], np.float32)  # bottom row, two cells left
    slot_of = np.where(np.arange(8) == j, -1, np.asarray(state.task.shelf_slot))
    s = place(
        env,
        state,
        [(*start, 0.0), (*aisle(env)[0], 0.0)],
        carried=np.array([[j, -1]], np.int32),
        shelf_slot=slot_of,
    )
    _, gains, xys = drive(env, s, 10, 0.6)
    assert np.all(gains > 0)
    d = lambda p: float(np.linalg.norm(p - st))  # noqa: E731
    np.testing.assert_allclose(gains.sum(), 2.0 * (d(xys[0]) - d(xys[-1])), atol=1e-4)


def test_no_shaping_term_by_default_and_evaluations_turn_it_off():
    from mjmarl.engine.registry import evaluation_overrides

    env, state = env_state()
    _, *_, info = env.step(state, act(env))
    assert set(info["reward_terms"]) == {"deliver", "return"}
    assert env.task.cfg.shaping == 0.0
    assert evaluation_overrides("delivery-tiny-2ag", {"shaping": 0.5, "max_steps": 9}) == {
        "shaping": 0.0,
        "max_steps": 9,
    }
    assert evaluation_overrides("delivery-tiny-2ag", {"max_steps": 9}) == {"max_steps": 9}
    assert evaluation_overrides("picking-4ag", {"n_items": 3}) == {"n_items": 3}
    with pytest.raises(ValueError, match="shaping"):
        cached_batch("delivery-tiny-2ag", 1, shaping=-1.0)


def test_step_uniform_draws_are_uniform_independent_and_reproducible():
    """The per-step draw of new requests (a counter hash, not jax.random; see
    ``step_uniform``): floats in [0, 1), uniform over 10 bins and over which of 8
    shelves scores best, uncorrelated between steps, no key repeated along a
    chain of 4000 steps, and the same key gives the same draw."""
    import jax

    from mjmarl.tasks.base import step_uniform

    def chain(key, steps, n=8):
        def body(k, _):
            k, u = step_uniform(k, n)
            return k, (k, u)

        return jax.lax.scan(body, key, None, length=steps)[1]

    keys, u = (np.asarray(x) for x in jax.jit(chain, static_argnums=1)(np.uint32([0, 1]), 4000))
    assert u.dtype == np.float32 and u.min() >= 0.0 and u.max() < 1.0
    counts = np.histogram(u, bins=10, range=(0, 1))[0]
    expected = u.size / 10
    assert ((counts - expected) ** 2 / expected).sum() < 27.9  # chi-square, 9 dof, p = 0.001
    assert np.abs(u.mean(axis=0) - 0.5).max() < 0.02  # no counter position is biased
    best = np.bincount(u.argmax(axis=1), minlength=8)
    assert np.abs(best - 500).max() < 4 * np.sqrt(500 * 7 / 8)
    lag = np.corrcoef(u[:-1].ravel(), u[1:].ravel())[0, 1]
    assert abs(lag) < 0.05
    assert len({tuple(k) for k in keys}) == len(keys)
    k1, u1 = step_uniform(np.uint32([7, 9]), 5)
    k2, u2 = step_uniform(np.uint32([7, 9]), 5)
    np.testing.assert_array_equal(u1, u2)
    np.testing.assert_array_equal(k1, k2)
    for other in ([8, 9], [7, 10]):
        assert not np.array_equal(step_uniform(np.uint32(other), 5)[1], u1)

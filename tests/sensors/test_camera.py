"""Agent cameras (mjmarl.sensors.camera): layout, what the images show, determinism,
auto-reset frames and bad config, on the CPU backend."""

from __future__ import annotations

import jax
import numpy as np
import pytest

import mjmarl
from mjmarl.engine import make_batch
from mjmarl.engine.batch import UnsupportedError

SMALL = {"camera_width": 16, "camera_height": 12}


@pytest.mark.parametrize(
    "mode, seg, keys",
    [
        ("rgb", False, ("rgb",)),
        ("depth", False, ("depth",)),
        ("rgb+depth", True, ("rgb", "depth", "segmentation")),
    ],
)
def test_spaces_and_batched_layout(mode, seg, keys):
    env = make_batch("picking-4ag", 2, camera=mode, camera_segmentation=seg, **SMALL)
    cam = env.camera
    assert tuple(cam.spaces) == keys
    want = {
        "rgb": ((12, 16, 3), np.uint8),
        "depth": ((12, 16, 1), np.float32),
        "segmentation": ((12, 16, 1), np.uint8),
    }
    assert {k: (s, d) for k, (s, d, _, _) in cam.spaces.items()} == {k: want[k] for k in keys}
    state, obs = env.reset(jax.random.PRNGKey(0))
    assert list(obs) == ["state", *keys]
    assert obs["state"].shape == (2, 4, env.task.obs_dim) and obs["state"].dtype == np.float32
    for k in keys:
        assert obs[k].shape == (2, 4, *want[k][0]) and obs[k].dtype == want[k][1]
    state, obs, *_, info = env.step(state, np.zeros(env.action_shape, np.float32))
    assert list(obs) == list(info["final_obs"]) == ["state", *keys]
    if "depth" in keys:
        assert 0.0 <= obs["depth"].min() and obs["depth"].max() <= 1.0
    if seg:
        assert obs["segmentation"].max() <= len(cam.class_names) - 1


def test_off_by_default_leaves_the_model_and_obs_alone():
    env = make_batch("picking-4ag", 1)
    model = env.task.model
    assert env.camera is None and env.task.camera is None
    assert all(not model.camera(c).name.startswith("agent") for c in range(model.ncam))
    _, obs = env.reset(jax.random.PRNGKey(0))
    assert isinstance(obs, np.ndarray)


@pytest.mark.parametrize(
    "overrides, match",
    [
        ({"camera": "infrared"}, "camera"),
        ({"obs": "sensors"}, "needs a sensor"),
        ({"camera_segmentation": True}, "camera_segmentation=True needs a camera"),
        ({"camera": "rgb", "camera_width": 0}, "camera_width"),
    ],
)
def test_bad_config_is_refused(overrides, match):
    with pytest.raises(ValueError, match=match):
        mjmarl.make_task("picking-4ag", **overrides)


def test_mixed_group_task_refuses_a_camera():
    with pytest.raises(ValueError, match="camera"):
        mjmarl.make_task("scout-pick-1d2r", camera="rgb")


def test_mjx_backend_refuses_a_camera_at_make_time():
    with pytest.raises(UnsupportedError, match="camera"):
        make_batch("picking-4ag", 1, "mjx", camera="rgb")


# ------------------------------------------------------------------ what the images show
def posed(env, state, robot_pose, item_xy):
    """``state``'s physics rows with the robot at ``robot_pose`` (x, y, yaw) and the
    item at ``item_xy`` (parked below the floor for None)."""
    rows = np.array(state.phys)
    phys = env.physics
    qpos = rows[:, phys.sl_qpos]
    qpos[:, env.task.robots.qpos[0]] = robot_pose
    rows[:, phys.sl_qpos] = qpos
    mocap = rows[:, phys.sl_mocap].reshape(len(rows), -1, 3)
    mocap[:, 0] = (*item_xy, 0.0) if item_xy is not None else (0.0, 0.0, -10.0)
    rows[:, phys.sl_mocap] = mocap.reshape(len(rows), -1)
    return rows


@pytest.fixture(scope="module")
def one_robot():
    """One robot and one item, every image on, 15x15 (odd: the centre pixel's ray
    is the optical axis)."""
    env = make_batch(
        "picking-4ag",
        1,
        n_agents=1,
        n_items=1,
        camera="rgb+depth",
        camera_segmentation=True,
        camera_width=15,
        camera_height=15,
    )
    state, _ = env.reset(jax.random.PRNGKey(0))
    return env, state


def test_a_robot_facing_an_item_sees_its_colour_and_class(one_robot):
    env, state = one_robot
    cam = env.camera
    seen = env.backend.images(posed(env, state, (0.0, 0.0, 0.0), (0.6, 0.0)))
    empty = env.backend.images(posed(env, state, (0.0, 0.0, 0.0), None))
    r, g, b = seen["rgb"][0, 0, 7, 7].astype(int)  # the item is red (0.85, 0.2, 0.2)
    assert r > 2 * g and r > 2 * b, (r, g, b)
    assert not np.array_equal(empty["rgb"][0, 0, 7, 7], seen["rgb"][0, 0, 7, 7])
    item = cam.class_names.index("item")
    assert seen["segmentation"][0, 0, 7, 7, 0] == item
    assert item not in empty["segmentation"]
    # the item is 0.6 - 0.16 (camera mount) - 0.1 (radius) ahead, near the axis
    assert 0.3 / cam.far < seen["depth"][0, 0, 7, 7, 0] < 0.45 / cam.far
    # row 0 is the top: the floor (class 0, near) is at the bottom, nothing at the top
    assert empty["depth"][0, 0, -1].max() < empty["depth"][0, 0, 0].min()


def test_an_item_just_ahead_of_the_lens_is_not_clipped(one_robot):
    """The near plane is 1 cm (MuJoCo's default, 1 % of the extent, was 12 cm)."""
    env, state = one_robot
    cam = env.camera
    # ball surface 0.16 + 0.1 + 0.03 - 0.1 - 0.16 = 3 cm ahead of the camera
    img = env.backend.images(posed(env, state, (0.0, 0.0, 0.0), (0.29, 0.0)))
    assert img["segmentation"][0, 0, 7, 7, 0] == cam.class_names.index("item")
    assert abs(img["depth"][0, 0, 7, 7, 0] * cam.far - 0.03) < 0.01


def test_depth_of_a_wall_at_a_known_distance(one_robot):
    env, state = one_robot
    cam = env.camera
    # the east wall's inner face is at x = 2.0; the camera sits 0.16 m ahead of the
    # robot's centre and looks 10 degrees down: along its axis the wall is h / cos(10)
    x = 1.2
    h = 2.0 - (x + 0.16)
    img = env.backend.images(posed(env, state, (x, 0.0, 0.0), None))
    z = img["depth"][0, 0, 7, 7, 0] * cam.far
    assert abs(z - h / np.cos(np.radians(10.0))) < 0.01, z
    assert img["segmentation"][0, 0, 7, 7, 0] == cam.class_names.index("wall")
    # turned around, the west wall is 3 m away: the axis meets the floor first,
    # 0.17 m (the mount's height) / sin(10 degrees) from the camera
    back = env.backend.images(posed(env, state, (x, 0.0, np.pi), None))
    zb = back["depth"][0, 0, 7, 7, 0] * cam.far
    assert abs(zb - 0.17 / np.sin(np.radians(10.0))) < 0.01, zb
    assert back["segmentation"][0, 0, 7, 7, 0] == 0  # the floor is class 0


def test_tiles_of_several_envs_and_agents_are_each_their_own_camera():
    """Each (env, agent) tile shows that agent's view: the same pose gives the same
    image whatever tile it lands in, and the tiling matches one env at a time."""
    env = make_batch("picking-4ag", 3, camera="rgb", **SMALL)
    state, obs = env.reset(jax.random.PRNGKey(1))
    one = make_batch("picking-4ag", 1, camera="rgb", **SMALL)
    for b in range(3):
        np.testing.assert_array_equal(
            one.backend.images(state.phys[b : b + 1])["rgb"][0], obs["rgb"][b]
        )
    assert len({obs["rgb"][b, i].tobytes() for b in range(3) for i in range(4)}) == 12


@pytest.mark.parametrize(
    "preset, names, shown",
    [
        ("delivery-tiny-2ag", ("nothing", "wall", "robot", "shelf", "station"), "shelf"),
        ("coverage-4ag", ("nothing", "wall", "drone", "target", "covered", "hazard"), "target"),
    ],
)
def test_every_task_family_segments_its_own_classes(preset, names, shown):
    """Delivery robots see the shelves ahead of them; drones, looking down, see the
    floor's targets (lidar classes first, then the task's extras)."""
    env = make_batch(preset, 4, camera="rgb", camera_segmentation=True, **SMALL)
    assert env.camera.class_names == names
    _, obs = env.reset(jax.random.PRNGKey(0))
    assert names.index(shown) in obs["segmentation"]
    assert obs["segmentation"].max() < len(names)


# ------------------------------------------------------------------ engine semantics
@pytest.mark.slow
def test_same_seed_gives_bit_equal_images_over_500_steps():
    envs = [make_batch("picking-2ag-camera-small", 2) for _ in range(2)]
    states, obs = zip(*(e.reset(jax.random.PRNGKey(5)) for e in envs), strict=True)
    states = list(states)
    rng = np.random.default_rng(0)
    lo, hi = envs[0].action_space.low, envs[0].action_space.high
    changed = 0
    prev = obs[0]["rgb"]
    for _ in range(500):
        a = rng.uniform(lo, hi, envs[0].action_shape).astype(np.float32)
        outs = [e.step(s, a) for e, s in zip(envs, states, strict=True)]
        states = [o[0] for o in outs]
        for k in ("state", "rgb"):
            np.testing.assert_array_equal(outs[0][1][k], outs[1][1][k])
        changed += not np.array_equal(prev, outs[0][1]["rgb"])
        prev = outs[0][1]["rgb"]
    assert changed > 400  # the robots move: the pictures change


def test_autoreset_frame_is_the_new_episodes_and_final_obs_the_last():
    env = make_batch("picking-4ag", 2, camera="rgb", max_steps=3, **SMALL)
    state, obs = env.reset(jax.random.PRNGKey(2))
    a = np.zeros(env.action_shape, np.float32)
    a[..., 0] = 1.0  # drive forward: the last frame differs from the first
    for _ in range(3):
        before = state
        state, obs, _, _, trunc, info = env.step(state, a)
    assert trunc.all() and info["final_state"] is not state
    fresh = make_batch("picking-4ag", 2, camera="rgb", max_steps=3, **SMALL).backend
    np.testing.assert_array_equal(obs["rgb"], fresh.images(state.phys)["rgb"])
    np.testing.assert_array_equal(
        info["final_obs"]["rgb"], fresh.images(info["final_state"].phys)["rgb"]
    )
    assert not np.array_equal(obs["rgb"], info["final_obs"]["rgb"])
    assert not np.array_equal(before.phys, state.phys)


def test_final_images_false_leaves_only_the_final_frames_out():
    """``final_images=False``: the same observations, rewards and final state vectors,
    no images in ``final_obs`` (step and rollout); kept through pickling; a non-bool
    is refused by name."""
    import pickle

    kw = dict(camera="rgb", max_steps=3, **SMALL)
    full = make_batch("picking-4ag", 2, **kw)
    lean = make_batch("picking-4ag", 2, final_images=False, **kw)
    assert full.final_images and not lean.final_images
    (fs, fo), (ls, lo) = full.reset(jax.random.PRNGKey(2)), lean.reset(jax.random.PRNGKey(2))
    a = np.zeros(full.action_shape, np.float32)
    a[..., 0] = 1.0
    for _ in range(3):
        fs, fo, fr, *_, fi = full.step(fs, a)
        ls, lo, lr, *_, li = lean.step(ls, a)
        assert list(lo) == list(fo) == ["state", "rgb"]
        for k in fo:
            np.testing.assert_array_equal(lo[k], fo[k])
        np.testing.assert_array_equal(lr, fr)
        assert list(li["final_obs"]) == ["state"]
        np.testing.assert_array_equal(li["final_obs"]["state"], fi["final_obs"]["state"])
    assert np.asarray(li["done"]).all()  # the auto-reset step: full renders final frames
    assert not np.array_equal(fi["final_obs"]["rgb"], fo["rgb"])

    def policy(obs, key):
        return a

    _, _, traj = lean.rollout(ls, lo, policy, 2, jax.random.PRNGKey(1))
    assert list(traj["final_obs"]) == ["state"] and traj["obs"]["rgb"].shape[:2] == (2, 2)
    assert pickle.loads(pickle.dumps(lean)).final_images is False
    with pytest.raises(ValueError, match="final_images must be True or False, got 'no'"):
        make_batch("picking-4ag", 1, final_images="no", **kw)


def test_no_camera_step_returns_arrays_and_rollout_stacks_dicts():
    env = make_batch("picking-2ag-camera-small", 2)
    state, obs = env.reset(jax.random.PRNGKey(0))

    def policy(obs, key):
        return np.zeros(env.action_shape, np.float32)

    state, obs, traj = env.rollout(state, obs, policy, 4, jax.random.PRNGKey(1))
    assert traj["obs"]["rgb"].shape == (4, 2, 2, 16, 16, 3)
    assert traj["final_obs"]["state"].shape == (4, 2, 2, env.task.obs_dim)


# ------------------------------------------------------------------ PettingZoo
def test_pettingzoo_dict_spaces_api_test_and_copies():
    import copy
    import pickle

    from gymnasium import spaces
    from pettingzoo.test import parallel_api_test

    env = mjmarl.parallel_env("picking-2ag-camera-small")
    space = env.observation_space("robot_0")
    assert isinstance(space, spaces.Dict) and list(space) == ["state", "rgb"]
    assert space["rgb"].shape == (16, 16, 3) and space["rgb"].dtype == np.uint8
    parallel_api_test(env, num_cycles=60)
    obs, _ = env.reset(seed=4)
    assert all(space.contains(o) for o in obs.values())
    acts = [{a: env.action_space(a).sample() for a in env.agents} for _ in range(5)]
    env.step(acts[0])
    twins = [pickle.loads(pickle.dumps(env)), copy.deepcopy(env)]
    for act in acts[1:]:
        want = env.step(act)[0]
        for twin in twins:
            got = twin.step(act)[0]
            for a in want:
                for k in want[a]:
                    np.testing.assert_array_equal(got[a][k], want[a][k])

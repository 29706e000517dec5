"""Lidar (mjmarl.sensors.lidar) on the CPU backend: the ray cast against MuJoCo C's
mj_ray, readings of robots placed by hand (ranges, classes, no self-hits), the
observation modes, config errors, determinism, the PettingZoo API and recordings."""

from __future__ import annotations

import jax
import mujoco
import numpy as np
import pytest

import mjmarl
from mjmarl.scene.arena import WALL_GEOMS
from mjmarl.sensors import Lidar

LIDAR = dict(lidar_rays=8, lidar_classes=True)


def _place(env, state, env_i, qpos_of, mocap=None):
    """``state`` with robot poses ``qpos_of`` {robot: (x, y, yaw)} (and mocap poses)."""
    task = env.task
    q = np.array(env.physics.qpos(state.phys)[env_i])
    for i, pose in qpos_of.items():
        q[task.robots.qpos[i]] = pose
    rows = env.physics.replace(state.phys, env_i, qpos=q, qvel=np.zeros(task.model.nv))
    if mocap is not None:
        rows[env_i, env.physics.sl_mocap] = np.asarray(mocap, np.float64).ravel()
    return state._replace(phys=rows)


def _still(env):
    return np.zeros(env.action_shape, np.float32)


# ------------------------------------------------------------------ the ray cast
@pytest.mark.parametrize("preset", ["picking-4ag", "delivery-tiny-2ag"])
def test_cast_matches_mujoco_mj_ray(preset):
    """Distances within float32 rounding and the same geom as mj_ray (C), with the
    agent's own body excluded, over random poses; delivery at shelf height adds
    moving boxes (the boards) and a second body per robot (the lift)."""
    task = mjmarl.make_task(preset)
    m = task.model
    if preset == "picking-4ag":
        seen = [
            ("wall", task.geom_ids(WALL_GEOMS)),
            ("robot", task.geom_ids([f"robot{i}/chassis" for i in range(4)])),
            ("item", task.item_geom),
        ]
        height = 0.15
    else:
        n = task.n_agents
        robot = [f"robot{i}/{g}" for i in range(n) for g in ("chassis", "lift/plate")]
        walls = task.geom_ids(WALL_GEOMS)
        seen = [("wall", walls), ("robot", task.geom_ids(robot)), ("shelf", task.board_geom)]
        height = 0.45
    lidar = Lidar.make(
        m,
        task.robots.body,
        n_rays=24,
        fov=270,
        max_range=10.0,
        classes=True,
        height=height,
        seen=seen,
    )
    group = np.zeros(6, np.uint8)
    group[np.unique(m.geom_group[lidar.geoms])] = 1
    # mj_ray sees every geom of those groups: the lidar's, and no other
    visible = set(lidar.geoms.tolist())
    assert all(g in visible for g in range(m.ngeom) if group[m.geom_group[g]])
    data = mujoco.MjData(m)
    rng = np.random.default_rng(0)
    cast = jax.jit(lidar.cast)
    hits = 0
    for _ in range(4):
        data.qpos[:] = m.qpos0
        for i in range(task.n_agents):
            data.qpos[task.robots.qpos[i]] = [*rng.uniform(-0.9, 0.9, 2), rng.uniform(-3, 3)]
        data.mocap_pos[:] = np.c_[rng.uniform(-0.9, 0.9, (m.nmocap, 2)), np.zeros(m.nmocap)]
        if preset != "picking-4ag":
            data.qpos[m.jnt_qposadr[m.joint("robot0/lift/z").id]] = 0.3  # a raised plate
        mujoco.mj_kinematics(m, data)
        frames = lidar.frames(data.geom_xpos, data.geom_xmat, data.xpos, data.xmat)
        got = cast(frames)
        (ox, oy, oz), (vx, vy) = lidar.rays(frames)
        for i in range(task.n_agents):
            for k in range(lidar.n_rays):
                gid = np.zeros(1, np.int32)
                pnt = np.array([ox[i], oy[i], oz[i]], np.float64)
                vec = np.array([vx[i, k], vy[i, k], 0.0])
                body = int(task.robots.body[i])
                want = mujoco.mj_ray(m, data, pnt, vec, group, 1, body, gid)
                # the lift is a body of its own: mj_ray excludes one body, so skip rays
                # that hit the agent's own lift (the lidar ignores its whole robot)
                if gid[0] >= 0 and m.body_rootid[m.geom_bodyid[gid[0]]] == body:
                    continue
                h = int(got.hit[i, k])
                assert (lidar.geoms[h] if h >= 0 else -1) == gid[0]
                if gid[0] >= 0:
                    hits += 1
                    assert float(got.dist[i, k]) == pytest.approx(want, abs=1e-4)
                else:
                    assert np.isinf(float(got.dist[i, k]))
    assert hits > 40


def test_only_spheres_and_boxes_are_seen():
    task = mjmarl.make_task("picking-4ag")
    vis = task.geom_ids(["robot0/body_vis"])  # a cylinder
    with pytest.raises(ValueError, match="spheres and boxes only; geom 'robot0/body_vis'"):
        Lidar.make(
            task.model,
            task.robots.body,
            n_rays=4,
            fov=360,
            max_range=3,
            classes=False,
            height=0.15,
            seen=[("robot", vis)],
        )


# ------------------------------------------------------------------ readings in the engine
def test_known_distances_classes_and_no_self_hits():
    """Robot 0 at (1, 0) facing +x, robot 1 at (1, -1.5), the item at (-1, 0): the
    four rays of a full circle (back, right, ahead, left) read the item (1.9 m), robot
    1's chassis (1.35 m), the wall at x = 2 (1 m) and the wall at y = 2 (2 m)."""
    env = mjmarl.make_batch(
        "picking-4ag", 1, n_agents=2, n_items=1, lidar_rays=4, lidar_classes=True, lidar_range=3.0
    )
    state, _ = env.reset(jax.random.PRNGKey(0))
    state = _place(env, state, 0, {0: (1.0, 0.0, 0.0), 1: (1.0, -1.5, np.pi / 2)}, [(-1, 0, 0)])
    _, obs, *_ = env.step(state, _still(env))
    block = np.asarray(obs)[0, 0, -8:]
    np.testing.assert_allclose(block[:4] * 3.0, [1.9, 1.35, 1.0, 2.0], atol=2e-3)
    np.testing.assert_array_equal(block[4:], [3, 2, 1, 1])  # item, robot, wall, wall
    # robot 1 faces +y: back to the wall at y = -2, right to x = 2, robot 0 ahead
    other = np.asarray(obs)[0, 1, -8:]
    np.testing.assert_allclose(other[:3] * 3.0, [0.5, 1.0, 1.35], atol=2e-3)
    np.testing.assert_array_equal(other[4:7], [1, 1, 2])
    # a lidar inside its own chassis sphere: no ray stops at its surface (0.15 m)
    assert np.all(np.asarray(obs)[0, :, -8:-4] * 3.0 > 0.4)


def test_first_observation_reads_the_initial_pose_and_range_caps():
    """The reset's readings equal a step's from rest at the same pose; beyond
    lidar_range a ray reads 1.0 and class 0."""
    env = mjmarl.make_batch("picking-4ag", 2, lidar_rays=16, lidar_classes=True, lidar_range=0.8)
    state, obs0 = env.reset(jax.random.PRNGKey(3))
    _, obs1, *_ = env.step(state, _still(env))
    np.testing.assert_allclose(np.asarray(obs1)[..., -32:], np.asarray(obs0)[..., -32:], atol=1e-5)
    ranges, cls = np.asarray(obs0)[..., -32:-16], np.asarray(obs0)[..., -16:]
    assert np.all((ranges == 1.0) == (cls == 0)) and np.any(ranges == 1.0)
    assert np.all(ranges[cls > 0] < 1.0)


def test_readings_follow_motion_and_new_episodes():
    """Driving at a wall shortens the ahead ray step by step; an episode's end
    gives the next episode's first readings (its own initial pose)."""
    env = mjmarl.make_batch(
        "picking-4ag", 1, n_agents=1, n_items=1, max_steps=12, lidar_rays=4, lidar_range=3.0
    )
    state, _ = env.reset(jax.random.PRNGKey(1))
    state = _place(env, state, 0, {0: (-1.0, 0.0, 0.0)}, [(0, 1.5, 0)])
    act = np.zeros(env.action_shape, np.float32)
    act[..., 0] = 0.5
    ahead = []
    for _ in range(11):
        state, obs, *_ = env.step(state, act)
        ahead.append(float(np.asarray(obs)[0, 0, -2]))  # ray 2 of 4: straight ahead
    assert np.all(np.diff(ahead) < 0) and ahead[-1] < ahead[0] - 0.05
    key = np.asarray(state.key)
    state, obs, _, _, trunc, info = env.step(state, act)
    assert np.asarray(trunc).all()
    _, fresh = env.reset(key)  # the same draw as the auto-reset's
    np.testing.assert_allclose(np.asarray(obs)[..., -4:], np.asarray(fresh)[..., -4:], atol=1e-6)
    assert not np.allclose(np.asarray(info["final_obs"])[..., -4:], np.asarray(obs)[..., -4:])


# ------------------------------------------------------------------ observation modes
@pytest.mark.parametrize(
    ("preset", "own"), [("picking-4ag", 7), ("delivery-tiny-2ag", 8), ("coverage-4ag", 5)]
)
def test_observation_modes(preset, own):
    """state+sensors = the state observation with the lidar block appended;
    sensors = own state (+ delivery's station offsets), agent id and lidar."""
    keys = jax.random.PRNGKey(5)
    base = mjmarl.make_batch(preset, 2)
    both = mjmarl.make_batch(preset, 2, obs="state+sensors", **LIDAR)
    only = mjmarl.make_batch(preset, 2, obs="sensors", **LIDAR)
    n = base.n_agents
    layout = getattr(base.task, "layout", None)
    stations = 0 if layout is None else 2 * len(layout.stations)
    assert both.task.obs_dim == base.task.obs_dim + 16
    assert only.task.obs_dim == own + stations + n + 16
    act = np.zeros(base.action_shape, np.float32)
    obs = {}
    for name, env in (("base", base), ("both", both), ("only", only)):
        s, o = env.reset(keys)
        for _ in range(3):
            s, o, *_ = env.step(s, act)
        obs[name] = np.asarray(o)
    d = base.task.obs_dim
    np.testing.assert_array_equal(obs["both"][..., :d], obs["base"])
    np.testing.assert_array_equal(
        obs["only"][..., : own + stations], obs["base"][..., : own + stations]
    )
    np.testing.assert_array_equal(obs["only"][..., -16:], obs["both"][..., -16:])
    np.testing.assert_array_equal(obs["only"][..., own + stations : -16], obs["base"][..., d - n :])
    for env in (both, only):
        lo, hi = env.task.obs_low, env.task.obs_high
        assert np.all(obs["both" if env is both else "only"] >= lo)
        assert np.all(obs["both" if env is both else "only"] <= hi)


def test_lidar_off_by_default_keeps_the_presets():
    for p in ("picking-4ag", "delivery-tiny-2ag", "coverage-4ag"):
        task = mjmarl.make_task(p)
        assert task.lidar is None and task.cfg.obs == "state" and task.cfg.lidar_rays == 0


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        (dict(obs="sensors"), 'obs="sensors" needs a sensor: set lidar_rays > 0'),
        (dict(obs="state+sensors"), "needs a sensor"),
        (dict(lidar_classes=True), "lidar_classes=True needs lidar_rays > 0"),
        (dict(obs="lidar", lidar_rays=4), "obs='lidar' is not allowed; choose one of 'state'"),
        (dict(lidar_rays=-1), "lidar_rays=-1 is invalid: it must be >= 0"),
        (dict(lidar_rays=4, lidar_fov=0.0), "lidar_fov=0.0 is invalid: it must be > 0"),
        (dict(lidar_rays=4, lidar_fov=400), "lidar_fov=400.0 is invalid: it must be <= 360"),
        (dict(lidar_rays=4, lidar_range=0), "lidar_range=0.0 is invalid"),
        (dict(lidar_rays=4, lidar_height=0), "lidar_height=0.0 is invalid"),
        (dict(lidar_rays=2.5), "lidar_rays must be of type int"),
    ],
)
def test_bad_sensor_config_is_named(overrides, match):
    with pytest.raises(ValueError, match=match.replace("(", r"\(").replace("+", r"\+")):
        mjmarl.make_task("picking-4ag", **overrides)


def test_coverage_has_no_lidar_height_and_validates_its_sensors():
    with pytest.raises(ValueError, match="unknown config key 'lidar_height'"):
        mjmarl.make_task("coverage-4ag", lidar_height=0.5)
    with pytest.raises(ValueError, match='CoverageConfig.obs="sensors" needs a sensor'):
        mjmarl.make_task("coverage-4ag", obs="sensors")


# ------------------------------------------------------------------ the presets, API, recording
def test_lidar_preset_passes_the_pettingzoo_api_test_and_is_deterministic():
    from pettingzoo.test import parallel_api_test

    env = mjmarl.parallel_env("picking-4ag-lidar")
    parallel_api_test(env, num_cycles=60)
    a, b = mjmarl.parallel_env("picking-4ag-lidar"), mjmarl.parallel_env("picking-4ag-lidar")
    oa, _ = a.reset(seed=7)
    ob, _ = b.reset(seed=7)
    space = a.action_space(a.possible_agents[0])
    rng = np.random.default_rng(0)
    for _ in range(300):
        if not a.agents:
            oa, _ = a.reset()
            ob, _ = b.reset()
        act = {ag: rng.uniform(space.low, space.high).astype(np.float32) for ag in a.agents}
        oa, ra, *_ = a.step(act)
        ob, rb, *_ = b.step(act)
        for ag in oa:
            np.testing.assert_array_equal(oa[ag], ob[ag])
            assert a.observation_space(ag).contains(oa[ag])
        assert ra == rb


def test_recording_draws_the_rays_only_with_a_lidar(tmp_path):
    pytest.importorskip("rerun")
    from mjmarl.viz.rerun_rec import RerunSink
    from mjmarl.viz.rrd import read_rrd

    for preset, rays in (("picking-4ag-lidar", 16), ("picking-4ag", 0)):
        env = mjmarl.make_batch(preset, 1)
        path = tmp_path / f"{preset}.rrd"
        state, obs = env.reset(jax.random.PRNGKey(0))
        with RerunSink(env, path) as sink:
            sink.reset(state)
            for _ in range(3):
                state, o, r, _, _, info = env.step(state, _still(env))
                sink.step(state, _still(env), r, info)
        tabs = read_rrd(path)
        lidar = {k: v for k, v in tabs.items() if k.startswith("/lidar/")}
        if not rays:
            assert not lidar
            continue
        assert sorted(lidar) == [f"/lidar/robot_{i}" for i in range(4)]
        t = lidar["/lidar/robot_0"]
        assert t.column("step").to_pylist() == [0, 1, 2, 3]
        strips = np.array(t.column("LineStrips3D:strips").to_pylist()[0], np.float32)
        assert strips.shape == (16, 2, 3)
        # step 0 is the reset frame: the strips are as long as the observed ranges
        lengths = np.linalg.norm(strips[:, 1] - strips[:, 0], axis=1)
        np.testing.assert_allclose(lengths, np.asarray(obs)[0, 0, -32:-16] * 3.0, atol=1e-4)
        np.testing.assert_allclose(strips[:, 0, 2], 0.15)

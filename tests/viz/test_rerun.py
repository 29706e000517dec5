"""Rerun recordings and training metrics, read back with :func:`mjmarl.viz.rrd.read_rrd`
(over Rerun's own reader, ``rerun.chunk.RrdReader``: rerun-sdk 0.47 has no ``rr.dataframe``).
"""

from __future__ import annotations

import json
import subprocess
import sys

import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
import rerun as rr
from rerun.chunk import RrdReader

from mjmarl.scene.arena import PARK_Z
from mjmarl.tasks import Coverage, Picking, Task
from mjmarl.tasks.visual import Marker, Visual, env_slice
from mjmarl.viz import rrd
from mjmarl.viz.metrics import MetricsLogger
from mjmarl.viz.rerun_rec import (
    RerunSink,
    body_entity_paths,
    event_lines,
    geom_entity_paths,
    log_model_geometry,
)

from ..conftest import cached_batch, key, random_actions
from ..helpers import place

T = 30  # steps of the main recording
MAX_STEPS = 12  # episodes end at steps 12 and 24


# ------------------------------------------------------------------ reading

read = rrd.read_rrd  # entity path -> one pyarrow table of its rows


def rows(rec: dict, entity: str, component: str, index: str = "step"):
    """(index values, values) of the rows of ``entity`` holding ``component``, in
    ``index`` order (static rows, index None, first; log order within a step)."""
    return rrd.rows(rec.get(entity), component, index)


def scalars(rec, entity):
    steps, vals = rows(rec, entity, "Scalars:scalars")
    return steps, np.array([v[0] for v in vals])


def latest_at(steps, vals, s):
    """The value of the last row at or before ``s`` (Rerun's latest-at)."""
    k = max(i for i, t in enumerate(steps) if t is None or t <= s)
    return vals[k]


def texts(rec):
    steps, vals = rows(rec, "/events", "TextLog:text")
    return list(zip(steps, [v[0] for v in vals], strict=True))


def rgba_u32(rgba) -> int:
    r, g, b, a = (int(round(float(x) * 255)) for x in rgba)
    return (r << 24) | (g << 16) | (b << 8) | a


# ------------------------------------------------------------------ fixtures


@pytest.fixture(scope="module")
def picking():
    env = cached_batch("picking-2ag-easy", 2, max_steps=MAX_STEPS)
    env.warmup()
    return env


@pytest.fixture(scope="module")
def episode(picking, tmp_path_factory):
    """A recording of env 1 of a 2-env batch over T steps, and what the simulator said."""
    env = picking
    path = tmp_path_factory.mktemp("rec") / "episode.rrd"
    data = mujoco.MjData(env.task.model)
    rng = np.random.default_rng(3)
    log = dict(reward=[], ret=[], actions=[], xpos={}, xquat={}, done=[], disc={})
    bodies = [env.task.model.body(f"robot{i}/base").id for i in range(2)]

    def pose(state, t):
        env.physics.to_mjdata(state.phys, 1, data)
        log["xpos"][t] = data.xpos[bodies].copy()
        log["xquat"][t] = data.xquat[bodies].copy()
        vis = env.task.visual(env_slice(state.task, 1), env.qpos(state)[1])
        log["disc"][t] = next(m.pos for m in vis.markers if m.name == "robot0/level")

    state, _ = env.reset(key(5))
    with RerunSink(env, path, env_index=1, meta={"preset": "picking-2ag-easy"}) as sink:
        sink.reset(state)
        pose(state, 0)
        for t in range(1, T + 1):
            a = random_actions(env, rng)
            state, _, reward, _, _, info = env.step(state, a)
            sink.step(state, a, reward, info)
            done = bool(info["done"][1])
            pose(info["final_state"] if done else state, t)
            log["reward"].append(np.asarray(reward)[1])
            log["ret"].append(np.asarray(info["episode_return"])[1])
            log["actions"].append(a[1])
            log["done"].append(done)
    return path, read(path), log


# ------------------------------------------------------------------ episodes


def test_recording_has_the_scene_agents_events_and_meta(episode):
    path, rec, _ = episode
    for entity in (
        "/world/world/floor",
        "/world/wall0_wall/box",
        "/world/robot0_base",
        "/world/robot0_base/body_vis",
        "/world/item0_item/ball",
        "/markers/robot0/level",
        "/agents/robot_0/reward",
        "/agents/robot_1/return",
        "/agents/robot_1/action/2",
        "/agents/robot_0/reward_terms/collect",
        "/events",
        "/meta",
    ):
        assert entity in rec, entity
    assert not any(e.startswith("/world/world/") and e != "/world/world/floor" for e in rec)
    steps, _ = rows(rec, "/world/robot0_base/body_vis", "Cylinders3D:radii")
    assert steps == [0]  # logged once, when the episode started
    (doc,) = rows(rec, "/meta", "TextDocument:text")[1]
    assert mujoco.__version__ in doc[0] and '"max_steps": 12' in doc[0]
    assert "picking-2ag-easy" in doc[0] and rr.__version__ in doc[0]
    # walls are welded to the world: their pose is static
    wsteps, _ = rows(rec, "/world/wall0_wall", "Transform3D:translation")
    assert wsteps == [None]
    assert RrdReader(path).blueprints(), "the default blueprint travels with the file"
    assert sorted(p.name for p in path.parent.iterdir()) == ["episode.rrd"]  # no temp left


def test_one_row_per_step_with_the_env_rewards_returns_and_actions(episode):
    _, rec, log = episode
    for a in range(2):
        steps, rew = scalars(rec, f"/agents/robot_{a}/reward")
        assert steps == list(range(1, T + 1))
        np.testing.assert_array_equal(rew.astype(np.float32), [r[a] for r in log["reward"]])
        _, ret = scalars(rec, f"/agents/robot_{a}/return")
        np.testing.assert_array_equal(ret.astype(np.float32), [r[a] for r in log["ret"]])
        for k in range(3):
            _, act = scalars(rec, f"/agents/robot_{a}/action/{k}")
            np.testing.assert_array_equal(act.astype(np.float32), [x[a, k] for x in log["actions"]])
    sim = rows(rec, "/agents/robot_0/reward", "sim_time")[1]
    assert np.allclose(np.array(sim) / 1e9, 0.05 * np.arange(1, T + 1), atol=1e-9)


def test_logged_poses_are_the_simulator_poses(episode):
    _, rec, log = episode
    for i in range(2):
        steps, trans = rows(rec, f"/world/robot{i}_base", "Transform3D:translation")
        qsteps, quats = rows(rec, f"/world/robot{i}_base", "Transform3D:quaternion")
        assert steps[0] == 0 and steps == sorted(set(steps))
        for t in range(T + 1):
            np.testing.assert_allclose(
                latest_at(steps, trans, t)[0], log["xpos"][t][i], atol=1e-6, err_msg=f"t={t}"
            )
            w, x, y, z = log["xquat"][t][i]
            np.testing.assert_allclose(latest_at(qsteps, quats, t)[0], [x, y, z, w], atol=1e-6)
    # the level disc above robot 0 follows it (a marker of the task's Visual)
    steps, centers = rows(rec, "/markers/robot0/level", "Cylinders3D:centers")
    for t in range(T + 1):
        np.testing.assert_allclose(latest_at(steps, centers, t)[0], log["disc"][t], atol=1e-6)


def test_episode_ends_are_logged(episode):
    _, rec, log = episode
    ends = [(s, t) for s, t in texts(rec) if "ended" in t]
    assert [s for s, _ in ends] == [t + 1 for t, d in enumerate(log["done"]) if d] == [12, 24]
    assert all("after 12 steps (max_steps reached)" in t for _, t in ends)
    assert (0, "episode 0 started") in texts(rec) and (12, "episode 1 started") in texts(rec)


def test_forced_pick_is_logged_as_an_event(picking, tmp_path):
    env = picking
    state, _ = env.reset(key(1))
    ix, iy = np.asarray(state.task.item_xy)[1, 0]
    state = place(env, state, robots=[(ix + 0.3, iy, np.pi), (-1.2, -1.2, 0.0)], env_i=1)
    path = tmp_path / "pick.rrd"
    with RerunSink(env, path, env_index=1) as sink:
        sink.reset(state)
        a = np.zeros(env.action_shape, np.float32)
        a[1, 0, 2] = 1.0  # robot 0 of env 1 picks
        state, _, reward, _, _, info = env.step(state, a)
        assert np.asarray(info["events"]["collectors"])[1, 0, 0]
        sink.step(state, a, reward, info)
    rec = read(path)
    lines = texts(rec)
    assert (1, "robot_0 picked item 0") in lines and (1, "item 0 collected") in lines
    _, rew = scalars(rec, "/agents/robot_0/reward")
    assert rew[0] == pytest.approx(float(np.asarray(reward)[1, 0])) and rew[0] > 0
    # the collected item's body is parked below the floor, its level disc cleared
    steps, trans = rows(rec, "/world/item0_item", "Transform3D:translation")
    assert latest_at(steps, trans, 1)[0][2] == pytest.approx(PARK_Z)
    csteps, _ = rows(rec, "/markers/item0/level", "Clear:is_recursive")
    assert csteps == [1]


def test_colours_and_markers_are_logged_when_they_change(picking, tmp_path, monkeypatch):
    env = picking
    model = env.task.model
    body_vis = model.geom("robot0/body_vis").id
    ball = model.geom("item0/ball").id
    frames = []

    def visual(task_state, qpos):
        k = len(frames)
        frames.append(k)
        rgba = model.geom_rgba.copy()
        if k >= 2:
            rgba[body_vis] = [1.0, 0.0, 0.0, 1.0]
        if k == 4:
            rgba[ball, 3] = 0.0
        markers = []
        if k <= 2:
            markers.append(Marker("probe", "sphere", np.zeros(3), np.full(3, 0.1), np.ones(4)))
        elif k == 3:
            markers.append(Marker("probe", "sphere", np.zeros(3), np.full(3, 0.1), np.zeros(4)))
        else:
            markers.append(Marker("probe", "box", np.ones(3), np.full(3, 0.2), np.ones(4)))
        return Visual(rgba, tuple(markers))

    monkeypatch.setattr(env.task, "visual", visual, raising=False)
    state, _ = env.reset(key(2))
    path = tmp_path / "colours.rrd"
    with RerunSink(env, path, env_index=0) as sink:
        sink.reset(state)
        for _ in range(6):
            a = np.zeros(env.action_shape, np.float32)
            state, _, reward, _, _, info = env.step(state, a)
            sink.step(state, a, reward, info)
    rec = read(path)
    steps, colours = rows(rec, "/world/robot0_base/body_vis", "Cylinders3D:colors")
    assert steps == [0, 2]
    assert colours[0] == [rgba_u32(model.geom_rgba[body_vis])] and colours[1] == [0xFF0000FF]
    assert rows(rec, "/world/item0_item/ball", "Clear:is_recursive")[0] == [4]
    assert rows(rec, "/world/item0_item/ball", "Ellipsoids3D:half_sizes")[0] == [0, 5]
    assert rows(rec, "/markers/probe", "Ellipsoids3D:half_sizes")[0] == [0]
    assert rows(rec, "/markers/probe", "Clear:is_recursive")[0] == [3]
    bsteps, boxes = rows(rec, "/markers/probe", "Boxes3D:half_sizes")
    assert bsteps == [4] and np.allclose(boxes[0], [[0.2, 0.2, 0.2]])


def test_the_task_visual_colours_the_geoms(tmp_path):
    env = cached_batch("delivery-tiny-2ag", 1)
    state, _ = env.reset(key(0))
    model = env.task.model
    vis = env.task.visual(env_slice(state.task, 0), env.qpos(state)[0])
    path = tmp_path / "shelves.rrd"
    with RerunSink(env, path) as sink:
        sink.reset(state)
    rec = read(path)
    paths = geom_entity_paths(model)
    recoloured = 0
    for g in range(model.ngeom):
        if vis.geom_rgba[g, 3] <= 0:
            assert paths[g] not in rec
            continue
        comp = {
            int(mujoco.mjtGeom.mjGEOM_BOX): "Boxes3D:colors",
            int(mujoco.mjtGeom.mjGEOM_PLANE): "Boxes3D:colors",
            int(mujoco.mjtGeom.mjGEOM_SPHERE): "Ellipsoids3D:colors",
            int(mujoco.mjtGeom.mjGEOM_CYLINDER): "Cylinders3D:colors",
        }[int(model.geom_type[g])]
        steps, colours = rows(rec, "/" + paths[g], comp)
        want, mat = vis.geom_rgba[g], model.geom_matid[g]
        if mat >= 0 and np.array_equal(want, [0.5, 0.5, 0.5, 1.0]):
            want = model.mat_rgba[mat]  # MuJoCo's rule for a default-coloured geom
        assert steps == [0] and colours[0] == [rgba_u32(want)], model.geom(g).name
        recoloured += not np.array_equal(vis.geom_rgba[g], model.geom_rgba[g])
    assert recoloured >= 1  # the requested shelf's crate is red


def test_drones_and_video_frames(tmp_path):
    env = cached_batch("coverage-4ag", 1)
    state, _ = env.reset(key(0))
    data = mujoco.MjData(env.task.model)
    rng = np.random.default_rng(0)
    path = tmp_path / "drones.rrd"
    xs = []
    drone = env.task.model.body("drone2/base").id
    frame = np.zeros((16, 24, 3), np.uint8)
    with RerunSink(env, path, log_video=True) as sink:
        sink.reset(state, frame=frame)
        for _ in range(8):
            a = random_actions(env, rng)
            state, _, reward, _, _, info = env.step(state, a)
            sink.step(state, a, reward, info, frame=frame + 40)
            xs.append(env.physics.to_mjdata(state.phys, 0, data).xpos[drone].copy())
        with pytest.raises(ValueError, match="uint8"):
            sink.step(state, a, reward, info, frame=np.zeros((4, 4, 3), np.float32))
    rec = read(path)
    assert "/agents/drone_3/reward" in rec and "/world/target0_marker" in rec
    steps, trans = rows(rec, "/world/drone2_base", "Transform3D:translation")
    for t in range(1, 9):
        np.testing.assert_allclose(latest_at(steps, trans, t)[0], xs[t - 1], atol=1e-6)
    isteps, media = rows(rec, "/camera", "EncodedImage:media_type")
    assert isteps[:9] == list(range(9)) and media[0] == ["image/jpeg"]


def test_discrete_actions_unbatched_inputs_and_a_manual_reset(tmp_path):
    env = cached_batch("picking-2ag-easy", 1, action_mode="discrete")
    state, _ = env.reset(key(4))
    path = tmp_path / "discrete.rrd"
    acts = [np.array([[1, 3]], np.int32), np.array([[5, 0]], np.int32), np.array([[2, 2]])]
    with RerunSink(env, path, blueprint=False) as sink:
        sink.reset(state)
        for a in acts:
            state, _, reward, _, _, info = env.step(state, a)
            sink.step(state, a[0], np.asarray(reward)[0], info)  # env 0's alone
        with pytest.raises(ValueError, match="reward must have shape"):
            sink.step(state, a, np.zeros(3), info)
        sink.reset(env.reset(key(5))[0])
    rec = read(path)
    steps, got = scalars(rec, "/agents/robot_1/action/discrete")
    assert steps == [1, 2, 3] and got.tolist() == [3, 0, 2]
    assert (3, "episode 0 abandoned after 3 steps (reset)") in texts(rec)
    assert (4, "episode 1 started") in texts(rec)
    assert not RrdReader(path).blueprints()


def test_event_text_of_unknown_events_is_generic():
    names = ["robot_0", "robot_1"]
    ev = {"bumped": np.array([False, True, True]), "hits": np.array([[0, 2], [1, 0]])}
    assert event_lines({}, ev, names) == [
        "bumped: entity indices [1, 2]",
        "hits: entity indices [(0, 1), (1, 0)] (counts [2, 1])",
    ]
    assert event_lines(Coverage.event_text, {"died": np.array([False, True])}, names) == [
        "robot_1 died"
    ]
    assert event_lines(Picking.event_text, {"collected": np.zeros(3, bool)}, names) == []
    # a scalar event with text of its own, and the text of a task that declares none
    assert event_lines({"met": ((), "all met")}, {"met": np.array(True)}, names) == ["all met"]
    assert event_lines(Task.event_text, {"met": np.array(True)}, names) == ["met"]


# ------------------------------------------------------------------ geometry

SCENE = """
<mujoco>
  <asset>
    <material name="red" rgba="1 0 0 1"/>
    <mesh name="tet" vertex="0 0 0  1 0 0  0 1 0  0 0 1"/>
    <hfield name="hf" nrow="3" ncol="4" size="1 0.5 0.2 0.1"
            elevation="0 1 2 3  1 2 3 4  2 3 4 5"/>
  </asset>
  <worldbody>
    <geom name="floor" type="plane" size="2 2 0.1" material="red"/>
    <geom name="terrain" type="hfield" hfield="hf" pos="3 0 0"/>
    <body name="arm/link" pos="0 0 1">
      <joint type="hinge"/>
      <geom name="arm/box" type="box" size="0.1 0.2 0.3" rgba="0 1 0 1"/>
      <geom name="arm/ball" type="sphere" size="0.1" pos="0.5 0 0"/>
      <geom name="arm/ell" type="ellipsoid" size="0.1 0.2 0.3"/>
      <geom name="arm/cap" type="capsule" size="0.05 0.2" pos="0 1 0" euler="90 0 0"/>
      <geom name="arm/cyl" type="cylinder" size="0.05 0.2"/>
      <geom name="arm/mesh" type="mesh" mesh="tet" material="red" rgba="0 0 1 1"/>
      <geom name="arm/ghost" type="sphere" size="0.1" rgba="1 1 1 0"/>
    </body>
    <body name="post" pos="1 1 0"><geom type="box" size="0.1 0.1 0.1"/></body>
  </worldbody>
</mujoco>
"""


def _quat_rotate(q_xyzw, v):
    x, y, z, w = q_xyzw
    m = np.empty(9)
    mujoco.mju_quat2Mat(m, np.array([w, x, y, z], np.float64))
    return m.reshape(3, 3) @ np.asarray(v, np.float64)


def test_model_geometry_of_every_geom_type(tmp_path):
    model = mujoco.MjModel.from_xml_string(SCENE)
    path = tmp_path / "scene.rrd"
    rec = rr.RecordingStream("mjmarl-test")
    rec.save(str(path))
    paths = log_model_geometry(rec, model)
    rec.flush()
    rec.disconnect()
    got = read(path)
    assert body_entity_paths(model)[1:] == ["world/arm_link", "world/post"]
    gp = dict(zip((model.geom(g).name for g in range(model.ngeom)), paths, strict=True))
    assert gp["arm/box"] == "world/arm_link/box" and gp["arm/ghost"] is None
    assert geom_entity_paths(model)[model.geom("arm/ghost").id] == "world/arm_link/ghost"
    assert "/world/arm_link/ghost" not in got
    expect = {
        "floor": "Boxes3D:half_sizes",
        "terrain": "Mesh3D:vertex_positions",
        "box": "Boxes3D:half_sizes",
        "ball": "Ellipsoids3D:half_sizes",
        "ell": "Ellipsoids3D:half_sizes",
        "cap": "Capsules3D:lengths",
        "cyl": "Cylinders3D:lengths",
        "mesh": "Mesh3D:vertex_positions",
    }
    for name, comp in expect.items():
        body = "world" if name in ("floor", "terrain") else "arm_link"
        steps, _ = rows(got, f"/world/{body}/{name}", comp)
        assert steps == [None], (name, comp)  # static
    # colours: the material's for a default-rgba geom, the geom's own otherwise
    assert rows(got, "/world/world/floor", "Boxes3D:colors")[1] == [[0xFF0000FF]]
    assert rows(got, "/world/arm_link/box", "Boxes3D:colors")[1] == [[0x00FF00FF]]
    assert rows(got, "/world/arm_link/mesh", "Mesh3D:albedo_factor")[1] == [[0x0000FFFF]]
    # the mesh, in its body's frame, is the tetrahedron as written
    v = np.array(rows(got, "/world/arm_link/mesh", "Mesh3D:vertex_positions")[1][0])
    want = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    assert np.allclose(np.sort(v.round(5), axis=0), np.sort(want, axis=0), atol=1e-5)
    hv = rows(got, "/world/world/terrain", "Mesh3D:vertex_positions")[1][0]
    ht = rows(got, "/world/world/terrain", "Mesh3D:triangle_indices")[1][0]
    assert len(hv) == 12 and len(ht) == 12
    assert np.allclose(np.min(hv, 0), [2, -0.5, 0]) and np.allclose(np.max(hv, 0), [4, 0.5, 0.2])
    # capsule: its two end points are MuJoCo's
    g = model.geom("arm/cap").id
    (start,) = rows(got, "/world/arm_link/cap", "Capsules3D:translations")[1][0]
    (q,) = rows(got, "/world/arm_link/cap", "Capsules3D:quaternions")[1][0]
    (length,) = rows(got, "/world/arm_link/cap", "Capsules3D:lengths")[1][0]
    end = np.asarray(start) + _quat_rotate(q, [0, 0, length])
    mat = np.empty(9)
    mujoco.mju_quat2Mat(mat, model.geom_quat[g])
    axis = mat.reshape(3, 3)[:, 2] * model.geom_size[g][1]
    assert np.allclose(start, model.geom_pos[g] - axis, atol=1e-6)
    assert np.allclose(end, model.geom_pos[g] + axis, atol=1e-6)
    # bodies welded to the world get a static pose; moving ones none without data
    assert rows(got, "/world/post", "Transform3D:translation")[1] == [[[1.0, 1.0, 0.0]]]
    assert not rows(got, "/world/arm_link", "Transform3D:translation")[0]


# ------------------------------------------------------------------ files


def test_unwritable_paths_fail_at_once_and_leave_nothing(picking, tmp_path):
    env = picking
    (tmp_path / "file").write_text("x")
    (tmp_path / "dir.jsonl").mkdir()
    for p in (tmp_path / "missing" / "x.rrd", tmp_path / "file" / "x.rrd", tmp_path):
        with pytest.raises(OSError, match="cannot write"):
            RerunSink(env, p)
    for args in (
        (tmp_path / "missing" / "m",),
        (tmp_path / "file" / "m",),
        (tmp_path / "ok", tmp_path),  # the recording's path is a directory
        (tmp_path / "dir.jsonl",),  # the JSON-lines path is a directory
    ):
        with pytest.raises(OSError, match="cannot write"):
            MetricsLogger(*args)
    assert sorted(q.name for q in tmp_path.iterdir()) == ["dir.jsonl", "file"]
    with pytest.raises(OSError, match=str(tmp_path / "missing")):
        RerunSink(env, tmp_path / "missing" / "x.rrd")


def test_a_crash_leaves_the_previous_file_intact(picking, tmp_path):
    env = picking
    state, _ = env.reset(key(0))
    path = tmp_path / "ep.rrd"
    path.write_bytes(b"old")
    with pytest.raises(RuntimeError, match="boom"):
        with RerunSink(env, path) as sink:
            sink.reset(state)
            raise RuntimeError("boom")
    sink = RerunSink(env, path)
    with pytest.raises(RuntimeError, match="reset"):
        sink.step(state, np.zeros(env.action_shape, np.float32), np.zeros((2, 2)), {})
    sink.close(ok=False)
    assert path.read_bytes() == b"old"
    assert sorted(q.name for q in tmp_path.iterdir()) == ["ep.rrd"]
    with RerunSink(env, path) as sink:
        sink.reset(state)
    assert "/world/robot0_base" in read(path)
    with pytest.raises(RuntimeError, match="closed"):
        sink.reset(state)


# ------------------------------------------------------------------ metrics


def test_metrics_jsonl_and_rrd_hold_what_was_logged(tmp_path):
    logged = [
        (0, {"return": 0.5, "loss/policy": np.float32(1.25), "env_steps_per_s": 1000}),
        (10, {"return": jnp.asarray(0.75), "loss/policy": np.float64(-2.0)}),
        (20, {"return": 1.0, "entropy": np.array(0.125)}),
    ]
    with MetricsLogger(tmp_path / "run") as m:
        for step, vals in logged:
            m.log(step, vals)
        with pytest.raises(ValueError, match="'entropy'.*finite"):
            m.log(30, {"return": 1.0, "entropy": float("nan")})
        with pytest.raises(ValueError, match="'loss'"):
            m.log(30, {"loss": np.inf})
        with pytest.raises(ValueError, match="'name'"):
            m.log(30, {"name": "text"})
        with pytest.raises(ValueError, match="scalar"):
            m.log(30, {"v": np.ones(2)})
        with pytest.raises(ValueError, match="step"):
            m.log(-1, {"v": 1.0})
        with pytest.raises(ValueError, match="both map to entity metrics/loss/policy"):
            m.log(30, {"loss/policy ": 1.0, "loss/policy_": 2.0})
    lines = [json.loads(s) for s in (tmp_path / "run.jsonl").read_text().splitlines()]
    assert len(lines) == 3  # the rejected calls wrote nothing
    times = [line.pop("time") for line in lines]
    assert times == sorted(times) and times[0] >= 0
    assert lines == [{"step": s, **{k: float(v) for k, v in vals.items()}} for s, vals in logged]
    assert isinstance(lines[0]["env_steps_per_s"], int)
    rec = read(tmp_path / "run.rrd")
    for name in ("return", "loss/policy", "entropy", "env_steps_per_s"):
        want = [(s, float(v[name])) for s, v in logged if name in v]
        steps, vals = scalars(rec, f"/metrics/{name}")
        assert list(zip(steps, vals, strict=True)) == want
    wall = rows(rec, "/metrics/return", "wall_time")[1]
    assert np.allclose(np.array(wall) / 1e9, times, atol=1e-6)


def test_metrics_crash_keeps_lines_and_the_old_recording(tmp_path):
    old = tmp_path / "m.rrd"
    old.write_bytes(b"old")
    with pytest.raises(KeyError):
        with MetricsLogger(tmp_path / "m.jsonl") as m:
            m.log(1, {"x": 1.0})
            raise KeyError("crash")
    assert old.read_bytes() == b"old"
    assert json.loads((tmp_path / "m.jsonl").read_text())["x"] == 1.0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.jsonl", "m.rrd"]
    with MetricsLogger(tmp_path / "plain.jsonl", rerun=False) as m:
        m.log(0, {"x": 2})
    assert not (tmp_path / "plain.rrd").exists()


def test_rerun_is_optional_and_its_absence_is_explained(tmp_path):
    code = f"""
import sys
sys.modules["rerun"] = None
import mjmarl, mjmarl.viz.rerun_rec, mjmarl.viz.metrics
with mjmarl.viz.metrics.MetricsLogger({str(tmp_path / "a.jsonl")!r}, rerun=False) as m:
    m.log(0, {{"x": 1.0}})
try:
    mjmarl.viz.metrics.MetricsLogger({str(tmp_path / "b")!r})
except ImportError as e:
    assert "pip install rerun-sdk" in str(e), e
else:
    raise SystemExit("no ImportError")
"""
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)
    assert (tmp_path / "a.jsonl").exists() and not (tmp_path / "b.rrd").exists()

"""Rendering, task-state visuals and MP4 recording (headless, EGL)."""

from __future__ import annotations

import math
import os

import imageio.v3 as iio
import numpy as np
import pytest

import mjmarl
from mjmarl.tasks.visual import env_slice, level_rgba
from mjmarl.viz.record import record
from mjmarl.viz.render import FrameRenderer
from mjmarl.viz.video import VideoWriter

from ..conftest import cached_batch, key

FORWARD = np.array([1.0, 0.0, -1.0], np.float32)


def forward_policy(env):
    return lambda state, obs: np.broadcast_to(FORWARD, env.action_shape).copy()


def overview_pixel(env, xy, height, width):
    """(row, col) where world point ``xy`` on the floor appears in the overview camera."""
    model = env.task.model
    cam = model.camera("overview")
    f = (height / 2) / math.tan(math.radians(model.cam_fovy[cam.id]) / 2) / cam.pos[2]
    return int(round(height / 2 - xy[1] * f)), int(round(width / 2 + xy[0] * f))


def test_frames_have_configured_shape_and_change_with_the_scene():
    env = cached_batch("picking-2ag-easy", 2)
    state, _ = env.reset(key(0))
    with FrameRenderer(env, width=96, height=64) as r:
        f0 = r.render(state, 0)
        f_other = r.render(state, 1)
        for _ in range(10):
            state, *_ = env.step(state, np.broadcast_to(FORWARD, env.action_shape))
        f1 = r.render(state, 0)
    assert f0.shape == (64, 96, 3) and f0.dtype == np.uint8
    assert f0.std() > 0
    assert np.abs(f1.astype(int) - f0.astype(int)).sum() > 0  # robots moved
    assert np.abs(f_other.astype(int) - f0.astype(int)).sum() > 0  # another env, other spawns


def test_tracking_camera_follows_the_agent():
    env = cached_batch("picking-2ag-easy", 1)
    state, _ = env.reset(key(3))
    with FrameRenderer(env, 64, 64, camera="track", track_agent=1) as r:
        f0 = r.render(state)
        for _ in range(15):
            state, *_ = env.step(state, np.broadcast_to(FORWARD, env.action_shape))
        f1 = r.render(state)
    # the tracked robot stays in the centre of the view while the floor moves behind it
    c0, c1 = f0[24:40, 24:40].astype(int), f1[24:40, 24:40].astype(int)
    assert np.abs(c0 - c1).mean() < np.abs(f0.astype(int) - f1.astype(int)).mean() + 1
    assert np.abs(f0.astype(int) - f1.astype(int)).sum() > 0


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(camera="side"), "camera"),
        (dict(width=7), "width"),
        (dict(height=10_000), "height"),
        (dict(camera="track", track_agent=5), "track_agent"),
    ],
)
def test_renderer_rejects_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        FrameRenderer(cached_batch("picking-2ag-easy", 1), **kwargs)


def test_picking_visual_shows_levels():
    env = cached_batch("picking-4ag", 1)
    state, _ = env.reset(key(1))
    ts = env_slice(state.task, 0)
    vis = env.task.visual(ts, env.qpos(state)[0])
    np.testing.assert_allclose(vis.geom_rgba[env.task.item_geom], level_rgba(ts.item_level))
    rings = {m.name: m for m in vis.markers if m.name.endswith("/level")}
    # ring radius grows with the item level; collected items' rings are hidden
    for j, lv in enumerate(ts.item_level):
        assert rings[f"item{j}/level"].size[0] == pytest.approx(0.12 + 0.04 * lv)
    hidden = ts._replace(present=np.zeros_like(ts.present))
    assert all(
        m.rgba[3] == 0
        for m in env.task.visual(hidden, env.qpos(state)[0]).markers
        if m.name.startswith("item")
    )


def test_delivery_visual_marks_requested_and_carried_shelves():
    env = cached_batch("delivery-tiny-2ag", 1)
    state, _ = env.reset(key(0))
    ts = env_slice(state.task, 0)
    task = env.task
    vis = task.visual(ts, env.qpos(state)[0])
    crates = vis.geom_rgba[task.crate_geom]
    req = np.asarray(ts.requested)
    assert req.any() and (~req).any()
    assert np.any(crates[req] != crates[~req][0], axis=1).all()  # requested crates stand out
    carried = ts._replace(shelf_slot=ts.shelf_slot.copy())
    carried.shelf_slot[0] = -1
    boards = task.visual(carried, env.qpos(state)[0]).geom_rgba[task.board_geom]
    assert not np.allclose(boards[0], boards[1])


def test_coverage_visual_marks_dead_drones():
    env = cached_batch("coverage-4ag", 1)
    state, _ = env.reset(key(0))
    ts = env_slice(state.task, 0)
    dead = ts._replace(alive=np.array([True, False, True, True]))
    alpha = {m.name: m.rgba[3] for m in env.task.visual(dead, env.qpos(state)[0]).markers}
    assert alpha["drone1/dead"] > 0 and alpha["drone0/dead"] == 0


def test_record_mp4_frames_and_motion(tmp_path):
    env = mjmarl.make_batch("picking-2ag-easy", 1, threads=1, max_steps=12)
    state, _ = env.reset(key(5))
    xy0 = np.asarray(env.task.robots.pose(env.qpos(state)[0])[0])[0]
    out = tmp_path / "ep.mp4"
    res = record(env, forward_policy(env), 2, video=out, seed=5, width=128, height=128)
    frames = iio.imread(out)
    assert res.steps == 24 and frames.shape == (24, 128, 128, 3)  # steps x episodes
    assert frames.std() > 0
    assert np.abs(frames[1:].astype(int) - frames[:-1].astype(int)).sum() > 0
    # robot 0 drove away from its spawn: the pixels at its start position change
    # between the first and the last frame of the first episode
    for _ in range(12):
        state, *_, info = env.step(state, forward_policy(env)(state, None))
    xy1 = np.asarray(env.task.robots.pose(env.qpos(info["final_state"])[0])[0])[0]
    assert np.linalg.norm(xy1 - xy0) > 0.3
    r0, c0 = overview_pixel(env, xy0, 128, 128)
    r1, c1 = overview_pixel(env, xy1, 128, 128)
    first, last = frames[0].astype(int), frames[11].astype(int)
    assert (
        np.abs(
            first[r0 - 2 : r0 + 3, c0 - 2 : c0 + 3] - last[r0 - 2 : r0 + 3, c0 - 2 : c0 + 3]
        ).max()
        > 40
    )
    assert (
        np.abs(
            first[r1 - 2 : r1 + 3, c1 - 2 : c1 + 3] - last[r1 - 2 : r1 + 3, c1 - 2 : c1 + 3]
        ).max()
        > 40
    )


def test_record_unwritable_path_fails_clearly_and_writes_nothing(tmp_path):
    missing = tmp_path / "no" / "such" / "dir" / "x.mp4"
    with pytest.raises(FileNotFoundError, match="does not exist"):
        record("picking-2ag-easy", video=missing, max_steps=3, progress=False)
    with pytest.raises(IsADirectoryError):
        VideoWriter(tmp_path)
    assert list(tmp_path.iterdir()) == []


def test_interrupted_recording_keeps_the_previous_file(tmp_path):
    out = tmp_path / "keep.mp4"
    out.write_bytes(b"previous video")
    env = mjmarl.make_batch("picking-2ag-easy", 1, threads=1, max_steps=20)
    calls = []

    def failing(state, obs):
        calls.append(1)
        if len(calls) == 8:
            raise KeyboardInterrupt  # e.g. the user pressed Ctrl-C mid-recording
        return forward_policy(env)(state, obs)

    with pytest.raises(KeyboardInterrupt):
        record(env, failing, 1, video=out, width=64, height=64, progress=False)
    assert out.read_bytes() == b"previous video"
    assert sorted(os.listdir(tmp_path)) == ["keep.mp4"]  # no temporary file left


def test_cli_record_writes_video(tmp_path, capsys):
    from mjmarl.tools.cli import main

    out = tmp_path / "cli.mp4"
    rc = main(
        [
            "record",
            "coverage-4ag",
            "--video",
            str(out),
            "--width",
            "64",
            "--height",
            "64",
            "--quiet",
            "--set",
            "max_steps=5",
        ]
    )
    assert rc == 0 and iio.imread(out).shape == (5, 64, 64, 3)
    assert "5 steps" in capsys.readouterr().out
    assert main(["record", "coverage-4ag", "--set", "max_steps=5"]) == 2  # no output chosen


def test_cli_record_rerun_and_view_errors(tmp_path):
    from mjmarl.tools.cli import main

    rrd = tmp_path / "ep.rrd"
    rc = main(
        ["record", "picking-2ag-easy", "--rerun", str(rrd), "--quiet", "--set", "max_steps=4"]
    )
    assert rc == 0 and rrd.stat().st_size > 0
    assert main(["view", str(tmp_path / "missing.rrd")]) == 2

"""Rendering, task-state visuals and MP4 recording (headless, EGL)."""

from __future__ import annotations

import math
import os

import imageio.v3 as iio
import numpy as np
import pytest

import mjmarl
from mjmarl.engine import seed_key
from mjmarl.tasks.visual import env_slice, level_rgba
from mjmarl.viz import record as record_mod
from mjmarl.viz.overlay import boxes_mask, draw_text, text_mask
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
    # the reset frame, then one per step of each episode
    assert res.steps == 24 and res.frames == 25 and frames.shape == (25, 128, 128, 3)
    assert frames.std() > 0
    assert np.abs(frames[1:].astype(int) - frames[:-1].astype(int)).sum() > 0
    # robot 0 drove away from its spawn: the pixels at its start position change
    # between the reset frame and the last frame of the first episode (frame 12)
    for _ in range(12):
        state, *_, info = env.step(state, forward_policy(env)(state, None))
    xy1 = np.asarray(env.task.robots.pose(env.qpos(info["final_state"])[0])[0])[0]
    assert np.linalg.norm(xy1 - xy0) > 0.3
    r0, c0 = overview_pixel(env, xy0, 128, 128)
    r1, c1 = overview_pixel(env, xy1, 128, 128)
    first, last = frames[0].astype(int), frames[12].astype(int)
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
    assert rc == 0 and iio.imread(out).shape == (6, 64, 64, 3)  # the reset + 5 steps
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


# ------------------------------------------------------------------ the reset frame, the bar


PICK_ALL = dict(max_steps=30, pick_radius=10.0)  # every item within reach of a pick


def pick_policy(env):
    a = np.zeros(env.action_shape, np.float32)
    a[..., 2] = 1.0  # stand still and pick
    return lambda state, obs: a


def test_video_begins_with_the_reset_frame_and_the_bar_ends_at_the_episode_end(
    tmp_path, monkeypatch
):
    """Both items are collected at step 1 (the episode terminates there): the reset
    frame shows them, frame 1 does not, and the progress bar ends at 1/1 step."""
    import io

    from tqdm import tqdm

    bars = []

    def progress(total, enabled):
        bars.append(tqdm(total=total, file=io.StringIO(), unit="step"))
        return bars[-1]

    monkeypatch.setattr(record_mod, "_progress", progress)
    env = mjmarl.make_batch("picking-2ag-easy", 1, threads=1, **PICK_ALL)
    out = tmp_path / "pick.mp4"
    res = record(env, pick_policy(env), 1, video=out, seed=0, width=128, height=128)
    frames = iio.imread(out).astype(int)
    assert res.steps == 1 and res.frames == 2 and frames.shape == (2, 128, 128, 3)
    (bar,) = bars
    assert bar.n == bar.total == 1
    assert "1/1 " in bar.fp.getvalue().split("\r")[-1]  # what the user saw last
    state, _ = env.reset(seed_key(0))
    for xy in np.asarray(state.task.item_xy)[0]:
        r, c = overview_pixel(env, xy, 128, 128)
        patch = (slice(r - 1, r + 2), slice(c - 1, c + 2))
        assert np.abs(frames[0][patch] - frames[1][patch]).max() > 40  # there, then gone
    with FrameRenderer(env, 128, 128) as r:
        reset = r.render(state).astype(int)
    assert np.abs(frames[0] - reset).mean() < np.abs(frames[1] - reset).mean()


def test_the_bar_of_several_episodes_loses_the_steps_not_run(tmp_path, monkeypatch):
    import io

    from tqdm import tqdm

    bars = []

    def progress(total, enabled):
        bars.append(tqdm(total=total, file=io.StringIO()))
        return bars[-1]

    monkeypatch.setattr(record_mod, "_progress", progress)
    env = mjmarl.make_batch("picking-2ag-easy", 1, threads=1, **PICK_ALL)
    res = record(env, pick_policy(env), 3, rerun=tmp_path / "x.rrd")
    # three episodes of one or two steps (a robot picks its nearest item), nothing rendered
    assert 3 <= res.steps <= 6 and res.frames == 0
    assert bars[0].n == bars[0].total == res.steps


# ------------------------------------------------------------------ overlay


def test_glyphs_of_the_digits_differ_and_text_is_drawn_in_its_box():
    masks = [text_mask(str(d)).tobytes() for d in range(10)]
    assert len(set(masks)) == 10
    assert text_mask("ab").shape == (7, 11) and text_mask("ab", 2).shape == (14, 22)
    frame = np.full((20, 30, 3), 100, np.uint8)
    box = draw_text(frame, "7", 2, 3, (255, 0, 0))
    assert box == (2, 11, 3, 10)  # 7 x 5 glyph plus a margin of one pixel
    inside = boxes_mask(frame.shape, [box])
    assert np.all(frame[~inside] == 100)
    assert {tuple(p) for p in frame[inside]} == {(0, 0, 0), (255, 0, 0)}
    assert draw_text(frame, "x", 40, 40) is None  # outside the frame: nothing drawn


def test_overlay_changes_only_its_boxes_and_labels_sit_above_the_agents():
    env = cached_batch("picking-2ag-easy", 1)
    state, _ = env.reset(key(4))
    later = state
    for _ in range(7):
        later, *_ = env.step(later, np.broadcast_to(FORWARD, env.action_shape))
    H = W = 192
    with FrameRenderer(env, W, H) as plain, FrameRenderer(env, W, H, overlay=True) as over:
        f0, f7 = plain.render(state), plain.render(later)
        g7 = over.render(later)
        boxes7 = over.draw_overlay(f7.copy(), "step 7")  # what render drew on g7
        g0 = over.render(state)
        boxes = over.draw_overlay(f0.copy(), "step 0")
        pixels = over.agent_pixels()
    for g, f, b in ((g0, f0, boxes), (g7, f7, boxes7)):
        changed = np.any(g != f, axis=-1)
        assert changed.any() and not (changed & ~boxes_mask(f.shape, b)).any()
    assert boxes7[:-1] != boxes[:-1]  # the labels followed the robots
    # the agents' screen positions are where the overview camera shows their xy
    xy = np.asarray(env.task.robots.pose(env.qpos(state)[0])[0])
    want = np.array([overview_pixel(env, p, H, W) for p in xy], float)
    np.testing.assert_allclose(pixels, want, atol=4)
    for (_, r1, c0, c1), (r, c) in zip(boxes[:-1], pixels, strict=True):
        assert abs((c0 + c1) / 2 - c) <= 2 and r - 12 <= r1 <= r  # centred, just above
    # the caption: "step T" of the state's episode step, white on black
    r0, r1, c0, c1 = boxes[-1]
    cap0, cap7 = g0[r0:r1, c0:c1], g7[r0:r1, c0:c1]
    want0 = np.pad(text_mask("step 0"), 1)
    assert np.array_equal(cap0.min(-1) == 255, want0) and np.all(cap0[~want0] == 0)
    assert np.array_equal(cap7.min(-1) == 255, np.pad(text_mask("step 7"), 1))


def test_record_overlay_video(tmp_path):
    env = mjmarl.make_batch("picking-2ag-easy", 1, threads=1, max_steps=6)
    kw = dict(seed=1, width=96, height=96, progress=False)
    record(env, forward_policy(env), 1, video=tmp_path / "plain.mp4", **kw)
    record(env, forward_policy(env), 1, video=tmp_path / "over.mp4", overlay=True, **kw)
    plain = iio.imread(tmp_path / "plain.mp4").astype(int)
    over = iio.imread(tmp_path / "over.mp4").astype(int)
    assert plain.shape == over.shape == (7, 96, 96, 3)
    caption = (slice(1, 10), slice(1, 38))  # "step T" at scale 1, on black
    diff = np.abs(over - plain).mean(-1)
    assert diff[:, caption[0], caption[1]].mean() > 60
    assert np.median(diff) < 3  # elsewhere: the labels, and the codec's noise
    # the step digits change from frame to frame (the last glyph of the caption)
    digit = (slice(1, 10), slice(31, 38))
    for k in range(1, 7):
        assert np.abs(over[k][digit] - over[k - 1][digit]).max() > 100, k


def test_cli_record_takes_overlay():
    from mjmarl.tools.cli import build_parser

    args = build_parser().parse_args(["record", "coverage-4ag", "--video", "v.mp4", "--overlay"])
    assert args.overlay is True
    assert build_parser().parse_args(["record", "coverage-4ag"]).overlay is False


# ------------------------------------------------------------------ paths in errors


def test_errors_name_the_users_path_not_the_temporary_file(tmp_path):
    """A directory that takes no new file (/proc, even for root): the error names
    the path asked for; no temporary name (``.x.mp4.<random>.tmp.mp4``) leaks."""
    from mjmarl.viz.rerun_rec import RerunSink

    env = cached_batch("picking-2ag-easy", 1)
    for make, path in (
        (lambda p: VideoWriter(p), "/proc/x.mp4"),
        (lambda p: RerunSink(env, p), "/proc/x.rrd"),
        (lambda p: record(env, video=p, progress=False), "/proc/y.mp4"),
    ):
        with pytest.raises(OSError) as info:
            make(path)
        assert repr(path) in str(info.value) and ".tmp" not in str(info.value)

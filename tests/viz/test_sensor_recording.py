"""Sensors in recordings: lidar rays as Rerun line strips, the agents' camera
images as Rerun images, and the tiled video of the agents' views (read back)."""

from __future__ import annotations

import numpy as np
import pytest

from mjmarl.viz.overlay import CLASS_COLOURS, PALETTE
from mjmarl.viz.render import CameraTiles, camera_image_rgb

from ..conftest import cached_batch, key


def packed(rgb) -> int:
    """Rerun's u32 colour (0xRRGGBBAA) of an opaque RGB u8 colour."""
    r, g, b = (int(x) for x in rgb)
    return (r << 24) | (g << 16) | (b << 8) | 255


# ------------------------------------------------------------------ lidar


@pytest.mark.slow
def test_lidar_rays_end_at_the_observed_ranges_coloured_by_class(tmp_path):
    pytest.importorskip("rerun")
    from mjmarl.viz.rerun_rec import RerunSink
    from mjmarl.viz.rrd import read_rrd, rows

    # a 1 m range, so that some rays see nothing; the episode ends at step 3
    env = cached_batch("picking-4ag-lidar", 1, lidar_range=1.0, max_steps=3)
    lidar, n = env.task.lidar, env.n_agents
    still = np.zeros(env.action_shape, np.float32)
    path = tmp_path / "lidar.rrd"
    state, obs = env.reset(key(2))
    seen = [np.asarray(obs)[0]]  # the observation of each logged frame
    with RerunSink(env, path) as sink:
        sink.reset(state)
        for _ in range(5):
            state, obs, reward, _, _, info = env.step(state, still)
            sink.step(state, still, reward, info)
            seen.append(np.asarray(info["final_obs"])[0])
    rec = read_rrd(path)
    assert sorted(k for k in rec if k.startswith("/lidar/")) == [
        f"/lidar/{a}" for a in env.task.agent_names
    ]
    r = lidar.n_rays
    misses = 0
    for a, agent in enumerate(env.task.agent_names):
        steps, strips = rows(rec[f"/lidar/{agent}"], "LineStrips3D:strips")
        _, colours = rows(rec[f"/lidar/{agent}"], "LineStrips3D:colors")
        assert steps == list(range(6))  # the reset, then every step (an episode end too)
        for t in steps:
            s = np.array(strips[t], np.float32)
            assert s.shape == (r, 2, 3)
            ranges = seen[t][a, -2 * r : -r] * lidar.max_range
            cls = seen[t][a, -r:].astype(int)
            # every ray starts at the agent's lidar, at its height
            np.testing.assert_allclose(s[:, 0], np.broadcast_to(s[0, 0], (r, 3)))
            np.testing.assert_allclose(s[:, :, 2], lidar.height)
            lengths = np.linalg.norm(s[:, 1] - s[:, 0], axis=1)
            np.testing.assert_allclose(lengths, ranges, atol=2e-3)  # still robots
            miss = cls == 0
            misses += int(miss.sum())
            np.testing.assert_allclose(lengths[miss], lidar.max_range, rtol=1e-6)
            assert colours[t] == [packed(CLASS_COLOURS[c % len(CLASS_COLOURS)]) for c in cls]
    assert misses and misses < 6 * n * r  # both hits and misses were drawn


# ------------------------------------------------------------------ tiles


def test_camera_tiles_put_agent_k_s_images_in_tile_k():
    rng = np.random.default_rng(0)
    names = ["robot_0", "robot_1", "robot_2"]
    images = {
        "state": np.zeros((3, 5), np.float32),  # not an image: ignored
        "rgb": rng.integers(0, 256, (3, 12, 10, 3), dtype=np.uint8),
        "depth": rng.random((3, 12, 10, 1), dtype=np.float32),
        "segmentation": rng.integers(0, 4, (3, 12, 10, 1), dtype=np.uint8),
    }
    kinds = ["rgb", "depth", "segmentation"]
    tiles = CameraTiles(names, kinds, 12, 10, scale=3)
    frame = tiles.frame(images)
    # 2 x 2 grid of tiles of three 30 x 36 images under a name band, 2 px apart
    band = 9 * tiles.text_scale
    tile_h, tile_w = band + 36, 3 * 30
    assert (tiles.rows, tiles.cols) == (2, 2)
    want = (2 * tile_h + 2, 2 * tile_w + 2)
    assert frame.shape == (want[0] + want[0] % 2, want[1] + want[1] % 2, 3)
    assert frame.shape[0] % 2 == 0 and frame.shape[1] % 2 == 0 and frame.dtype == np.uint8
    covered = np.zeros(frame.shape[:2], bool)
    for k in range(3):
        for kind in kinds:
            r0, r1, c0, c1 = tiles.boxes[k][kind]
            covered[r0:r1, c0:c1] = True
            got = frame[r0:r1:3, c0:c1:3]  # one pixel of each enlarged one
            np.testing.assert_array_equal(got, camera_image_rgb(kind, images[kind][k]))
            block = frame[r0:r1, c0:c1].reshape(12, 3, 10, 3, 3)
            assert (block == block[:, :1, :, :1]).all()  # nearest-pixel enlargement
    # depth is grey, white at the camera; segmentation in the class colours
    d = camera_image_rgb("depth", np.array([[[0.0], [1.0], [0.5]]], np.float32))
    np.testing.assert_array_equal(d[0], [[255] * 3, [0] * 3, [128] * 3])
    s = camera_image_rgb("segmentation", np.array([[[2]]], np.uint8))
    np.testing.assert_array_equal(s[0, 0], CLASS_COLOURS[2])
    # the names are drawn in their band, in the agent's colour, never over an image
    for k in range(3):
        r0 = tiles.boxes[k]["rgb"][0] - band
        c0 = tiles.boxes[k]["rgb"][2]
        strip = frame[r0 : r0 + band, c0 : c0 + tile_w]
        assert (strip == PALETTE[k]).all(-1).any()
    # outside the images and bands the frame is black: the fourth tile is empty
    assert (frame[tiles.boxes[2]["rgb"][0] - band :, tiles.boxes[1]["rgb"][2] :] == 0).all()
    assert (frame[~covered][:, 0] != 0).mean() < 0.2  # only the name bands' text


@pytest.mark.parametrize(
    "bad, match",
    [
        (dict(rgb=np.zeros((2, 12, 10, 3), np.uint8)), "2 agents, expected 3"),
        (dict(rgb=np.zeros((3, 11, 10, 3), np.uint8)), "shape"),
        (dict(depth=np.zeros((3, 12, 10, 1), np.float32)), "'rgb'"),
    ],
)
def test_camera_tiles_name_bad_images(bad, match):
    tiles = CameraTiles(["a", "b", "c"], ["rgb"], 12, 10)
    with pytest.raises(ValueError, match=match):
        tiles.frame(bad)
    with pytest.raises(ValueError, match="scale"):
        CameraTiles(["a"], ["rgb"], 12, 10, scale=0)


# ------------------------------------------------------------------ cameras

CAM = dict(camera="rgb+depth", camera_segmentation=True, camera_width=16, camera_height=12)


def decoded(buffer, fmt, dtype, channels):
    """An image row of ``read_rrd`` (buffer bytes and format) as an (H, W, C) array."""
    a = np.frombuffer(bytes(buffer[0]), dtype)
    return a.reshape(fmt[0]["height"], fmt[0]["width"], channels)


def test_camera_images_are_logged_per_agent_as_the_observation_holds_them(tmp_path):
    pytest.importorskip("rerun")
    from mjmarl.viz.rerun_rec import RerunSink
    from mjmarl.viz.rrd import read_rrd, rows

    env = cached_batch("picking-4ag", 1, max_steps=3, **CAM)
    cam = env.task.camera
    rng = np.random.default_rng(0)
    path = tmp_path / "cam.rrd"
    state, obs = env.reset(key(1))
    seen = [obs]  # the observation of each logged frame
    returned = [obs]  # what env.step returned
    with RerunSink(env, path) as sink:
        sink.reset(state, obs=obs)
        for _ in range(4):  # the episode ends at step 3
            a = rng.uniform(-1, 1, env.action_shape).astype(np.float32)
            state, obs, reward, _, _, info = env.step(state, a)
            sink.step(state, a, reward, info)
            seen.append(info["final_obs"])
            returned.append(obs)
    # step 3 logs the episode's last view, not the next episode's first
    assert not np.array_equal(np.asarray(seen[3]["rgb"]), np.asarray(returned[3]["rgb"]))
    rec = read_rrd(path)
    arch = {"rgb": "Image", "depth": "DepthImage", "segmentation": "SegmentationImage"}
    assert list(cam.spaces) == ["rgb", "depth", "segmentation"]
    for a, agent in enumerate(env.task.agent_names):
        for kind, (shape, dtype, _, _) in cam.spaces.items():
            table = rec[f"/agents/{agent}/camera/{kind}"]
            steps, bufs = rows(table, f"{arch[kind]}:buffer")
            _, fmts = rows(table, f"{arch[kind]}:format")
            assert steps == [0, 1, 2, 3, 4]
            for t in steps:
                img = decoded(bufs[t], fmts[t], dtype, shape[-1])
                want = np.asarray(seen[t][kind])[0, a]
                assert img.shape == want.shape == shape
                np.testing.assert_array_equal(img, want)
    _, meter = rows(rec["/agents/robot_0/camera/depth"], "DepthImage:meter")
    assert meter[0] == [pytest.approx(1.0 / cam.far)]
    _, ctx = rows(rec["/agents/robot_0/camera/segmentation"], "AnnotationContext:context")
    labels = [c["class_description"]["info"]["label"] for c in ctx[0][0]]
    assert labels == list(cam.class_names) and labels[0] == "nothing" and len(labels) >= 2


def test_no_camera_entities_without_a_camera(tmp_path):
    pytest.importorskip("rerun")
    from mjmarl.viz.rerun_rec import RerunSink
    from mjmarl.viz.rrd import read_rrd

    env = cached_batch("picking-4ag", 1)
    assert env.task.camera is None
    path = tmp_path / "plain.rrd"
    state, obs = env.reset(key(0))
    with RerunSink(env, path) as sink:
        sink.reset(state, obs=obs)
        a = np.zeros(env.action_shape, np.float32)
        state, obs, reward, _, _, info = env.step(state, a)
        sink.step(state, a, reward, info, obs=obs)
    assert not [k for k in read_rrd(path) if "/camera/" in k or k.startswith("/lidar")]


def test_record_writes_the_agents_tiled_camera_video(tmp_path):
    import imageio.v3 as iio

    from mjmarl.viz.record import record

    env = cached_batch("picking-4ag", 1, max_steps=3, **CAM)
    seen = []
    rng = np.random.default_rng(3)

    def policy(state, obs):  # keeps what it saw: the reset's, then each step's
        seen.append({k: np.asarray(v)[0] for k, v in obs.items()})
        return rng.uniform(-1, 1, env.action_shape).astype(np.float32)

    out = tmp_path / "views.mp4"
    res = record(env, policy, 2, camera_video=out, camera_video_scale=3, progress=False)
    assert res.camera_video == str(out) and res.steps == 6
    frames = iio.imread(out)
    tiles = CameraTiles.of(env.task.camera, env.task.agent_names, scale=3)
    assert tiles.kinds == ("rgb", "depth", "segmentation")
    assert frames.shape == (7, *tiles.shape)  # the reset, then one per step
    # frame t is the observation after step t, which the policy saw unless an
    # episode ended there (3, 6: the final frame, the policy saw the next episode's);
    # H.264 is lossy: each image of tile k is closest to agent k's own
    for t in (0, 1, 2, 4, 5):
        for kind in tiles.kinds:
            for k in range(env.n_agents):
                r0, r1, c0, c1 = tiles.boxes[k][kind]
                got = frames[t, r0 + 1 : r1 : 3, c0 + 1 : c1 : 3].astype(float)
                err = [
                    np.abs(got - camera_image_rgb(kind, seen[t][kind][j])).mean()
                    for j in range(env.n_agents)
                ]
                assert err[k] < 12 and err[k] == min(err), (t, kind, k, err)


def test_recording_refuses_an_env_without_final_images(tmp_path):
    """An env made with final_images=False has no images of the frame an episode ended
    in: Rerun recordings and the camera video refuse it by name (a plain video is fine)."""
    pytest.importorskip("rerun")
    from mjmarl.engine import make_batch
    from mjmarl.viz.record import record
    from mjmarl.viz.rerun_rec import RerunSink

    env = make_batch("picking-2ag-camera-small", 1, final_images=False)
    with pytest.raises(ValueError, match="RerunSink needs .* final_images=False"):
        RerunSink(env, tmp_path / "a.rrd")
    for out in (dict(rerun=tmp_path / "b.rrd"), dict(camera_video=tmp_path / "c.mp4")):
        with pytest.raises(ValueError, match="record needs .* final_images=False"):
            record(env, progress=False, **out)
    assert not list(tmp_path.iterdir())  # nothing half-written


def test_camera_video_needs_a_camera(tmp_path):
    from mjmarl.viz.record import record

    with pytest.raises(ValueError, match="camera_video needs a task with a camera"):
        record("picking-2ag-easy", camera_video=tmp_path / "x.mp4", max_steps=3, progress=False)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_cli_record_camera_video_and_rerun(tmp_path, capsys):
    import imageio.v3 as iio

    from mjmarl.tools.cli import main
    from mjmarl.viz.rrd import read_rrd

    views, rrd = tmp_path / "views.mp4", tmp_path / "cams.rrd"
    sets = ["camera=rgb", "camera_width=16", "camera_height=12", "max_steps=2"]
    argv = ["record", "coverage-4ag", "--camera-video", str(views), "--rerun", str(rrd)]
    argv += ["--camera-video-scale", "2", "--quiet"] + [x for s in sets for x in ("--set", s)]
    assert main(argv) == 0
    assert "camera video: " + str(views) + " (3 frames" in capsys.readouterr().out
    tiles = CameraTiles(["drone_0"] * 4, ["rgb"], 12, 16, scale=2)
    assert iio.imread(views).shape == (3, *tiles.shape)
    rec = read_rrd(rrd)
    assert sorted(k for k in rec if "/camera/" in k) == [
        f"/agents/drone_{i}/camera/rgb" for i in range(4)
    ]
    # a preset without a camera is refused before anything is written
    plain = ["record", "coverage-4ag", "--camera-video", str(tmp_path / "x.mp4"), "--quiet"]
    assert main(plain) == 2
    assert "camera_video needs a task with a camera" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cams.rrd", "views.mp4"]

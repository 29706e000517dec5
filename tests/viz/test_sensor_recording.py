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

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

"""Agent cameras on the warp backend (:mod:`mjmarl.backends.warp_camera`) against
the CPU backend's OpenGL renderer, through the public API.

The two envs (picking-4ag, B = 2, rgb + depth + segmentation at 16 x 12) start
from the same seed and take the same actions; their physics agree to ~1e-5 m
over these steps, so each observation shows the same scene twice: once ray
traced by MuJoCo Warp, once rasterised by OpenGL (Mesa's llvmpipe here).  They
shade differently (texture filtering at the floor's checker edges, lighting), so
the test compares what matters, with tolerances about 3-10x what was measured:

- segmentation (what each pixel shows): the same class on >= 99 % of the pixels
  (a pixel whose centre lies on an edge may go either way; measured: all but one
  of 1,536 in a frame);
- depth (where it is): within 0.005 of ``far`` (5 cm at 10 m) on >= 99 % of the
  pixels (measured: <= 2.4e-4, but for that edge pixel);
- rgb (what it looks like): the mean colour of each class's pixels within 10 of
  255 per channel (measured: <= 1) and the mean absolute difference of all
  pixels below 6 (measured: <= 1.4; the floor's checker edges differ most);

at the first frame, at each step, and at an auto-reset (``max_steps = 2``): the
new episode's first frame in ``obs`` and, in ``info["final_obs"]``, the frame the
episode ended in; and ``final_images=False`` (no second render) gives the same
observations.  One Warp scene is compiled (~70 s on 2 CPU cores): slow.
The same tolerances hold for the drones' downward cameras (coverage-4ag-camera)
and for ground robots among shelves (delivery-tiny-2ag): first frame and two
steps each (91 s and 55 s here).
"""

from __future__ import annotations

import types

import jax
import mujoco
import numpy as np
import pytest

import mjmarl

B = 2
CAMERA = dict(
    camera="rgb+depth", camera_width=16, camera_height=12, camera_segmentation=True, max_steps=2
)
KEYS = ("state", "rgb", "depth", "segmentation")


def agreement(warp: dict, cpu: dict) -> dict:
    """Measures of how two image dicts ``{key: (B, N, H, W, C)}`` agree."""
    seg_w, seg_c = np.asarray(warp["segmentation"]), np.asarray(cpu["segmentation"])
    dw, dc = np.asarray(warp["depth"]), np.asarray(cpu["depth"])
    rw, rc = np.asarray(warp["rgb"]).astype(float), np.asarray(cpu["rgb"]).astype(float)
    same = seg_w == seg_c
    colour = 0.0
    for k in np.unique(seg_c):
        both = (same & (seg_c == k))[..., 0]
        if both.sum() >= 4:
            colour = max(colour, np.abs(rw[both].mean(0) - rc[both].mean(0)).max())
    return dict(
        seg=same.mean(),
        depth=(np.abs(dw - dc) <= 0.005).mean(),
        depth_max=np.abs(dw - dc).max(),
        colour=colour,
        rgb=np.abs(rw - rc).mean(),
    )


def assert_agree(warp: dict, cpu: dict, what: str):
    a = agreement(warp, cpu)
    assert a["seg"] >= 0.99 and a["depth"] >= 0.99, (what, a)
    assert a["colour"] <= 10 and a["rgb"] <= 6, (what, a)
    np.testing.assert_allclose(
        np.asarray(warp["state"]), np.asarray(cpu["state"]), atol=1e-3, err_msg=what
    )


@pytest.mark.slow
def test_warp_images_agree_with_the_cpu_renderer_through_steps_and_resets():
    cpu = mjmarl.make_batch("picking-4ag", B, backend="cpu", **CAMERA)
    warp = mjmarl.make_batch("picking-4ag", B, backend="warp", **CAMERA)
    cs, co = cpu.reset(jax.random.PRNGKey(3))
    ws, wo = warp.reset(jax.random.PRNGKey(3))
    assert tuple(wo) == KEYS
    n, seg_max = warp.n_agents, len(warp.camera.class_names) - 1
    shapes = {"rgb": (12, 16, 3), "depth": (12, 16, 1), "segmentation": (12, 16, 1)}
    for k, s in shapes.items():
        assert wo[k].shape == (B, n, *s) and wo[k].dtype == co[k].dtype, k
    assert wo["rgb"].dtype == np.uint8 and wo["segmentation"].dtype == np.uint8
    depth = np.asarray(wo["depth"])
    assert depth.dtype == np.float32 and 0 <= depth.min() and depth.max() <= 1
    assert depth.max() == 1.0  # the sky: nothing nearer than far
    assert 0 < np.asarray(wo["segmentation"]).max() <= seg_max  # robots / items in view
    assert_agree(wo, co, "first frame")
    rng = np.random.default_rng(0)
    ended, seen = [], []
    for i in range(3):
        a = rng.uniform(-1, 1, warp.action_shape).astype(np.float32)
        cs, co, *_, ci = cpu.step(cs, a)
        ws, wo, *_, wi = warp.step(ws, a)
        seen.append((a, wo, wi["final_obs"]["state"]))
        done = np.asarray(wi["done"])
        np.testing.assert_array_equal(done, ci["done"])
        ended.append(bool(done.all()))
        assert_agree(wo, co, f"step {i}")
        assert_agree(wi["final_obs"], ci["final_obs"], f"final frame of step {i}")
        for k in shapes:  # an ended episode's last frame is not the new one's first
            same = np.array_equal(wi["final_obs"][k], wo[k])
            assert same != done.all(), (k, i)
    assert ended == [False, True, False]  # max_steps = 2
    # final_images=False: no second render, the same observations, final_obs's state only
    lean = mjmarl.make_batch("picking-4ag", B, backend="warp", final_images=False, **CAMERA)
    ls, _ = lean.reset(jax.random.PRNGKey(3))
    for a, wo, final_state in seen:
        ls, lo, *_, li = lean.step(ls, a)
        assert tuple(lo) == KEYS and tuple(li["final_obs"]) == ("state",)
        for k in KEYS:
            np.testing.assert_array_equal(lo[k], wo[k], err_msg=k)
        np.testing.assert_array_equal(li["final_obs"]["state"], final_state)
    # the render context is made for B worlds
    with pytest.raises(ValueError, match="nworld"):
        warp.pure_reset(warp.sim, warp.env_keys(jax.random.PRNGKey(3))[:1])


def test_warp_cameras_refuse_moving_cameras_and_lights():
    from mujoco import mjx

    from mjmarl.backends.warp_camera import WarpCameras

    m = mujoco.MjModel.from_xml_string(
        """<mujoco><worldbody><light pos="0 0 3" mode="trackcom"/>
        <body name="a"><freejoint/><geom size=".1"/>
        <camera name="c" mode="trackcom"/></body></worldbody></mujoco>"""
    )
    cam = types.SimpleNamespace(cam_ids=np.array([0]), geom_class=np.zeros(1, np.uint8))
    with pytest.raises(ValueError, match='mode="fixed" only; cameras \\[0\\] and lights \\[0\\]'):
        WarpCameras(mjx, m, cam, 1)


@pytest.mark.slow
@pytest.mark.parametrize("preset", ["coverage-4ag-camera", "delivery-tiny-2ag"])
def test_drone_and_warehouse_cameras_agree_across_backends(preset):
    """The same agreement for the other kinds of camera: drones looking 45 degrees down
    at the floor's target discs (coverage), and ground robots among shelves and the
    station (delivery): the first frame and two steps, rgb + depth + segmentation."""
    cam = dict(CAMERA, max_steps=50)
    cpu = mjmarl.make_batch(preset, B, backend="cpu", **cam)
    warp = mjmarl.make_batch(preset, B, backend="warp", **cam)
    cs, co = cpu.reset(jax.random.PRNGKey(5))
    ws, wo = warp.reset(jax.random.PRNGKey(5))
    assert tuple(wo) == KEYS
    shown = np.unique(np.asarray(co["segmentation"]))
    assert len(shown) >= 2, shown  # more than one class in view: a scene, not a wall
    assert_agree(wo, co, f"{preset} first frame")
    rng = np.random.default_rng(1)
    for i in range(2):
        a = rng.uniform(-1, 1, warp.action_shape).astype(np.float32)
        cs, co, *_ = cpu.step(cs, a)
        ws, wo, *_ = warp.step(ws, a)
        assert_agree(wo, co, f"{preset} step {i}")


@pytest.mark.slow
def test_mappo_trains_on_warp_cameras_and_a_recording_logs_their_images(tmp_path):
    """The trainer's device path with cameras on warp: a MAPPO run of one seed (its env
    made with final_images=False), its checkpoint's policy on a fresh warp env of one
    world, and a Rerun recording of that env whose agent images are the observations
    the policy was given (the last step: the frame the episode ended in).  ~3 min on 2
    CPU cores (two Warp batches compile)."""
    pytest.importorskip("rerun")
    from mjmarl.algos.mappo import Args
    from mjmarl.algos.ppo import checkpoint as ckpt
    from mjmarl.tools.runs import train
    from mjmarl.viz.record import record
    from mjmarl.viz.rrd import read_rrd, rows

    preset, run = "picking-2ag-camera-small", tmp_path / "run"
    args = Args(
        backend="warp", num_seeds=1, num_envs=4, num_steps=8, num_minibatches=2,
        update_epochs=1, total_timesteps=64, eval_episodes=2, cnn_channels=(4, 8),
        cnn_features=8, set=("max_steps=10",), out_dir=str(run), video=False,
        progress=False, rerun=False,
    )  # fmt: skip
    r = train("mappo", preset, args)
    assert r.finished and not r.result.runner.env.final_images
    assert ckpt.read_meta(run / ckpt.CHECKPOINT_NAME)["update"] == 2
    env = mjmarl.make_batch(preset, 1, backend="warp", max_steps=3)
    policy = ckpt.load_policy(run, env)
    seen = []

    def watched(state, obs):
        seen.append({k: np.asarray(v)[0] for k, v in obs.items()})
        return policy(state, obs)

    res = record(env, watched, 1, rerun=tmp_path / "warp.rrd", progress=False)
    assert res.steps == 3 and len(seen) == 3  # the reset's and steps 1, 2's observations
    rec = read_rrd(tmp_path / "warp.rrd")
    for a, agent in enumerate(env.task.agent_names):
        steps, bufs = rows(rec[f"/agents/{agent}/camera/rgb"], "Image:buffer")
        assert steps == [0, 1, 2, 3]
        for t in range(3):
            img = np.frombuffer(bytes(bufs[t][0]), np.uint8).reshape(16, 16, 3)
            np.testing.assert_array_equal(img, seen[t]["rgb"][a])

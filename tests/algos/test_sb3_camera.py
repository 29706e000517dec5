"""Stable-Baselines3 on camera envs: the VecEnv's dict observations, the CNN
extractor (mjmarl.algos.sb3_extractor), checkpoints and learning from pixels."""

from __future__ import annotations

import json
import pickle

import jax
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
torch = pytest.importorskip("torch")

from gymnasium import spaces  # noqa: E402
from stable_baselines3 import PPO  # noqa: E402
from stable_baselines3.common.vec_env import (  # noqa: E402
    VecMonitor,
    VecNormalize,
    VecTransposeImage,
)

import mjmarl  # noqa: E402
from mjmarl.algos import sb3_ppo  # noqa: E402
from mjmarl.algos.common import EVAL_SEED_OFFSET  # noqa: E402
from mjmarl.algos.sb3_extractor import CameraExtractor  # noqa: E402
from mjmarl.tools import runs  # noqa: E402
from mjmarl.viz.record import record  # noqa: E402
from mjmarl.wrappers.sb3 import MjMarlVecEnv  # noqa: E402

from ..conftest import cached_batch  # noqa: E402
from .test_sb3 import _kill, _one_torch_thread, rand_actions  # noqa: E402, F401 (autouse)

CAM = "picking-2ag-camera-small"  # 2 robots, 16x16 RGB each, obs="sensors"


def _flat(x):
    """(B, N, ...) -> (B * N, ...)."""
    x = np.asarray(x)
    return x.reshape((-1,) + x.shape[2:])


def test_camera_env_gives_dict_observations_equal_to_the_core_s():
    """The Dict space is the PettingZoo env's; obs, terminal observations (images of
    the frame each episode ended in) equal the core's across auto-resets."""
    core = cached_batch(CAM, 3, max_steps=12)
    venv = MjMarlVecEnv(core, seed=3)
    space = venv.observation_space
    assert isinstance(space, spaces.Dict) and list(space.spaces) == ["state", "rgb"]
    assert space == mjmarl.parallel_env(CAM).observation_space("robot_0")
    assert venv.image_keys == ("rgb",)
    obs = venv.reset()
    state, cobs = core.reset(jax.random.PRNGKey(3))
    assert obs["rgb"].shape == (6, 16, 16, 3) and obs["rgb"].dtype == np.uint8
    assert obs["state"].dtype == np.float32 and space.contains({k: v[0] for k, v in obs.items()})
    for k in obs:
        np.testing.assert_array_equal(obs[k], _flat(cobs[k]))
    rng = np.random.default_rng(0)
    ended = 0
    for _ in range(30):
        a = rand_actions(venv, rng)
        obs, rew, done, infos = venv.step(a)
        state, cobs, crew, _, _, info = core.step(state, a.reshape(3, 2, -1))
        for k in obs:
            np.testing.assert_array_equal(obs[k], _flat(cobs[k]))
        np.testing.assert_array_equal(rew, np.asarray(crew).reshape(6))
        for s in np.flatnonzero(done):
            b, n = venv.env_agent(s)
            term = infos[s]["terminal_observation"]
            assert set(term) == {"state", "rgb"} and space.contains(term)
            for k in term:
                np.testing.assert_array_equal(term[k], np.asarray(info["final_obs"][k])[b, n])
            # the ended frame, not the new episode's first one
            assert not np.array_equal(term["rgb"], obs["rgb"][s])
            ended += 1
    assert ended >= 6 * 2  # two 12-step episodes per slot
    # pickled, the copy steps on exactly as the original
    twin = pickle.loads(pickle.dumps(venv))
    a = rand_actions(venv, rng)
    for x, y in zip(venv.step(a)[0].values(), twin.step(a)[0].values(), strict=True):
        np.testing.assert_array_equal(x, y)


def test_dead_drone_sees_zero_images():
    core = cached_batch("coverage-4ag-camera", 1, n_hazards=1, camera_width=8, camera_height=8)
    venv = MjMarlVecEnv(core, seed=1)
    venv.reset()
    zeros = np.zeros((4, 2), np.float32)
    venv.step(zeros)
    _kill(venv, 0, 1)
    obs, rew, done, infos = venv.step(zeros)
    assert done.tolist() == [False, True, False, False]
    term = infos[1]["terminal_observation"]
    assert (term["state"] == 0).all() and term["rgb"].shape == (8, 8, 3)  # the core's
    obs, *_ = venv.step(zeros)  # dead: every entry of its slot is zero
    assert (obs["rgb"][1] == 0).all() and (obs["state"][1] == 0).all()
    assert obs["rgb"][0].any()  # the living see their world


def test_env_without_final_images_is_refused():
    core = mjmarl.make_batch(CAM, 1, final_images=False)
    with pytest.raises(ValueError, match="final_images=False"):
        MjMarlVecEnv(core)


def _space(**entries):
    return spaces.Dict(
        {"state": spaces.Box(-1.0, 1.0, (5,), np.float32), **entries},
    )


def test_extractor_scales_each_entry_and_reads_its_pixels():
    rgb = spaces.Box(0, 255, (3, 12, 12), np.uint8)  # as VecTransposeImage gives it
    depth = spaces.Box(0.0, 1.0, (12, 12, 1), np.float32)
    seg = spaces.Box(0, 3, (12, 12, 1), np.uint8)
    ex = CameraExtractor(
        _space(rgb=rgb, depth=depth, segmentation=seg), channels=(4, 8), features=6
    )
    assert ex.features_dim == 5 + 3 * 6
    assert set(ex.cnns) == {"rgb", "depth", "segmentation"}
    first = ex.cnns["rgb"].convs[0]
    assert (first.in_channels, first.stride, first.padding) == (3, (2, 2), (1, 1))
    assert ex.cnns["depth"].convs[0].in_channels == 1
    # 12 -> 6 -> 3 (SAME): the linear layer reads 8 * 3 * 3 features
    assert ex.cnns["rgb"].head[0].in_features == 8 * 3 * 3
    torch.manual_seed(0)
    obs = {
        "state": torch.randn(4, 5),
        "rgb": torch.rand(4, 3, 12, 12),  # SB3 has divided it by 255
        "depth": torch.rand(4, 12, 12, 1),
        "segmentation": torch.randint(0, 4, (4, 12, 12, 1)).float(),
    }
    out = ex(obs)
    assert out.shape == (4, 23) and (out[:, 5:] >= 0).all()
    torch.testing.assert_close(out[:, :5], obs["state"])  # the state comes first
    # segmentation ids are scaled by the classes (0..3 -> 0..1) before the CNN
    seen = {}

    def keep_input(module, inputs, output):
        seen["x"] = inputs[0]

    hook = ex.cnns["segmentation"].register_forward_hook(keep_input)
    ex(obs)
    hook.remove()
    torch.testing.assert_close(seen["x"], obs["segmentation"].permute(0, 3, 1, 2) / 3.0)
    # every entry's pixels move the features, and gradients reach every conv
    for k in ("rgb", "depth", "segmentation"):
        other = dict(obs, **{k: obs[k].flip(0)})
        assert not torch.allclose(ex(other), out), k
    ex(obs).sum().backward()
    for k, cnn in ex.cnns.items():
        assert cnn.convs[0].weight.grad.abs().max() > 0, k


def test_extractor_refuses_what_it_cannot_encode():
    with pytest.raises(ValueError, match="'state' entry"):
        CameraExtractor(spaces.Dict({"rgb": spaces.Box(0, 255, (8, 8, 3), np.uint8)}))
    with pytest.raises(ValueError, match="at least one image"):
        CameraExtractor(_space())
    with pytest.raises(ValueError, match="must be 3-D"):
        CameraExtractor(_space(rgb=spaces.Box(0, 255, (8, 8), np.uint8)))
    with pytest.raises(ValueError, match="cnn_kernel must be odd"):
        sb3_ppo.SB3PPOConfig(cnn_kernel=4)
    with pytest.raises(ValueError, match="cnn_channels must be positive"):
        sb3_ppo.SB3PPOConfig(cnn_channels=())


@pytest.fixture(scope="module")
def trained_camera(tmp_path_factory):
    """PPO MultiInputPolicy + CameraExtractor, VecNormalize on the state entry only."""
    core = cached_batch(CAM, 2, camera="rgb+depth", camera_segmentation=True, max_steps=16)
    vn = VecNormalize(VecMonitor(MjMarlVecEnv(core, seed=0)), norm_obs_keys=["state"])
    kw = {"features_extractor_class": CameraExtractor}
    kw["features_extractor_kwargs"] = {"channels": [4, 8], "features": 8}
    model = PPO(
        "MultiInputPolicy", vn, n_steps=32, batch_size=64, n_epochs=1, seed=0, device="cpu",
        policy_kwargs=kw,
    )  # fmt: skip
    model.learn(256)
    path = tmp_path_factory.mktemp("cam") / "model.zip"
    norm = sb3_ppo.ObsNorm.from_vecnormalize(vn)
    sb3_ppo.save_checkpoint(model, path, sb3_ppo.checkpoint_meta(model, core, CAM, {}, norm))
    return core, model, vn, path


def test_sb3_trains_and_checkpoints_a_camera_policy(trained_camera):
    core, model, vn, path = trained_camera
    assert isinstance(model.get_env(), VecTransposeImage)  # SB3 transposed the RGB entry
    assert model.observation_space["rgb"].shape == (3, 16, 16)
    assert model.observation_space["depth"].shape == (16, 16, 1)
    assert set(vn.obs_rms) == {"state"} and vn.obs_rms["state"].count > 100
    live = sb3_ppo.SB3Policy(model, vn)
    loaded = sb3_ppo.load_sb3_policy(path, core)
    assert isinstance(loaded.model.policy.features_extractor, CameraExtractor)
    state, obs = core.reset(jax.random.PRNGKey(9))
    for _ in range(5):
        a = live(state, obs)
        np.testing.assert_array_equal(loaded(state, obs), a)
        state, obs, *_ = core.step(state, a)
    # the images move the actions (the policy reads them)
    dark = {**obs, "rgb": np.zeros_like(obs["rgb"]), "depth": np.ones_like(obs["depth"])}
    assert not np.array_equal(loaded(state, dark), loaded(state, obs))
    meta = json.loads(path.with_suffix(".json").read_text())
    assert meta["images"] == {"rgb": [16, 16, 3], "depth": [16, 16, 1], "segmentation": [16, 16, 1]}
    # a different camera, or none, is refused by name; so is a state-only obs
    with pytest.raises(ValueError, match="trained on camera images .*rgb"):
        sb3_ppo.load_sb3_policy(path, mjmarl.make_batch(CAM, 1, camera="rgb"), strict=False)
    with pytest.raises(ValueError, match="obs must be the camera env's dict"):
        loaded(state, obs["state"])
    with pytest.raises(ValueError, match=r"lacks the entries \['depth'\]"):
        loaded(state, {k: v for k, v in obs.items() if k != "depth"})
    # the recorder drives it with the camera env's dicts (mjmarl record / the trainer's end)
    one = mjmarl.make_batch(CAM, 1, camera="rgb+depth", camera_segmentation=True, max_steps=6)
    out = path.parent / "cam.mp4"
    res = record(one, loaded, 1, rerun=path.parent / "cam.rrd", camera_video=out, progress=False)
    assert res.steps == 6 and res.episode_returns.shape == (1, 2) and out.stat().st_size > 0


def test_vector_checkpoint_refuses_a_camera_env(tmp_path):
    core = cached_batch("picking-2ag-easy", 1)
    model = PPO("MlpPolicy", MjMarlVecEnv(core), n_steps=8, batch_size=8, device="cpu")
    path = tmp_path / "m.zip"
    sb3_ppo.save_checkpoint(model, path, sb3_ppo.checkpoint_meta(model, core, None, {}, None))
    cam = mjmarl.make_batch("picking-2ag-easy", 1, camera="rgb", camera_width=8, camera_height=8)
    with pytest.raises(ValueError, match=r"none \(no camera\).*the env gives \{'rgb'"):
        sb3_ppo.load_sb3_policy(path, cam, strict=False)


@pytest.mark.slow
def test_sb3_ppo_learns_the_camera_preset_above_random(tmp_path):
    """``--algo sb3-ppo`` on picking-2ag-camera-small (obs="sensors": the items are
    seen only through each robot's 16x16 camera) beats random.

    Measured on a 2-core CPU, 49k agent-steps (12 rollouts, ~60 s of training): seed
    0 (this test; one torch thread) 0.297 against random 0.125, seed 1 0.297 against
    0.156; seed 0 reaches 0.63 after 102k agent-steps.  The test asserts
    trained >= 1.3 x random and >= random + 0.05 (as the MAPPO camera test), and
    that the final checkpoint reproduces the final evaluation."""
    cfg = sb3_ppo.SB3PPOConfig(
        total_timesteps=49_152, eval_episodes=32, eval_every=49_152, out_dir=str(tmp_path),
        progress=False, record_episodes=0, video=False, rerun=False,
    )  # fmt: skip
    run = runs.train("sb3-ppo", CAM, cfg)
    res, random = run.result, run.summary["random_team_return"]
    print(f"random {random:.3f}, evals {res.evals}, wall {res.wall_time:.0f} s")
    assert res.final_team_return >= 1.3 * random and res.final_team_return >= random + 0.05
    from mjmarl.evaluate import evaluate

    env = mjmarl.make_batch(CAM, 32)
    policy = sb3_ppo.load_sb3_policy(res.checkpoint, env)
    rets = evaluate(env, policy, 32, seed=EVAL_SEED_OFFSET).returns
    assert rets.mean() == pytest.approx(res.final_team_return)

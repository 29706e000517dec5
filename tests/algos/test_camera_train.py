"""The PPO trainers on camera observations (issue 36): the image encoder's shapes and
parameters, that the policy reads pixels and its gradients reach the convs, a
pixels-only bandit that the learn step solves, and (on the small camera preset)
training, checkpoints and the CLI."""

from __future__ import annotations

import dataclasses
import functools
import json
import runpy
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjmarl.algos.ppo import checkpoint as ckpt
from mjmarl.algos.ppo.args import Args, CNNConfig
from mjmarl.algos.ppo.networks import ObsEncoder, Policy
from mjmarl.algos.ppo.obs import ImageEntry, LidarEntry, ObsLayout
from mjmarl.algos.ppo.state import Setup, init_train_state
from mjmarl.engine import make_batch
from mjmarl.tools import cli

from ..helpers import run_optimised, train_bandit

RGB = ImageEntry("rgb", (16, 16, 3), "uint8", 0.0, 255.0)
DEPTH = ImageEntry("depth", (16, 16, 1), "float32", 0.0, 1.0)
LAYOUT = ObsLayout(5, (RGB, DEPTH))
CNN = CNNConfig(channels=(8, 16), kernel=3, stride=2, features=32)


def _n_params(tree) -> int:
    return sum(int(np.prod(x.shape)) for x in jax.tree.leaves(tree))


def _obs(key, lead, layout=LAYOUT):
    """Random observations of ``layout`` with leading shape ``lead``."""
    ks = jax.random.split(key, 1 + len(layout.images))
    out = {"state": jax.random.normal(ks[0], lead + (layout.state_dim,))}
    for k, e in zip(ks[1:], layout.images, strict=True):
        x = jax.random.uniform(k, lead + e.shape) * e.high
        out[e.name] = x.astype(e.dtype)
    return out


# ------------------------------------------------------------------ the encoder


def test_encoder_shapes_and_parameter_count():
    enc = ObsEncoder(LAYOUT, CNN)
    obs = _obs(jax.random.key(0), (3, 2))  # (B, N) leading axes pass through
    params = enc.init(jax.random.key(1), obs)
    out = enc.apply(params, obs)
    assert out.shape == (3, 2, 5 + 32 + 32)
    np.testing.assert_array_equal(out[..., :5], obs["state"])  # the state comes first
    assert set(params["params"]) == {"cnn_rgb", "cnn_depth"}
    # 16x16 -> 8x8 -> 4x4 (stride 2, SAME): flatten 4 * 4 * 16 = 256, dense to 32
    conv2, dense = 3 * 3 * 8 * 16 + 16, 256 * 32 + 32
    assert _n_params(params["params"]["cnn_rgb"]) == (3 * 3 * 3 * 8 + 8) + conv2 + dense
    assert _n_params(params["params"]["cnn_depth"]) == (3 * 3 * 1 * 8 + 8) + conv2 + dense
    assert (out[..., 5:] >= 0).all()  # ReLU features


def test_state_only_policy_has_no_encoder():
    """Without images the actor is exactly the state MLP it was (same parameter tree)."""
    pol = Policy(False, 2, (32, 32), -0.5, (-1.0, -1.0), (1.0, 1.0))
    params = pol.init(jax.random.key(0), 7)
    assert set(params["params"]) == {"MLP_0", "log_std"}
    with_cam = dataclasses.replace(pol, layout=LAYOUT, cnn=CNN)
    p2 = with_cam.init(jax.random.key(0), 5)
    assert set(p2["params"]) == {"MLP_0", "ObsEncoder_0", "log_std"}
    # the MLP's first layer takes the state and both images' features
    assert p2["params"]["MLP_0"]["Dense_0"]["kernel"].shape == (5 + 32 + 32, 32)


def test_policy_reads_pixels_and_gradients_reach_the_convs():
    pol = Policy(False, 2, (32,), -0.5, (-1.0, -1.0), (1.0, 1.0), layout=LAYOUT, cnn=CNN)
    params = pol.init(jax.random.key(0), 5)
    obs = _obs(jax.random.key(1), (4,))
    other = dict(obs, rgb=255 - obs["rgb"])  # the same state, other pixels
    a, b = pol.mode(params, obs), pol.mode(params, other)
    assert not np.allclose(a, b)  # the action depends on the RGB pixels

    def loss(p):
        return jnp.sum(pol.mode(p, obs) ** 2)

    grads = jax.grad(loss)(params)["params"]["ObsEncoder_0"]
    for name in ("cnn_rgb", "cnn_depth"):
        for layer in ("Conv_0", "Conv_1"):
            assert float(jnp.abs(grads[name][layer]["kernel"]).max()) > 0, (name, layer)


def test_recurrent_actor_encodes_images_before_its_gru():
    pol = Policy(True, 3, (16, 8), layout=LAYOUT, cnn=CNN, recurrent=True)
    params = pol.init(jax.random.key(0), 5)
    obs = _obs(jax.random.key(1), (4, 2))
    carry, reset = jnp.zeros((4, 2, 8)), jnp.ones((4, 2), bool)
    h, logits = pol.step(params, carry, obs, reset)
    assert h.shape == (4, 2, 8) and logits.shape == (4, 2, 3)
    _, other = pol.step(params, carry, dict(obs, depth=1.0 - obs["depth"]), reset)
    assert not np.allclose(logits, other)  # the depth pixels reach the logits


def test_args_validate_the_cnn_options():
    with pytest.raises(ValueError, match="--cnn-channels"):
        Args(cnn_channels=())
    with pytest.raises(ValueError, match="--cnn-stride"):
        Args(cnn_stride=0)
    assert Args(cnn_channels=(4, 8), cnn_features=16).cnn == CNNConfig((4, 8), 3, 2, 16)


def test_groups_with_images_or_the_lidar_encoder_are_refused():
    args = Args(num_envs=2, num_steps=2, num_minibatches=1, total_timesteps=4)

    @dataclasses.dataclass
    class G:
        name: str
        start: int
        stop: int
        obs_dim: int

    groups = (G("a", 0, 1, 5), G("b", 1, 2, 5))
    pol = Policy(True, 3, (8,), -0.5)
    with pytest.raises(ValueError, match="camera observations .* agent groups"):
        Setup.build(args, pol, 2, 5, 4, groups=groups, layout=LAYOUT)
    lidar = ObsLayout(5, lidar=LidarEntry(1, 4, 0, True))
    with pytest.raises(ValueError, match="--lidar-encoder conv .* agent groups"):
        Setup.build(args, pol, 2, 5, 4, groups=groups, layout=lidar)


# ------------------------------------------------------------------ a bandit of pixels


def _bandit_setup(algo: str) -> Setup:
    """Two agents; each sees a 8x8 RGB image that is bright or dark and a state of noise;
    action 1 pays 1 on a bright image, action 0 on a dark one (one-step episodes)."""
    layout = ObsLayout(3, (ImageEntry("rgb", (8, 8, 3), "uint8", 0.0, 255.0),))
    args = Args(
        algo=algo, num_envs=16, num_steps=4, num_minibatches=2, update_epochs=4,
        total_timesteps=16 * 4 * 40, learning_rate=3e-3, hidden=(32,), ent_coef=0.0,
        cnn_channels=(8,), cnn_features=16,
    )  # fmt: skip
    return Setup.build(args, Policy(True, 2, (32,)), 2, 3, 4, layout=layout)


def _bandit_obs(key, lead):
    k1, k2, k3 = jax.random.split(key, 3)
    bright = jax.random.bernoulli(k1, 0.5, lead)
    level = jnp.where(bright, 200.0, 50.0)[..., None, None, None]
    noise = jax.random.uniform(k2, lead + (8, 8, 3), minval=-40.0, maxval=40.0)
    rgb = jnp.clip(level + noise, 0, 255).astype(jnp.uint8)
    return {"state": jax.random.normal(k3, lead + (3,)), "rgb": rgb}, bright


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["mappo", "ippo"])
def test_learn_solves_a_bandit_only_the_pixels_tell(algo):
    """The state is noise: only the CNN can tell which action pays.  A few dozen
    updates take the greedy policy from chance (0.5) to nearly always right."""
    setup = _bandit_setup(algo)
    ts = init_train_state(setup, jax.random.key(0))
    assert ("ObsEncoder_0" in ts.params["critic"]["params"]) == (algo == "ippo")
    assert ts.obs_stats.mean.shape == (3,)  # statistics of the state entry only
    before, after, ts = train_bandit(setup, _bandit_obs)
    assert 0.3 < before < 0.7
    assert after > 0.95, (before, after)
    assert float(ts.obs_stats.count) == 12 * 4 * 16 * 2  # every live sample's state


# ------------------------------------------------------------------ the small camera preset

PRESET = "picking-2ag-camera-small"  # 2 robots, 16x16 RGB, items only in the picture
LEARN = dict(
    num_envs=16, num_steps=32, num_minibatches=2, update_epochs=4, total_timesteps=16 * 32 * 40,
    gamma=0.97, cnn_channels=(8, 16), cnn_features=32, eval_episodes=32,
)  # fmt: skip


@pytest.mark.slow
def test_mappo_learns_the_camera_preset_above_random(tmp_path):
    """MAPPO with the CNN on picking-2ag-camera-small (obs="sensors": the robots see
    the items only through their 16x16 cameras), 20k env steps (40 updates).

    The random policy's team return and the trained one's are measured on the same
    32 evaluation episodes.  Measured on a 2-core CPU: random 0.125, trained 0.28-0.31
    (seed 0; 70 s of training at ~490 env-steps/s; seed 1 in a 16-episode check: 0.25
    against 0.16).  The test asserts trained >= 1.3 x random and >= random + 0.05.
    The child also checks that ``load_policy`` rebuilds the encoder from the
    checkpoint: the same actions as the trained policy's."""
    run_optimised(
        "import numpy as np\n"
        "from mjmarl.algos.common import eval_seed\n"
        "from mjmarl.algos.mappo import Args\n"
        "from mjmarl.algos.ppo.checkpoint import load_policy\n"
        "from mjmarl.engine import make_batch, seed_key\n"
        "from mjmarl.evaluate import RandomPolicy, evaluate\n"
        "from mjmarl.tools.runs import train\n"
        f"args = Args(out_dir={str(tmp_path)!r}, video=False, progress=False, **{LEARN!r})\n"
        f"r = train('mappo', {PRESET!r}, args)\n"
        f"e = make_batch({PRESET!r}, 32)  # the evaluation's episodes, a random policy\n"
        "rand = evaluate(e, RandomPolicy(e, 0), 32, seed=eval_seed(args.seed)).returns\n"
        f"env = make_batch({PRESET!r}, 4)\n"
        "state, obs = env.reset(seed_key(5))\n"
        "a = r.result.policy(0)(state, obs)\n"
        f"b = load_policy({str(tmp_path)!r}, env)(state, obs)\n"
        "assert np.array_equal(a, b), (a, b)\n"
        f"np.savez({str(tmp_path / 'result.npz')!r}, finished=r.finished, "
        "eval_returns=r.eval_returns, env_steps_per_s=r.result.env_steps_per_s, "
        "wall=r.result.wall_time, random=rand)\n"
    )
    result = np.load(tmp_path / "result.npz")
    random, trained = float(result["random"].mean()), float(result["eval_returns"].mean())
    print(
        f"random {random:.3f}, trained {trained:.3f}, {result['wall']:.0f} s, "
        f"{result['env_steps_per_s']:.0f} env-steps/s"
    )
    assert result["finished"] and result["eval_returns"].shape == (1, 32)
    assert trained >= 1.3 * random and trained >= random + 0.05, (trained, random)
    # the checkpoint records the image entries; an env with others is refused clearly
    meta = ckpt.read_meta(tmp_path / ckpt.CHECKPOINT_NAME)
    assert meta["obs_layout"]["images"][0]["name"] == "rgb"
    assert meta["args"]["cnn_channels"] == [8, 16]
    with pytest.raises(ckpt.CheckpointError, match="trained on observations .* rgb"):
        ckpt.load_policy(tmp_path, make_batch(PRESET, 1, camera="depth"))


@pytest.mark.slow
def test_train_mappo_script_and_eval_cli_on_the_camera_preset(tmp_path, capsys, monkeypatch):
    """training/train_mappo.py trains an IPPO run (the critic with its own CNN) on the
    camera preset and ``mjmarl eval --policy RUN`` evaluates its checkpoint."""
    out = tmp_path / "run"
    script = Path(__file__).resolve().parents[2] / "training" / "train_mappo.py"
    argv = [
        PRESET, "--algo", "ippo", "--total-timesteps", "128", "--num-envs", "2",
        "--num-steps", "32", "--num-minibatches", "2", "--update-epochs", "1",
        "--eval-episodes", "2", "--set", "max_steps=10", "--out-dir", str(out),
        "--no-progress", "--no-video", "--cnn-channels", "4,8", "--cnn-features", "8",
    ]  # fmt: skip
    monkeypatch.setattr(sys, "argv", [str(script), *argv])
    with pytest.raises(SystemExit) as done:  # the script's own __main__
        runpy.run_path(str(script), run_name="__main__")
    assert done.value.code == 0
    meta = ckpt.read_meta(out / ckpt.CHECKPOINT_NAME)
    assert meta["algo"] == "ippo" and meta["update"] == 2
    assert meta["args"]["cnn_channels"] == [4, 8] and meta["obs_layout"]["state_dim"] > 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["finished"] and len(summary["eval_team_return_per_seed"]) == 1
    argv = ["eval", PRESET, "--policy", str(out), "--episodes", "2", "--set", "max_steps=10"]
    capsys.readouterr()
    assert cli.main(argv) == 0
    text = capsys.readouterr().out
    assert f"policy {out}, 2 episodes" in text and "return_fraction" in text


def test_several_seeds_of_a_camera_run_on_warp_are_refused_before_the_env_is_built():
    """Warp renders the whole batch in one call (nworld = K x B), which the trainer's vmap
    over K seeds would split: refused by name, without building the env."""
    from mjmarl.algos.ppo.rollout import Runner

    args = Args(algo="mappo", backend="warp", num_seeds=2, num_envs=2, num_steps=4)
    with pytest.raises(ValueError, match="--num-seeds 2 with a camera on --backend warp"):
        Runner("picking-2ag-camera-small", args, {})


@pytest.mark.parametrize("algo, final", [("mappo", False), ("ippo", True), ("cppo-cfb", True)])
def test_only_learners_that_read_the_final_images_ask_the_env_for_them(algo, final):
    """MAPPO's critic bootstraps from the global state: its env renders no final images
    (on warp one render of the batch per step instead of two); IPPO's critic and
    CPPO-CFB's policy at the state reached see the images of ``final_obs``."""
    from mjmarl.algos.ppo.rollout import Runner

    args = Args(algo=algo, num_seeds=1, num_envs=2, num_steps=4, threads=1)
    runner = Runner(PRESET, args, {})
    assert runner.env.final_images is final


@pytest.mark.parametrize("algo", ["ippo", pytest.param("cppo-cfb", marks=pytest.mark.slow)])
def test_the_learn_step_encodes_the_images_a_chunk_of_the_rollout_at_a_time(algo):
    """The passes over the whole rollout (old log probabilities, IPPO's values,
    cppo-cfb's baselines; MAPPO has the first alone) run in chunks of about one
    minibatch (learn.over_steps), so the compiled learn step's temporary memory grows
    with the rollout by the copies of its images the shuffle makes, not by the
    encoder's activations of every sample.  One pass over all samples made it 4.0x
    from T = 16 to 64 at the same minibatch size; chunked 1.5x.  On a GPU (B = 1,024,
    T = 64, 4 agents, 64x64 RGB) that one pass asked XLA for 94 GiB."""
    from mjmarl.algos.ppo.learn import learn, over_steps
    from mjmarl.algos.ppo.rollout import Runner
    from mjmarl.algos.ppo.state import normalized_inputs

    args = Args(algo=algo, num_seeds=1, num_envs=4, num_steps=16, num_minibatches=4, threads=1)
    runner = Runner(PRESET, args, {})
    ts, carry = runner.init()
    _, _, traj16 = runner._rollout_cpu(ts, carry)
    # in chunks (4 of 4 steps) what one pass gives
    one = jax.tree.map(lambda x: x[0], (ts, traj16))
    obs_in = normalized_inputs(runner.setup, one[0].obs_stats, one[1].obs)
    logp = functools.partial(runner.setup.policy.log_prob_entropy, one[0].params["actor"])
    whole = logp(obs_in, one[1].raw_action)
    chunked = over_steps(runner.setup, True, logp, obs_in, one[1].raw_action)
    np.testing.assert_allclose(chunked[0], whole[0], rtol=1e-5, atol=1e-5)
    # the same rollout 4 times over (K, T, ...): T = 64, minibatches of the same size
    traj64 = jax.tree.map(lambda x: np.concatenate([x] * 4, axis=1), traj16)
    temp = {}
    for steps, traj in ((16, traj16), (64, traj64)):
        a = dataclasses.replace(args, num_steps=steps, num_minibatches=steps // 4)
        setup = dataclasses.replace(runner.setup, args=a)
        fn = jax.jit(jax.vmap(functools.partial(learn, setup)))
        temp[steps] = fn.lower(ts, traj, None).compile().memory_analysis().temp_size_in_bytes
    assert temp[64] < 2.5 * temp[16], temp


def test_one_minibatch_still_maps_the_camera_passes_step_by_step():
    """num_minibatches=1 makes one chunk of the whole rollout: over_steps still hands
    ``fn`` one step at a time (cppo-cfb's per-step keys need it; a single pass gave its
    baseline the (T,) key array and the update raised)."""
    from types import SimpleNamespace

    from mjmarl.algos.ppo.learn import over_steps
    from mjmarl.algos.ppo.rollout import Runner

    setup = SimpleNamespace(args=SimpleNamespace(num_minibatches=1))
    seen = []
    out = over_steps(setup, True, lambda x: (seen.append(x.shape), x * 2)[1], jnp.ones((4, 3)))
    assert seen == [(3,)] and out.shape == (4, 3)
    args = Args(algo="cppo-cfb", num_seeds=1, num_envs=2, num_steps=4, num_minibatches=1, threads=1)
    runner = Runner(PRESET, args, {})
    ts, carry = runner.init()
    _, _, metrics = runner.update(ts, carry)
    assert all(np.isfinite(np.asarray(v)).all() for v in metrics.values())

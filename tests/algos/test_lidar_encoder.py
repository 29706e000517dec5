"""The PPO trainers' lidar encoder (issue 36, ``--lidar-encoder conv``): where the
lidar block lies, that circular padding makes the convs follow a rotation of the
fan, that the block skips observation normalisation, a bandit only the lidar
tells, and a short training run whose checkpoint rebuilds the encoder."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjmarl.algos.ppo import checkpoint as ckpt
from mjmarl.algos.ppo import normalize as norm
from mjmarl.algos.ppo.args import Args, CNNConfig
from mjmarl.algos.ppo.networks import LidarCNN, ObsEncoder, Policy
from mjmarl.algos.ppo.obs import LidarEntry, ObsLayout
from mjmarl.algos.ppo.state import (
    Setup,
    init_train_state,
    normalized_inputs,
)
from mjmarl.engine import make_batch, seed_key

from ..helpers import train_bandit

CNN = CNNConfig(lidar_channels=(8, 8), lidar_kernel=3, lidar_stride=2, lidar_features=16)


def test_layout_of_the_lidar_presets_and_a_clear_error_without_one():
    env = make_batch("picking-4ag-lidar", 1)  # own 7 + agent id 4, then 16 ranges, 16 ids
    lay = ObsLayout.for_env(env, lidar=True)
    assert lay.lidar == LidarEntry(start=11, rays=16, n_classes=4, circular=True)
    assert lay.encoded and not lay.has_images and lay.lidar.width == 32
    assert ObsLayout.for_env(env) == ObsLayout(43)  # the mlp encoder: no lidar entry
    assert ObsLayout.from_dict(lay.as_dict(), 43) == lay  # what checkpoints record
    cov = make_batch("coverage-4ag-lidar", 1)  # state slots, then 12 ranges + 12 ids
    d = int(cov.observation_space.shape[0])
    assert ObsLayout.for_env(cov, lidar=True).lidar == LidarEntry(d - 24, 12, 3, True)
    fan = make_batch("picking-4ag-lidar", 1, lidar_fov=120.0, lidar_classes=False)
    assert ObsLayout.for_env(fan, lidar=True).lidar == LidarEntry(11, 16, 0, False)
    with pytest.raises(ValueError, match="--lidar-encoder conv needs a lidar.*lidar_rays"):
        ObsLayout.for_env(make_batch("picking-4ag", 1), lidar=True)


def test_camera_and_lidar_encoders_combine():
    """A camera env with a lidar: the dict's state entry holds the lidar block; the
    encoder gives the other state columns, the lidar features, the image features."""
    from mjmarl.algos.ppo.obs import as_inputs

    env = make_batch("picking-2ag-camera-small", 2, lidar_rays=8, lidar_classes=True)
    lay = ObsLayout.for_env(env, lidar=True)
    assert lay.has_images and lay.lidar == LidarEntry(9, 8, 4, True)
    _, obs = env.reset(seed_key(0))
    enc = ObsEncoder(lay, CNN)
    params = enc.init(jax.random.key(0), as_inputs(obs))
    assert set(params["params"]) == {"lidar_cnn", "cnn_rgb"}
    out = enc.apply(params, as_inputs(obs))
    assert out.shape == (2, 2, 9 + 16 + CNN.features)
    np.testing.assert_array_equal(out[..., :9], obs["state"][..., :9])


def _conv_maps(circular: bool, x):
    net = LidarCNN(CNN, 0, circular)
    params = net.init(jax.random.key(0), x, None)
    _, inter = net.apply(params, x, None, capture_intermediates=True)
    return inter["intermediates"]["Conv_1"]["__call__"][0]  # (M, R / 4, 8)


def test_circular_padding_makes_the_convs_follow_a_rotation_of_the_fan():
    """Rotating a 360-degree scan by 4 rays (the two stride-2 layers' total stride)
    rotates the last conv's feature map by one position, wrap-around included; with
    zero padding (a partial fan) the ends differ."""
    x = jax.random.uniform(jax.random.key(1), (3, 16))
    turned = jnp.roll(x, 4, axis=1)
    a, b = _conv_maps(True, x), _conv_maps(True, turned)
    np.testing.assert_allclose(np.roll(a, 1, axis=1), b, rtol=1e-5, atol=1e-6)
    a, b = _conv_maps(False, x), _conv_maps(False, turned)
    assert not np.allclose(np.roll(a, 1, axis=1), b, atol=1e-4)


def test_the_encoder_replaces_the_block_and_the_policy_reads_the_rays():
    lay = ObsLayout(9, lidar=LidarEntry(start=3, rays=3, n_classes=3, circular=True))
    obs = jnp.concatenate(
        [jax.random.normal(jax.random.key(0), (5, 3)),
         jax.random.uniform(jax.random.key(1), (5, 3)),
         jnp.array([[0.0, 1.0, 2.0]] * 5)], -1,
    )  # fmt: skip
    enc = ObsEncoder(lay, CNN)
    params = enc.init(jax.random.key(2), obs)
    out = enc.apply(params, obs)
    assert out.shape == (5, 3 + 16)  # the other columns, then the lidar features
    np.testing.assert_array_equal(out[:, :3], obs[:, :3])
    # ranges and one-hot classes are the first conv's channels: 1 + 3 in, 8 out
    assert params["params"]["lidar_cnn"]["Conv_0"]["kernel"].shape == (3, 4, 8)

    pol = Policy(False, 2, (16,), -0.5, (-1.0, -1.0), (1.0, 1.0), layout=lay, cnn=CNN)
    p = pol.init(jax.random.key(3), 9)
    closer = obs.at[:, 3:6].multiply(0.2)  # the same state, nearer obstacles
    assert not np.allclose(pol.mode(p, obs), pol.mode(p, closer))
    other = obs.at[:, 6:].set(jnp.array([2.0, 0.0, 1.0]))  # other hit classes
    assert not np.allclose(pol.mode(p, obs), pol.mode(p, other))
    grads = jax.grad(lambda q: jnp.sum(pol.mode(q, obs) ** 2))(p)["params"]
    for layer in ("Conv_0", "Conv_1", "Dense_0"):
        g = grads["ObsEncoder_0"]["lidar_cnn"][layer]["kernel"]
        assert float(jnp.abs(g).max()) > 0, layer


def test_the_lidar_block_skips_normalisation_but_the_rest_does_not():
    lay = ObsLayout(6, lidar=LidarEntry(start=2, rays=2, n_classes=2, circular=False))
    args = Args(algo="ippo", num_envs=2, num_steps=2, num_minibatches=1, total_timesteps=4)
    setup = Setup.build(args, Policy(True, 3, (8,)), 2, 6, 4, layout=lay)
    assert setup.layout == lay and setup.policy.layout == lay
    stats = norm.RunningStats(jnp.full((6,), 3.0), jnp.full((6,), 4.0), jnp.float32(10))
    x = jnp.arange(12, dtype=jnp.float32).reshape(2, 6)
    y = normalized_inputs(setup, stats, x)
    np.testing.assert_allclose(y[:, :2], (x[:, :2] - 3.0) / 2.0, rtol=1e-6)
    np.testing.assert_array_equal(y[:, 2:], x[:, 2:])  # ranges and class ids as they were
    # a centralised critic's input is no observation: all of it is normalised
    np.testing.assert_allclose(
        normalized_inputs(setup, stats, x, obs=False), (x - 3.0) / 2.0, rtol=1e-6
    )
    # without the lidar encoder nothing is special
    plain = Setup.build(args, Policy(True, 3, (8,)), 2, 6, 4, layout=ObsLayout(6))
    assert plain.layout is None
    np.testing.assert_allclose(normalized_inputs(plain, stats, x), (x - 3.0) / 2.0, rtol=1e-6)


def test_args_validate_the_lidar_options():
    with pytest.raises(ValueError, match="--lidar-channels"):
        Args(lidar_channels=(0,))
    with pytest.raises(ValueError, match="--lidar-kernel"):
        Args(lidar_kernel=0)
    cnn = Args(lidar_channels=(4,), lidar_features=8).cnn
    assert (cnn.lidar_channels, cnn.lidar_kernel, cnn.lidar_features) == ((4,), 5, 8)


# ------------------------------------------------------------------ a bandit of rays

RAYS = 8
BANDIT = ObsLayout(2 + RAYS, lidar=LidarEntry(2, RAYS, 0, True))


def _bandit_obs(key, lead):
    """A state of noise, then a scan with one near obstacle (range 0.2) at a random ray,
    the other rays 0.8-1.0; the pay-off: action 1 when the obstacle lies ahead (rays
    2..5 of 8, as a 360-degree fan with ray 4 ahead), action 0 behind."""
    k1, k2, k3 = jax.random.split(key, 3)
    where = jax.random.randint(k1, lead, 0, RAYS)
    far = jax.random.uniform(k2, lead + (RAYS,), minval=0.8, maxval=1.0)
    scan = jnp.where(jax.nn.one_hot(where, RAYS) > 0, 0.2, far)
    state = jax.random.normal(k3, lead + (2,))
    return jnp.concatenate([state, scan], -1), (where >= 2) & (where <= 5)


@pytest.mark.parametrize("algo", ["mappo", "ippo"])
def test_learn_solves_a_bandit_only_the_lidar_tells(algo):
    """Where the near obstacle lies decides which action pays; the state columns are
    noise.  A dozen updates take the greedy policy from chance to nearly always right."""
    args = Args(
        algo=algo, num_envs=16, num_steps=4, num_minibatches=2, update_epochs=4,
        total_timesteps=16 * 4 * 40, learning_rate=3e-3, hidden=(32,), ent_coef=0.0,
        lidar_encoder="conv", lidar_channels=(8,), lidar_kernel=3, lidar_features=16,
    )  # fmt: skip
    setup = Setup.build(args, Policy(True, 2, (32,)), 2, 2 + RAYS, 4, layout=BANDIT)
    ts = init_train_state(setup, jax.random.key(0))
    assert ("ObsEncoder_0" in ts.params["critic"]["params"]) == (algo == "ippo")
    before, after, _ = train_bandit(setup, _bandit_obs)
    assert 0.25 < before < 0.75
    assert after > 0.95, (before, after)


# ------------------------------------------------------------------ a training run


def test_a_conv_run_on_the_lidar_preset_checkpoints_its_encoder(tmp_path):
    """Two updates of MAPPO with ``--lidar-encoder conv`` on picking-4ag-lidar: the
    checkpoint records the lidar entry, ``load_policy`` rebuilds the encoder (the same
    actions), and an env whose lidar block differs (no classes, twice the rays: the
    same width) is refused by name."""
    from mjmarl.algos.mappo import Args as MappoArgs
    from mjmarl.tools.runs import train

    args = MappoArgs(
        out_dir=str(tmp_path), video=False, progress=False, num_envs=2, num_steps=16,
        num_minibatches=2, update_epochs=1, total_timesteps=64, eval_episodes=2,
        lidar_encoder="conv", lidar_channels=(4,), lidar_features=8,
        set=("max_steps=20",),
    )  # fmt: skip
    r = train("mappo", "picking-4ag-lidar", args)
    assert r.finished
    meta = ckpt.read_meta(tmp_path / ckpt.CHECKPOINT_NAME)
    assert meta["obs_layout"]["lidar"] == {"start": 11, "rays": 16, "n_classes": 4,
                                          "circular": True}  # fmt: skip
    assert meta["args"]["lidar_encoder"] == "conv"
    env = make_batch("picking-4ag-lidar", 3, max_steps=20)
    state, obs = env.reset(seed_key(4))
    a = r.result.policy(0)(state, obs)
    b = ckpt.load_policy(tmp_path, env)(state, obs)
    np.testing.assert_array_equal(a, b)
    other = make_batch("picking-4ag-lidar", 1, lidar_rays=32, lidar_classes=False)
    with pytest.raises(ckpt.CheckpointError, match="trained on observations .* lidar 16 rays"):
        ckpt.load_policy(tmp_path, other)
    with pytest.raises(ckpt.CheckpointError, match="observations of size 43"):
        ckpt.load_policy(tmp_path, make_batch("picking-4ag", 1))

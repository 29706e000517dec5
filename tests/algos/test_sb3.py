"""The Stable-Baselines3 adapter (mjmarl.wrappers.sb3) and the sb3-ppo trainer."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import warnings
import zipfile
from pathlib import Path

import jax
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
torch = pytest.importorskip("torch")

from stable_baselines3 import A2C, PPO  # noqa: E402
from stable_baselines3.common import env_checker  # noqa: E402
from stable_baselines3.common.monitor import Monitor  # noqa: E402
from stable_baselines3.common.vec_env import (  # noqa: E402
    VecCheckNan,
    VecEnv,
    VecMonitor,
    VecNormalize,
)

import mjmarl  # noqa: E402
from mjmarl.algos import sb3_ppo  # noqa: E402
from mjmarl.algos.common import EVAL_SEED_OFFSET  # noqa: E402
from mjmarl.tools import cli, runs  # noqa: E402
from mjmarl.viz.record import record  # noqa: E402
from mjmarl.wrappers.sb3 import MjMarlVecEnv  # noqa: E402

from ..conftest import cached_batch  # noqa: E402
from ..helpers import place  # noqa: E402

EASY = "picking-2ag-easy"
ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(autouse=True, scope="module")
def _one_torch_thread():
    """Small MLPs next to MuJoCo's threads: 1 torch thread is much faster on few cores."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def rand_actions(venv, rng):
    """Uniform random actions for every slot of ``venv``."""
    sp = venv.action_space
    if venv.discrete:
        return rng.integers(0, sp.n, (venv.num_envs,))
    return rng.uniform(sp.low, sp.high, (venv.num_envs,) + sp.shape).astype(np.float32)


# ------------------------------------------------------------------ adapter
def test_is_a_vecenv_and_passes_sb3_checks():
    core = cached_batch(EASY, 3)
    venv = MjMarlVecEnv(core, seed=0)
    assert isinstance(venv, VecEnv)
    assert venv.num_envs == 6 and venv.num_batch_envs == 3 and venv.n_agents == 2
    obs_space, act_space = venv.observation_space, venv.action_space
    # the checks of SB3's env_checker that apply to spaces and single observations
    env_checker._check_box_obs(obs_space)
    env_checker._check_non_zero_start(act_space, "action")
    assert not env_checker._check_unsupported_spaces(None, obs_space, act_space)
    checked = VecCheckNan(venv, raise_exception=True)
    obs = checked.reset()
    assert obs.shape == (6, obs_space.shape[0]) and obs.dtype == np.float32
    for o in obs:
        env_checker._check_obs(o, obs_space, "reset")
    assert [i["agent_index"] for i in venv.reset_infos] == [0, 1] * 3
    rng = np.random.default_rng(0)
    terminal = 0
    for _ in range(120):
        obs, rew, done, infos = checked.step(rand_actions(venv, rng))
        assert rew.shape == (6,) and rew.dtype == np.float32
        assert done.shape == (6,) and done.dtype == bool and len(infos) == 6
        for o in obs:
            env_checker._check_obs(o, obs_space, "step")
        for i in np.flatnonzero(done):
            env_checker._check_obs(infos[i]["terminal_observation"], obs_space, "step")
            terminal += 1
    assert terminal >= 6  # every slot crossed the 100-step time limit


def test_discrete_preset_gives_discrete_action_space_and_learns_a_step():
    venv = mjmarl.sb3_vec_env(EASY, 2, seed=1, action_mode="discrete", max_steps=16)
    from gymnasium import spaces

    assert isinstance(venv.action_space, spaces.Discrete) and venv.action_space.n == 6
    model = PPO("MlpPolicy", VecMonitor(venv), n_steps=32, batch_size=64, n_epochs=1, seed=0)
    model.learn(128)
    assert model.num_timesteps >= 128
    obs = venv.reset()
    venv.step(np.zeros((4, 1), np.int64))  # (S, 1) is accepted too
    with pytest.raises(ValueError, match=r"slot 3 \(env 1, agent 1 'robot_1'\) is outside 0..5"):
        venv.step(np.array([0, 1, 2, 6]))
    with pytest.raises(ValueError, match="must be integers"):
        venv.step(np.zeros(4, np.float32))
    assert obs.shape == (4, venv.observation_space.shape[0])


def test_same_actions_same_results_as_batched_core():
    """Obs, rewards, dones and terminal observations equal the core's, across an auto-reset."""
    core = cached_batch(EASY, 3)
    venv = MjMarlVecEnv(core, seed=7)
    obs = venv.reset()
    state, cobs = core.reset(jax.random.PRNGKey(7))
    np.testing.assert_array_equal(obs, np.asarray(cobs).reshape(6, -1))
    rng = np.random.default_rng(3)
    n_done = n_trunc = 0
    for _ in range(130):
        a = rand_actions(venv, rng)
        obs, rew, done, infos = venv.step(a)
        state, cobs, crew, cterm, ctrunc, info = core.step(state, a.reshape(3, 2, -1))
        np.testing.assert_array_equal(obs, np.asarray(cobs).reshape(6, -1))
        np.testing.assert_array_equal(rew, np.asarray(crew).reshape(6))
        env_done = np.asarray(info["done"])
        np.testing.assert_array_equal(done, np.repeat(env_done, 2))
        final = np.asarray(info["final_obs"])
        for s in np.flatnonzero(done):
            b, n = venv.env_agent(s)
            np.testing.assert_array_equal(infos[s]["terminal_observation"], final[b, n])
            trunc = bool(ctrunc[b]) and not bool(cterm[b, n])
            assert infos[s]["TimeLimit.truncated"] is trunc
            assert infos[s]["agent_return"] == pytest.approx(info["episode_return"][b, n])
            assert infos[s]["env_done"] and infos[s]["team_return"] == pytest.approx(
                float(np.asarray(info["episode_return"])[b].sum())
            )
            n_done += 1
            n_trunc += trunc
    assert n_done >= 6 and n_trunc >= 1  # the 100-step limit was crossed


def test_termination_is_not_a_truncation():
    """Collecting every item terminates: done with TimeLimit.truncated False."""
    core = cached_batch(EASY, 3)
    venv = MjMarlVecEnv(core, seed=0)
    venv.reset()
    venv.state = place(
        core,
        venv.state,
        robots=[(-0.5, 0.0, 0.0), (0.5, 0.0, 0.0)],
        items=[(-0.5, 0.3), (0.5, 0.3)],
    )
    a = np.zeros((6, 3), np.float32)
    a[:2, 2] = 1.0  # env 0's robots pick
    obs, rew, done, infos = venv.step(a)
    assert done.tolist() == [True, True, False, False, False, False]
    assert [i["TimeLimit.truncated"] for i in infos[:2]] == [False, False]
    assert rew[:2].sum() == pytest.approx(1.0)
    assert [i["agent_return"] for i in infos[:2]] == pytest.approx([0.5, 0.5])
    assert not np.array_equal(obs[:2], np.stack([i["terminal_observation"] for i in infos[:2]]))


def _kill(venv, env_index, agent):
    """Move hazard 0 of env ``env_index`` under drone ``agent`` (it dies next step)."""
    st = venv.state
    gs = np.asarray(st.global_state)
    hz = np.array(st.task.hazard_xy)
    hz[env_index, 0] = gs[env_index, 5 * agent : 5 * agent + 2]  # drone x, y (global state)
    venv.state = st._replace(task=st.task._replace(hazard_xy=hz))


def test_dead_agent_convention_and_vecmonitor_bookkeeping():
    core = cached_batch("coverage-4ag", 2, n_hazards=1, max_steps=12)
    venv = MjMarlVecEnv(core, seed=5)
    mon = VecMonitor(venv)
    mon.reset()
    zeros = np.zeros((8, 2), np.float32)
    mon.step(zeros)
    mon.step(zeros)
    _kill(venv, 1, 2)  # slot 6
    obs, rew, done, infos = mon.step(zeros)  # step 3: drone 2 of env 1 dies
    assert done.tolist() == [False] * 6 + [True, False]
    assert infos[6]["TimeLimit.truncated"] is False and infos[6]["alive"] is False
    assert rew[6] == pytest.approx(-1.0)  # death_penalty
    np.testing.assert_array_equal(infos[6]["terminal_observation"], 0.0)  # a dead drone's obs
    death_return = infos[6]["agent_return"]  # covers before the death count too
    assert infos[6]["episode"]["r"] == pytest.approx(death_return)
    assert infos[6]["episode"]["l"] == 3
    assert venv.get_attr("alive", [6]) == [False] and venv.alive[1, 2] == np.False_
    # dead: zero obs and reward, no done; its actions are ignored (but still validated)
    np.testing.assert_array_equal(obs[6], 0.0)
    saved = venv.state
    wild = zeros.copy()
    wild[6] = [1.0, -1.0]
    o1, r1, d1, _ = venv.step(wild)
    after_wild = venv.state
    venv.state = saved
    o2, r2, d2, _ = mon.step(zeros)  # step 4, seen by VecMonitor
    np.testing.assert_array_equal(o1, o2)
    np.testing.assert_array_equal(r1, r2)
    np.testing.assert_array_equal(np.asarray(after_wild.phys), np.asarray(venv.state.phys))
    assert not d1[6] and r1[6] == 0.0 and (o1[6] == 0).all()
    bad = zeros.copy()
    bad[6, 0] = np.nan
    with pytest.raises(ValueError, match=r"slot 6 \(env 1, agent 2 'drone_2'\) is not finite"):
        venv.step_async(bad)
    # run to the time limit (12 steps): the live slots truncate, the dead one reports no done
    ep = {}
    for t in range(5, 13):
        obs, rew, done, infos = mon.step(zeros)
        assert rew[6] == 0.0
        for s in np.flatnonzero(done):
            ep[s] = infos[s]["episode"]
        if t < 12:
            assert not done.any() and (obs[6] == 0).all()
    assert done.tolist() == [True] * 6 + [False, True]
    assert all(infos[s]["TimeLimit.truncated"] for s in np.flatnonzero(done))
    assert infos[6]["env_done"] and "terminal_observation" not in infos[6]
    assert infos[6]["alive"] and (obs[6] != 0).any()  # alive again in the new episode
    assert all(ep[s]["l"] == 12 for s in ep)
    # the env's team return counts the dead drone's return once
    team = infos[4]["team_return"]
    assert team == pytest.approx(sum(infos[s]["agent_return"] for s in (4, 5, 7)) + death_return)
    # the dead steps are counted into slot 6's next VecMonitor episode (documented)
    assert mon.episode_lengths[6] == 9 and mon.episode_returns[6] == 0.0


def test_seeding_reproduces_and_honours_seed():
    core = cached_batch(EASY, 3)

    def run(venv, seed=None, steps=100):
        if seed is not None:
            venv.seed(seed)
        out = [venv.reset()]
        rng = np.random.default_rng(0)
        for _ in range(steps):
            out.append(venv.step(rand_actions(venv, rng))[0])
        return np.stack(out)

    a = run(MjMarlVecEnv(core, seed=11))
    b = run(MjMarlVecEnv(core, seed=11))
    np.testing.assert_array_equal(a, b)
    c = MjMarlVecEnv(core, seed=3)
    assert not np.array_equal(run(c, steps=0)[0], a[0])
    assert c.seed(11) == [11] * 6
    np.testing.assert_array_equal(run(c), a)
    assert c.reset_infos[0]["seed"] == 11
    # a reset without a new seed draws the next one from the env's own generator
    d, e = MjMarlVecEnv(core, seed=11), MjMarlVecEnv(core, seed=11)
    d.reset(), e.reset()
    np.testing.assert_array_equal(d.reset(), e.reset())
    assert not np.array_equal(d.reset(), a[0])
    # SB3 models seed the env they are built on
    f = MjMarlVecEnv(core, seed=0)
    PPO("MlpPolicy", f, n_steps=8, batch_size=8, seed=11)
    np.testing.assert_array_equal(f.reset(), a[0])
    with pytest.raises(ValueError, match="seed must be an int"):
        MjMarlVecEnv(core, seed=1.5)


def test_bad_actions_raise_naming_the_slot():
    core = cached_batch(EASY, 3)
    venv = MjMarlVecEnv(core)
    with pytest.raises(ValueError, match="call reset"):
        venv.step_async(np.zeros((6, 3), np.float32))
    venv.reset()
    with pytest.raises(ValueError, match=r"shape \(num_slots, act_dim\) = \(6, 3\)"):
        venv.step_async(np.zeros((3, 2, 3), np.float32))
    a = np.zeros((6, 3), np.float32)
    a[5, 1] = np.inf
    with pytest.raises(ValueError, match=r"slot 5 \(env 2, agent 1 'robot_1'\).*channel 1"):
        venv.step_async(a)
    with pytest.raises(ValueError, match="real numeric"):
        venv.step_async(np.full((6, 3), "x"))
    with pytest.raises(ValueError, match="without a pending"):
        venv.step_wait()
    venv.step(np.full((6, 3), 50.0))  # out-of-box values are clipped by the core
    with pytest.raises(ValueError, match="render_mode"):
        MjMarlVecEnv(core, render_mode="human")
    with pytest.raises(ValueError, match="num_envs=2"):
        MjMarlVecEnv(core, 2)
    with pytest.raises(ValueError, match="n_itemz"):
        mjmarl.sb3_vec_env(EASY, 1, n_itemz=3)


def test_attributes_methods_and_wrapping():
    core = cached_batch(EASY, 3)
    venv = MjMarlVecEnv(core, seed=0)
    venv.reset()
    assert venv.get_attr("agent") == ["robot_0", "robot_1"] * 3
    assert venv.get_attr("env_index", [4, 5]) == [2, 2]
    assert venv.get_attr("agent_index", 3) == [1]
    assert venv.get_attr("render_mode") == [None] * 6
    assert venv.get_attr("n_agents", [0]) == [2]  # from the shared BatchEnv
    assert venv.has_attr("task") and not venv.has_attr("no_such_thing")
    with pytest.raises(AttributeError, match="no attribute 'no_such_thing'"):
        venv.get_attr("no_such_thing")
    venv.set_attr("difficulty", 0.5, [1, 2])
    assert venv.get_attr("difficulty", [1, 2]) == [0.5, 0.5]
    assert not venv.has_attr("difficulty")  # slot 0 has none
    with pytest.raises(AttributeError, match="read-only"):
        venv.set_attr("agent_index", 3)
    gs = venv.env_method("global_state", indices=[0, 5])
    np.testing.assert_array_equal(gs[0], venv.global_state()[0])
    np.testing.assert_array_equal(gs[1], venv.global_state()[2])
    assert venv.env_is_wrapped(Monitor) == [False] * 6
    assert venv.env_is_wrapped(Monitor, indices=[1]) == [False]
    with pytest.raises(IndexError, match="outside 0..5"):
        venv.get_attr("agent", [6])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no "already wrapped with a Monitor" warning
        VecMonitor(venv)


def test_render_tiles_one_frame_per_env():
    core = cached_batch(EASY, 3)
    venv = MjMarlVecEnv(core, render_mode="rgb_array", render_size=(32, 24))
    assert venv.render_mode == "rgb_array"
    assert "rgb_array" in venv.metadata["render_modes"]
    venv.reset()
    img = venv.render()
    assert img.shape == (2 * 24, 2 * 32, 3) and img.dtype == np.uint8 and img.any()
    frames = venv.get_images()
    assert len(frames) == 6 and frames[0] is frames[1] and frames[0].shape == (24, 32, 3)
    assert venv.env_method("render", indices=[4])[0] is frames[4]
    with pytest.raises(ValueError, match="rgb_array"):
        venv.render("human")
    venv.close()


def test_ppo_and_a2c_learn_under_vecmonitor_and_vecnormalize():
    core = cached_batch(EASY, 2, max_steps=20)
    for algo in (PPO, A2C):
        venv = VecNormalize(VecMonitor(MjMarlVecEnv(core, seed=0)), gamma=0.99)
        kw = {"n_steps": 32, "batch_size": 64, "n_epochs": 2} if algo is PPO else {"n_steps": 8}
        model = algo("MlpPolicy", venv, seed=0, device="cpu", **kw)
        model.learn(512)
        assert model.num_timesteps >= 512
        assert len(model.ep_info_buffer) >= 4
        assert all(1 <= e["l"] <= 20 for e in model.ep_info_buffer)
        assert venv.obs_rms.count > 100
        venv.close()


# ---------------------------------------------------------------- checkpoints
@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A briefly trained PPO + VecNormalize on picking-2ag-easy, saved as a checkpoint."""
    core = cached_batch(EASY, 3)
    vn = VecNormalize(VecMonitor(MjMarlVecEnv(core, seed=0)))
    model = PPO("MlpPolicy", vn, n_steps=32, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(256)
    path = tmp_path_factory.mktemp("ckpt") / "model.zip"
    norm = sb3_ppo.ObsNorm.from_vecnormalize(vn)
    sb3_ppo.save_checkpoint(model, path, sb3_ppo.checkpoint_meta(model, core, EASY, {}, norm))
    return model, vn, path


def test_checkpoint_roundtrip_gives_identical_actions(trained):
    model, vn, path = trained
    core = cached_batch(EASY, 3)
    live = sb3_ppo.SB3Policy(model, vn)
    loaded = sb3_ppo.load_sb3_policy(path, core)
    state, obs = core.reset(jax.random.PRNGKey(4))
    for _ in range(20):
        a = live(state, obs)
        np.testing.assert_array_equal(loaded(state, obs), a)
        assert a.shape == core.action_shape and a.dtype == np.float32
        state, obs, *_ = core.step(state, a)
    meta = json.loads(path.with_suffix(".json").read_text())
    with zipfile.ZipFile(path) as zf:
        assert json.loads(zf.read(sb3_ppo.META_NAME)) == meta
    assert meta["preset"] == EASY and meta["obs_shape"] == [core.observation_space.shape[0]]
    assert set(meta["versions"]) >= {"mjmarl", "mujoco", "stable_baselines3", "torch"}
    assert not list(path.parent.glob(".*tmp*"))  # no temporaries left behind
    # the record/eval entry point takes the callable
    res = record(EASY, loaded, 1, rerun=path.parent / "r.rrd", progress=False, max_steps=10)
    assert 1 <= res.steps <= 10 and res.episode_returns.shape == (1, 2)


def test_bad_checkpoints_raise_clear_errors(trained, tmp_path):
    model, vn, path = trained
    core = cached_batch(EASY, 3)
    data = path.read_bytes()
    cut = tmp_path / "cut.zip"
    for keep in (0.1, 0.5, 0.9, 0.999):  # (a cut may expose the torch zip nested inside)
        cut.write_bytes(data[: int(len(data) * keep)])
        with pytest.raises(ValueError, match="truncated"):
            sb3_ppo.load_sb3_policy(cut, core)
    junk = tmp_path / "junk.zip"
    junk.write_bytes(b"not a checkpoint at all")
    with pytest.raises(ValueError, match="truncated or not a zip"):
        sb3_ppo.load_sb3_policy(junk, core)
    foreign = tmp_path / "plain_sb3.zip"
    model.save(foreign)
    with pytest.raises(ValueError, match="SB3 model zip without mjmarl.json"):
        sb3_ppo.load_sb3_policy(foreign, core)
    with pytest.raises(ValueError, match="no such checkpoint"):
        sb3_ppo.load_sb3_policy(tmp_path / "missing.zip", core)
    with pytest.raises(ValueError, match=r"observations of shape \(23,\)"):
        sb3_ppo.load_sb3_policy(path, cached_batch("picking-4ag", 1))
    other = cached_batch(EASY, 1, pick_radius=0.6)
    with pytest.raises(ValueError, match=r"different task config: pick_radius"):
        sb3_ppo.load_sb3_policy(path, other)
    sb3_ppo.load_sb3_policy(path, other, strict=False)
    sb3_ppo.load_sb3_policy(path, cached_batch(EASY, 2, max_steps=20))  # tolerated
    with pytest.raises(ValueError, match="trained on preset 'picking-2ag-easy', not 'x'"):
        sb3_ppo.load_sb3_policy(path, core, preset="x")


# --------------------------------------------------------------- the trainer
@pytest.mark.slow
def test_main_writes_metrics_checkpoints_and_recordings(tmp_path):
    out = tmp_path / "run"
    argv = [
        "--total-timesteps", "1024", "--num-envs", "4", "--n-steps", "32",
        "--eval-episodes", "2", "--eval-every", "512", "--out-dir", str(out),
        "--no-progress", "--record-episodes", "1", "--set", "max_steps=16",
        "--net-arch", "32,32",
    ]  # fmt: skip
    assert runs.main("sb3-ppo", EASY, argv) == 0
    for name in ("metrics.jsonl", "metrics.rrd", "summary.json", "policy.mp4", "eval.rrd"):
        assert (out / name).stat().st_size > 0, name
    for name in ("checkpoint", "best"):
        assert zipfile.is_zipfile(out / f"{name}.zip") and (out / f"{name}.json").is_file()
    lines = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert "baseline/random_team_return" in lines[0] and lines[0]["step"] == 0
    evals = [x for x in lines if "eval/team_return" in x]
    assert [x["step"] for x in evals] == [512, 1024]
    assert "train/value_loss" in evals[-1]
    run = json.loads((out / "summary.json").read_text())
    assert run["overrides"] == {"max_steps": 16} and run["args"]["net_arch"] == [32, 32]
    assert run["algo"] == "sb3-ppo" and run["checkpoint"] == "checkpoint.zip"
    assert run["eval_team_return_per_seed"] == [pytest.approx(evals[-1]["eval/team_return"])]
    env = mjmarl.make_batch(EASY, 1, max_steps=16)
    policy = sb3_ppo.load_sb3_policy(out / "checkpoint.zip", env)
    assert policy.model.policy.mlp_extractor.policy_net[0].out_features == 32
    # the run folder drives `mjmarl eval` and `mjmarl record`, as a MAPPO run's does
    ev = ["eval", EASY, "--policy", str(out), "--episodes", "2", "--set", "max_steps=16"]
    assert cli.main(ev) == 0
    rec = ["record", EASY, "--policy", str(out), "--set", "max_steps=5", "--quiet"]
    assert cli.main([*rec, "--rerun", str(tmp_path / "r.rrd")]) == 0


@pytest.mark.slow
def test_a_mixed_team_trains_one_policy_over_the_padded_spaces(tmp_path):
    """scout-pick-1d2r (2 robots, 1 drone): every agent is a slot of the padded
    spaces, and the run folder evaluates like any other."""
    out = tmp_path / "run"
    argv = [
        "--total-timesteps", "384", "--num-envs", "2", "--n-steps", "32",
        "--eval-episodes", "1", "--out-dir", str(out), "--no-progress", "--no-video",
        "--no-rerun", "--record-episodes", "0", "--set", "max_steps=16",
    ]  # fmt: skip
    assert runs.main("sb3-ppo", "scout-pick-1d2r", argv) == 0
    env = mjmarl.make_batch("scout-pick-1d2r", 1, max_steps=16)
    policy = sb3_ppo.load_sb3_policy(out / "checkpoint.zip", env)
    assert policy.model.observation_space.shape == (env.task.obs_dim,)
    assert policy.model.action_space.shape == (env.task.act_dim,)
    assert json.loads((out / "summary.json").read_text())["slots"] == 2 * 3
    ev = ["eval", "scout-pick-1d2r", "--policy", str(out), "--episodes", "1"]
    assert cli.main([*ev, "--set", "max_steps=16"]) == 0


@pytest.mark.slow
def test_shaped_training_is_evaluated_and_loaded_without_shaping(tmp_path):
    out = tmp_path / "run"
    argv = [
        "--total-timesteps", "256", "--num-envs", "2", "--n-steps", "32",
        "--eval-episodes", "2", "--eval-every", "256", "--out", str(out),
        "--no-progress", "--record-episodes", "0", "--set", "max_steps=16",
        "--set", "shaping=5.0", "--net-arch", "16,16",
    ]  # fmt: skip
    assert runs.main("sb3-ppo", "delivery-tiny-2ag", argv) == 0
    lines = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    evals = [x["eval/team_return"] for x in lines if "eval/team_return" in x]
    rand = lines[0]["baseline/random_team_return"]
    # deliveries only: whole numbers per episode (a shaped return would not be)
    assert evals and all(float(2 * v).is_integer() for v in [*evals, rand])
    # the checkpoint drives the unshaped task (shaping is a tolerated difference)
    env = mjmarl.make_batch("delivery-tiny-2ag", 2, max_steps=16)
    policy = sb3_ppo.load_sb3_policy(out / "checkpoint.zip", env)
    from mjmarl.evaluate import evaluate

    res = evaluate(env, policy, 2, seed=EVAL_SEED_OFFSET)
    assert res.mean_return == pytest.approx(evals[-1])


def test_missing_sb3_names_the_extra_to_install(monkeypatch, capsys, tmp_path):
    from mjmarl.wrappers.sb3 import require_sb3

    monkeypatch.setitem(sys.modules, "stable_baselines3", None)  # import fails
    with pytest.raises(ImportError, match=r"MjMarlVecEnv needs stable-baselines3.*mjmarl\[sb3\]"):
        require_sb3("MjMarlVecEnv")
    assert runs.main("sb3-ppo", EASY, ["--out-dir", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert "sb3-ppo needs stable-baselines3 and torch" in err and "pip install -e '.[sb3]'" in err
    assert not (tmp_path / "run").exists()


def test_main_help_and_errors(capsys, tmp_path):
    assert runs.main("sb3-ppo", EASY, ["-h"]) == 0
    text = capsys.readouterr().out
    assert "mjmarl train picking-2ag-easy --algo sb3-ppo" in text
    assert "--total-timesteps" in text and "--ent-coef" in text and "--no-normalize-obs" in text
    # the output flag and default directory are named as mappo/ippo name theirs
    assert "--out-dir DIR" in text
    assert "runs/sb3-ppo-picking-2ag-easy-seed<seed>" in "".join(text.split())
    assert runs.main("sb3-ppo", "no-such-preset", []) == 2
    assert "unknown preset" in capsys.readouterr().err
    assert runs.main("sb3-ppo", EASY, ["--set", "n_itemz=1", "--out", str(tmp_path / "x")]) == 2
    assert "n_itemz" in capsys.readouterr().err
    assert runs.main("sb3-ppo", EASY, ["--gamma", "2", "--out", str(tmp_path / "y")]) == 2
    assert "gamma" in capsys.readouterr().err
    assert runs.main("sb3-ppo", EASY, ["--net-arch", "a,b"]) == 2
    assert "--net-arch" in capsys.readouterr().err
    assert sb3_ppo.default_config("coverage-4ag").net_arch == (128, 128)


def test_training_script_is_a_thin_wrapper():
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    script = ROOT / "training" / "train_sb3_ppo.py"
    r = subprocess.run(
        [sys.executable, str(script), EASY, "-h"], capture_output=True, text=True, env=env
    )
    assert r.returncode == 0 and "--total-timesteps" in r.stdout, r.stderr


@pytest.mark.slow
def test_shared_ppo_learns_picking_2ag_easy(tmp_path):
    """Shared PPO clearly beats random on picking-2ag-easy in 300k agent-steps.

    Measured with this trainer (2-core CPU, seeds 0-5, 32 fixed eval episodes):
    random team return 0.09-0.19; trained 0.72-0.98 after 303k agent-steps
    (0.31-0.58 at 100k), 50-80 s of training.  Seed 0 (this test, deterministic
    on one torch thread) gives 0.953 vs random 0.125.  The test asks for at
    least half the maximum (1.0) and at least 3x random.
    """
    cfg = sb3_ppo.SB3PPOConfig(
        total_timesteps=300_000, eval_episodes=32, eval_every=100_000, out_dir=str(tmp_path),
        progress=False, record_episodes=0,
    )  # fmt: skip
    run = runs.train("sb3-ppo", EASY, cfg)
    res, random = run.result, run.summary["random_team_return"]
    print(f"random {random:.3f}, evals {res.evals}, wall {res.wall_time:.0f} s")
    assert res.final_team_return >= 0.5
    assert res.final_team_return >= 3 * random
    # the final checkpoint reproduces the final evaluation
    from mjmarl.evaluate import evaluate

    env = mjmarl.make_batch(EASY, 32)
    policy = sb3_ppo.load_sb3_policy(res.checkpoint, env)
    rets = evaluate(env, policy, 32, seed=EVAL_SEED_OFFSET).returns
    assert rets.mean() == pytest.approx(res.final_team_return)

"""Pieces of the JAX PPO trainers: GAE, normalisation, the loss's death masking,
checkpoints, resuming, argument parsing."""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjmarl.algos.mappo import (
    Args,
    GreedyPolicy,
    Runner,
    Setup,
    field_docs,
    parse_args,
)
from mjmarl.algos.ppo import normalize as norm
from mjmarl.algos.ppo.checkpoint import CHECKPOINT_NAME, CheckpointError, load_policy
from mjmarl.algos.ppo.gae import gae
from mjmarl.algos.ppo.losses import LossConfig, Minibatch, ppo_loss
from mjmarl.algos.ppo.networks import Critic, Policy
from mjmarl.engine import make_batch
from mjmarl.tools import runs

from ..helpers import assert_trees_equal

PRESET = "picking-2ag-easy"


def train(preset, args, given=None):
    """A MAPPO / IPPO run and its run folder (:func:`mjmarl.tools.runs.train`)."""
    return runs.train(args.algo, preset, args, given)


TINY = dict(
    total_timesteps=2 * 8 * 16,
    num_envs=8,
    num_steps=16,
    num_minibatches=2,
    update_epochs=2,
    eval_episodes=4,
    video=False,
    progress=False,
    set=("max_steps=12",),
)


# ------------------------------------------------------------------------------ GAE


def test_gae_hand_computed_truncation_vs_termination():
    # one agent, 3 steps, gamma = 0.5, lambda = 0.5
    r = jnp.array([1.0, 2.0, 3.0])
    v = jnp.array([0.5, 1.0, 2.0])
    nv = jnp.array([1.0, 4.0, 8.0])  # V(final_obs) of each step; step 1 ends its episode
    no = jnp.zeros(3, bool)
    end1 = jnp.array([False, True, False])
    # step 1 truncated: it bootstraps with V(final_obs) = 4, and the trace is cut after it
    adv, ret = gae(r, v, nv, no, end1, 0.5, 0.5)
    d2 = 3 + 0.5 * 8 - 2  # 5
    d1 = 2 + 0.5 * 4 - 1  # 3
    d0 = 1 + 0.5 * 1 - 0.5  # 1
    expect = np.array([d0 + 0.25 * d1, d1, d2])  # [1.75, 3, 5]
    np.testing.assert_allclose(adv, expect, rtol=1e-6)
    np.testing.assert_allclose(ret, expect + np.asarray(v), rtol=1e-6)
    # step 1 terminated: it bootstraps with 0 instead
    adv_t, _ = gae(r, v, nv, end1, end1, 0.5, 0.5)
    d1t = 2 - 1.0  # 1
    np.testing.assert_allclose(adv_t, [d0 + 0.25 * d1t, d1t, d2], rtol=1e-6)


def _gae_reference(r, v, nv, term, end, gamma, lam):
    """The slow loop: one agent at a time, backwards."""
    r, v, nv = (np.asarray(x, np.float64) for x in (r, v, nv))
    term, end = np.asarray(term, bool), np.asarray(end, bool)
    adv = np.zeros_like(v)
    for idx in np.ndindex(v.shape[1:]):
        last = 0.0
        for t in reversed(range(v.shape[0])):
            i = (t,) + idx
            delta = r[i] + gamma * (0.0 if term[i] else nv[i]) - v[i]
            last = delta + gamma * lam * (0.0 if end[i] else last)
            adv[i] = last
    return adv, adv + v


def test_scan_gae_equals_reference_loop():
    rng = np.random.default_rng(0)
    shape = (37, 5, 3)  # T, B, N
    r, v, nv = (rng.normal(size=shape).astype(np.float32) for _ in range(3))
    term = rng.random(shape) < 0.05
    end = term | (rng.random(shape[:2]) < 0.05)[..., None]
    adv, ret = gae(jnp.asarray(r), jnp.asarray(v), jnp.asarray(nv), term, end, 0.97, 0.9)
    ref_adv, ref_ret = _gae_reference(r, v, nv, term, end, 0.97, 0.9)
    np.testing.assert_allclose(adv, ref_adv, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(ret, ref_ret, rtol=1e-4, atol=1e-5)


# -------------------------------------------------------------------- normalisation


def test_value_normalisation_round_trip_and_running_stats():
    rng = np.random.default_rng(1)
    batches = [rng.normal(3.0, 5.0, size=(16, 4)).astype(np.float32) for _ in range(5)]
    masks = [rng.random((16, 4)) < 0.7 for _ in batches]
    stats = norm.init(())
    for x, m in zip(batches, masks, strict=True):
        stats = norm.update(stats, jnp.asarray(x), jnp.asarray(m))
    seen = np.concatenate([x[m] for x, m in zip(batches, masks, strict=True)])
    assert float(stats.count) == seen.size
    np.testing.assert_allclose(stats.mean, seen.mean(), rtol=1e-5)
    np.testing.assert_allclose(stats.var, seen.var(), rtol=1e-4)
    y = norm.normalize(stats, jnp.asarray(batches[0]))
    np.testing.assert_allclose(norm.denormalize(stats, y), batches[0], rtol=1e-5, atol=1e-5)
    assert abs(float(jnp.mean(norm.normalize(stats, jnp.asarray(seen))))) < 1e-4
    # an all-masked batch changes nothing; feature-wise stats work the same way
    same = norm.update(stats, jnp.asarray(batches[0]), jnp.zeros((16, 4), bool))
    assert all(np.array_equal(a, b) for a, b in zip(same, stats, strict=True))
    fstats = norm.update(norm.init((4,)), jnp.asarray(batches[0]))
    np.testing.assert_allclose(fstats.var, batches[0].var(0), rtol=1e-4)


# ------------------------------------------------------------------ death masking


@pytest.mark.parametrize("discrete", [False, True])
@pytest.mark.slow
def test_dead_agents_have_no_gradient_in_the_loss(discrete):
    m, d, c, a = 12, 5, 7, 3
    rng = np.random.default_rng(2)
    if discrete:
        policy = Policy(True, 6, (16,))
        raw = jnp.asarray(rng.integers(0, 6, m), jnp.int32)
    else:
        policy = Policy(False, a, (16,), -0.5, (-1.0,) * a, (1.0,) * a)
        raw = jnp.asarray(rng.normal(size=(m, a)), jnp.float32)
    critic = Critic((16,))
    params = {
        "actor": policy.init(jax.random.PRNGKey(0), d),
        "critic": critic.init(jax.random.PRNGKey(1), jnp.zeros((1, c))),
    }
    mask = jnp.asarray(np.arange(m) % 3 != 0)  # every third sample is a dead agent

    def f32(*shape):
        return jnp.asarray(rng.normal(size=shape), jnp.float32)

    batch = Minibatch(f32(m, d), f32(m, c), raw, f32(m), f32(m), f32(m), f32(m), mask)
    cfg = LossConfig(ent_coef=0.01)

    def loss_of(float_fields):
        b = batch._replace(**float_fields)
        return ppo_loss(params, b, policy, critic, cfg)[0]

    floats = {k: getattr(batch, k) for k in ("obs", "critic_in", "old_logp", "old_value")}
    floats |= {k: getattr(batch, k) for k in ("target", "advantage")}
    if not discrete:
        floats["raw_action"] = batch.raw_action
    grads = jax.jit(jax.grad(loss_of))(floats)
    dead = ~np.asarray(mask)
    for name, g in grads.items():
        g = np.asarray(g)
        assert np.all(g[dead] == 0.0), name
        assert np.any(g[~dead] != 0.0), name
    # garbage in the dead samples changes neither the loss nor the parameter gradient
    junk = {k: jnp.where(jnp.asarray(dead).reshape((-1,) + (1,) * (v.ndim - 1)), 1e3, v)
            for k, v in floats.items()}  # fmt: skip

    def param_grad(fields):
        b = batch._replace(**fields)
        return jax.grad(lambda p: ppo_loss(p, b, policy, critic, cfg)[0])(params)

    np.testing.assert_allclose(jax.jit(loss_of)(junk), jax.jit(loss_of)(floats), rtol=1e-6)
    param_grad = jax.jit(param_grad)
    for x, y in zip(
        jax.tree.leaves(param_grad(junk)), jax.tree.leaves(param_grad(floats)), strict=True
    ):
        np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-7)


@pytest.mark.slow
def test_rollout_death_mask_follows_terminations():
    """Coverage drones killed by hazards are masked from the step after death to the reset."""
    args = Args(num_envs=8, num_steps=48, total_timesteps=8 * 48, init_log_std=1.0)
    # many big hazards, a small arena and wide random moves: drones die within a few steps
    overrides = {"max_steps": 40, "n_hazards": 6, "hazard_radius": 0.33, "arena_size": (3.0, 3.0)}
    runner = Runner("coverage-4ag", args, overrides)
    ts, carry = runner.init()
    _, _, traj = runner._rollout_cpu(ts, carry)
    term = np.asarray(traj.terminated)[0]  # (T, B, N)
    done = np.asarray(traj.done)[0]  # (T, B)
    alive = np.asarray(traj.alive)[0]
    expect = np.ones_like(alive)
    dead = np.zeros(alive.shape[1:], bool)
    for t in range(alive.shape[0]):
        expect[t] = ~dead
        dead = term[t] & ~done[t][:, None]
    np.testing.assert_array_equal(alive, expect)
    assert (~alive).sum() > 50, "too few drone deaths to test the mask"
    assert (term & ~done[..., None]).any() and done.any()  # deaths mid-episode, and resets
    # the learn step accepts the masked rollout and reports the live fraction
    _, metrics = runner._learn(ts, traj)
    np.testing.assert_allclose(metrics["charts/alive_frac"][0], alive.mean(), rtol=1e-6)


# --------------------------------------------------------------------- checkpoints


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("tiny") / "run"
    return train(PRESET, Args(out_dir=str(out), **TINY))


@pytest.mark.slow
def test_checkpoint_load_gives_identical_actions(tiny_run):
    env = make_batch(PRESET, 4, max_steps=12)
    state, obs = env.reset(jax.random.PRNGKey(3))
    one = jax.tree.map(lambda x: x[0], tiny_run.result.train_state)
    setup = Setup.make(Args(**TINY), env)
    direct = GreedyPolicy(setup, one.params["actor"], one.obs_stats, env.action_dtype)
    loaded = load_policy(tiny_run.out_dir, env)
    for _ in range(5):
        a, b = direct(state, obs), loaded(state, obs)
        assert a.dtype == np.float32 and a.shape == env.action_shape
        np.testing.assert_array_equal(a, b)
        state, obs, *_ = env.step(state, a)
    # the file itself works too, and through mjmarl.policies (--policy CKPT or RUN_DIR)
    from mjmarl.policies import make_policy

    pol = make_policy(str(tiny_run.checkpoint), env)
    np.testing.assert_array_equal(pol(state, obs), direct(state, obs))
    pol = make_policy(str(tiny_run.out_dir), env)
    np.testing.assert_array_equal(pol(state, obs), direct(state, obs))


@pytest.mark.slow
def test_checkpoint_bad_files_are_clear_errors(tiny_run, tmp_path):
    env = make_batch(PRESET, 1, max_steps=12)
    data = tiny_run.checkpoint.read_bytes()
    cut = tmp_path / "cut.msgpack"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="truncated"):
        load_policy(cut, env)
    bad = tmp_path / "bad.msgpack"
    bad.write_bytes(data[:-10] + bytes(10))
    with pytest.raises(CheckpointError, match="corrupted"):
        load_policy(bad, env)
    foreign = tmp_path / "foreign.msgpack"
    foreign.write_text(json.dumps({"hello": 1}))
    with pytest.raises(CheckpointError, match="not an mjmarl JAX checkpoint"):
        load_policy(foreign, env)
    with pytest.raises(CheckpointError, match="no checkpoint"):
        load_policy(tmp_path, env)
    other = make_batch("picking-4ag", 1)
    with pytest.raises(CheckpointError, match="trained with 2 agents"):
        load_policy(tiny_run.checkpoint, other)


def test_interrupted_checkpoint_write_keeps_the_previous_file(tiny_run, tmp_path, monkeypatch):
    from mjmarl.algos.ppo import checkpoint as ckpt

    target = tmp_path / CHECKPOINT_NAME
    target.write_bytes(tiny_run.checkpoint.read_bytes())
    before = target.read_bytes()
    meta, train_leaves, env_leaves = ckpt.read(target)

    def killed(fd):  # the payload is half on disk when the process is stopped
        raise KeyboardInterrupt

    monkeypatch.setattr(ckpt.os, "fsync", killed)
    with pytest.raises(KeyboardInterrupt):
        ckpt.write(target, {**meta, "updates": 99}, train_leaves, env_leaves)
    monkeypatch.undo()
    assert target.read_bytes() == before  # the previous checkpoint is intact
    assert sorted(p.name for p in tmp_path.iterdir()) == [CHECKPOINT_NAME]  # no temp left
    env = make_batch(PRESET, 1, max_steps=12)
    state, obs = env.reset(jax.random.PRNGKey(0))
    assert load_policy(target, env)(state, obs).shape == env.action_shape


def test_sb3_zip_checkpoints_are_delegated(tmp_path, monkeypatch):
    import zipfile

    from mjmarl.algos import sb3_ppo
    from mjmarl.policies import load_checkpoint

    seen = []
    monkeypatch.setattr(sb3_ppo, "load_sb3_policy", lambda path, env: seen.append(path) or "sb3")
    z = tmp_path / "checkpoint.zip"
    with zipfile.ZipFile(z, "w") as f:
        f.writestr("data", "{}")
    assert load_checkpoint(z, env=None) == "sb3" and seen == [str(z)]
    assert load_checkpoint(tmp_path, env=None) == "sb3"  # the run folder
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="no checkpoint in run folder"):
        load_checkpoint(tmp_path / "empty", env=None)


def test_a_time_limited_run_stops_early_and_is_still_evaluated(tmp_path):
    # a limit shorter than one update: the run stops after its first update
    part = train(PRESET, Args(out_dir=str(tmp_path), time_limit=1e-6, **TINY))
    assert not part.finished and part.result.updates == 1
    assert part.eval_returns.shape == (1, TINY["eval_episodes"])
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["finished"] is False and len(summary["eval_team_return_per_seed"]) == 1
    # the summary alone says how the run was made
    args = Args(out_dir=str(tmp_path), time_limit=1e-6, **TINY)
    assert summary["args"] == json.loads(json.dumps(dataclasses.asdict(args)))
    assert Args(**summary["args"]).time_limit == 1e-6
    assert summary["overrides"] == {"max_steps": 12} and summary["device"] == "cpu"
    assert set(summary["versions"]) == {"mjmarl", "mujoco", "jax", "flax", "optax"}


@pytest.mark.slow
def test_training_with_reward_shaping_is_evaluated_without_it(tmp_path):
    """A run trained with delivery's ``shaping`` reports the task's own return."""
    from mjmarl.algos.common import eval_seed
    from mjmarl.evaluate import evaluate

    preset, over = "delivery-tiny-2ag", ("shaping=5.0", "max_steps=30")
    args = Args(**{**TINY, "out_dir": str(tmp_path), "set": over})
    run = train(preset, args)
    got = run.eval_returns[0]
    plain = make_batch(preset, TINY["eval_episodes"], max_steps=30)
    want = evaluate(plain, load_policy(tmp_path, plain), 4, seed=eval_seed(args.seed)).returns
    np.testing.assert_array_equal(got, want)
    assert np.all(got == np.round(got))  # whole deliveries: no shaping in the return
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["shaping_terms"] == ["progress"]
    assert summary["overrides"] == {"shaping": 5.0, "max_steps": 30}
    lines = [json.loads(x) for x in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert any("charts/task_return" in x for x in lines)


@pytest.mark.slow
def test_task_return_of_a_shaped_rollout_is_the_unshaped_return():
    """Shaping changes rewards, not observations: with the same keys a shaped and an
    unshaped rollout take the same actions, and the shaped run's task return equals
    the unshaped run's episode return."""
    preset = "delivery-tiny-2ag"
    args = Args(**{**TINY, "set": ()})
    out = {}
    for w in (0.0, 5.0):
        runner = Runner(preset, args, {"shaping": w, "max_steps": 10})
        ts, carry = runner.init()
        _, _, traj = runner._rollout_cpu(ts, carry)
        out[w] = traj
    plain, shaped = out[0.0], out[5.0]
    done = np.asarray(plain.done)
    assert done.any()
    np.testing.assert_array_equal(np.asarray(plain.raw_action), np.asarray(shaped.raw_action))
    ep = np.asarray(plain.episode_return)[done]
    np.testing.assert_allclose(np.asarray(shaped.episode_task_return)[done], ep, atol=1e-5)
    np.testing.assert_allclose(np.asarray(plain.episode_task_return)[done], ep, atol=1e-6)
    assert not np.allclose(np.asarray(shaped.episode_return)[done], ep)


def test_resume_reproduces_an_uninterrupted_run(tiny_run, tmp_path):
    part = train(PRESET, Args(out_dir=str(tmp_path), stop_after=1, **TINY))
    assert not part.finished and part.result.updates == 1 and part.eval_returns is None
    resumed = train(PRESET, Args(resume=str(tmp_path), **TINY), given={"resume"})
    assert resumed.finished and resumed.result.updates == 2
    assert_trees_equal(resumed.result.train_state, tiny_run.result.train_state)
    np.testing.assert_array_equal(resumed.eval_returns, tiny_run.eval_returns)

    def lines(p):
        out = []
        for raw in (p / "metrics.jsonl").read_text().splitlines():
            d = json.loads(raw)
            out.append({k: v for k, v in d.items() if not k.startswith(("time", "perf/"))})
        return out

    assert lines(tmp_path) == lines(tiny_run.out_dir)
    # a resumed run keeps its options; a new run refuses to overwrite a checkpoint
    with pytest.raises(ValueError, match="--learning-rate is 0.001 in the checkpoint"):
        train(PRESET, dataclasses.replace(Args(resume=str(tmp_path), **TINY), learning_rate=0.1),
              given={"resume", "learning_rate"})  # fmt: skip
    with pytest.raises(ValueError, match="exists: continue that run with --resume"):
        train(PRESET, Args(out_dir=str(tmp_path), **TINY))
    assert (tmp_path / CHECKPOINT_NAME).is_file()


@pytest.mark.slow
def test_discrete_actions_train_with_a_categorical_policy(tmp_path):
    args = Args(out_dir=str(tmp_path), **{**TINY, "set": ("max_steps=12", "action_mode=discrete")})
    r = train(PRESET, args)
    env = make_batch(PRESET, 3, max_steps=12, action_mode="discrete")
    state, obs = env.reset(jax.random.PRNGKey(0))
    a = load_policy(r.out_dir, env)(state, obs)
    assert a.dtype == np.int32 and a.shape == (3, 2) and a.min() >= 0 and a.max() < 6
    assert np.isfinite(r.eval_returns).all()


# ------------------------------------------------------------------------ arguments


def test_every_arg_is_documented_and_parsed():
    docs = field_docs(Args)
    assert set(docs) == {f.name for f in dataclasses.fields(Args)}
    assert all(len(d) > 10 for d in docs.values())
    args, given = parse_args(
        ["--num-envs", "16", "--no-anneal-lr", "--hidden", "32", "32", "--total-timesteps",
         "1e5", "--set", "n_items=3", "--set", "max_steps=50", "--algo", "ippo"]
    )  # fmt: skip
    assert args.num_envs == 16 and args.anneal_lr is False and args.hidden == (32, 32)
    assert args.total_timesteps == 100_000 and args.set == ("n_items=3", "max_steps=50")
    assert args.algo == "ippo" and given == {
        "num_envs", "anneal_lr", "hidden", "total_timesteps", "set", "algo"
    }  # fmt: skip


def test_unknown_and_bad_args_are_clear_errors(capsys):
    with pytest.raises(ValueError, match="unknown argument.*--learning-rat.*--learning-rate"):
        parse_args(["--learning-rat", "0.1"])
    with pytest.raises(ValueError, match="--num-envs"):
        parse_args(["--num-envs", "many"])
    with pytest.raises(ValueError, match="--gamma must lie in"):
        parse_args(["--gamma", "1.5"])
    assert runs.main("mapo", PRESET, []) == 2
    assert re.search("unknown algorithm 'mapo'.*'mappo'", capsys.readouterr().err)
    assert runs.main("mappo", PRESET, ["-h"]) == 0
    out = capsys.readouterr().out
    assert "--num-seeds" in out and "Train this many seeds" in out


def test_preset_train_tables_set_the_defaults_and_flags_override_them(tmp_path, capsys):
    """``[train.mappo]`` / ``[train.ippo]`` of a preset TOML are the JAX trainer's
    defaults, as ``[train.sb3]`` is SB3's; a flag wins, an unknown key is an error
    naming the file."""
    src = (Path(__file__).parents[2] / "tasks" / f"{PRESET}.toml").read_text()
    path = tmp_path / "mine.toml"
    path.write_text(
        src + "\n[train.mappo]\ngamma = 0.9\nhidden = [32]\n[train.ippo]\ngamma = 0.8\n"
    )
    args, given = runs.parse_args("mappo", str(path), [])
    assert args.gamma == 0.9 and args.hidden == (32,) and args.algo == "mappo"
    args, _ = runs.parse_args("ippo", str(path), ["--gamma", "0.7"])
    assert args.gamma == 0.7 and args.algo == "ippo" and args.hidden == (64, 64)
    assert runs.main("mappo", str(path), ["-h"]) == 0
    assert "0.9" in capsys.readouterr().out  # the help shows the preset's default
    path.write_text(src + "\n[train.mappo]\ngama = 0.9\n")
    with pytest.raises(ValueError, match=r"mine.toml: unknown key 'gama' in \[train.mappo\]"):
        runs.parse_args("mappo", str(path), [])

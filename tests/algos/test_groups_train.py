"""JAX MAPPO / IPPO on a task of two agent groups (tests/groups_toy.py's scouts and
pickers): one actor per group, per-group log-probabilities, returns in the logs,
checkpoints, and learning."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.scipy.stats import norm as jnorm

import mjmarl
from mjmarl.algos.mappo import Args, Runner, Setup, act, init_train_state
from mjmarl.algos.ppo import checkpoint as ckpt
from mjmarl.engine import BatchEnv, make_batch
from mjmarl.evaluate import RandomPolicy, evaluate

from ..groups_toy import SCOUT_DROP, TwoKinds
from ..helpers import assert_trees_equal

mjmarl.register_task(TwoKinds)

PRESET_TEXT = """task = "test-two-kinds"
description = "2 scouts + 2 pickers, 2 level-1 items, 3 m arena"
[config]
n_agents = 4
n_items = 2
max_agent_level = 1
max_item_level = 1
arena_size = [3.0, 3.0]
sight = 3.0
max_steps = {max_steps}
obs_agents = 1
obs_items = 2
"""

TINY = dict(num_envs=4, num_steps=16, num_minibatches=2, update_epochs=1, hidden=(16, 16))


@pytest.fixture(scope="module")
def preset(tmp_path_factory):
    """A preset file of the toy task with short (25-step) episodes."""
    path = tmp_path_factory.mktemp("preset") / "two-kinds.toml"
    path.write_text(PRESET_TEXT.format(max_steps=25))
    return str(path)


def toy_env(b=2, **kw):
    return BatchEnv(TwoKinds(TwoKinds.Config(n_agents=4, n_items=2, **kw)), b)


def _tiny(**kw):
    return Args(**{**TINY, "total_timesteps": 4 * 16 * 2, **kw})


@pytest.mark.parametrize("discrete", [False, True])
def test_one_actor_per_group_with_its_own_sizes(discrete):
    env = toy_env(action_mode="discrete") if discrete else toy_env()
    d = env.observation_space.shape[0]
    for algo in ("mappo", "ippo"):
        setup = Setup.make(_tiny(algo=algo), env)
        ts = init_train_state(setup, jax.random.PRNGKey(0))
        actor = ts.params["actor"]
        assert sorted(actor) == ["picker", "scout"]
        mlp = {g: actor[g]["params"]["MLP_0"] for g in actor}
        assert mlp["scout"]["Dense_0"]["kernel"].shape == (d - SCOUT_DROP, 16)
        assert mlp["picker"]["Dense_0"]["kernel"].shape == (d, 16)
        n_scout, n_picker = (5, len(env.task.discrete_table)) if discrete else (2, 3)
        assert mlp["scout"]["Dense_2"]["kernel"].shape == (16, n_scout)
        assert mlp["picker"]["Dense_2"]["kernel"].shape == (16, n_picker)
        critic = ts.params["critic"]
        if algo == "ippo":  # one critic per group, on its own observation columns
            assert sorted(critic) == ["picker", "scout"]
            assert critic["scout"]["params"]["MLP_0"]["Dense_0"]["kernel"].shape[0] == d - 3
        else:  # one centralised critic: global state + one-hot id
            s = env.global_state_space.shape[0]
            assert critic["params"]["MLP_0"]["Dense_0"]["kernel"].shape[0] == s + 4
        assert sorted(ts.obs_stats) == ["picker", "scout"]
        assert ts.obs_stats["scout"].mean.shape == (d - SCOUT_DROP,)


def test_single_group_task_keeps_one_shared_actor():
    env = make_batch("picking-2ag-easy", 2)
    setup = Setup.make(_tiny(), env)
    ts = init_train_state(setup, jax.random.PRNGKey(0))
    assert not setup.grouped and list(ts.params["actor"]) == ["params"]
    assert not isinstance(ts.obs_stats, dict)


def test_scouts_leave_the_channels_they_do_not_own_at_zero():
    env = toy_env(b=8)
    setup = Setup.make(_tiny(), env)
    ts = init_train_state(setup, jax.random.PRNGKey(1))
    obs = jax.random.normal(jax.random.PRNGKey(2), (8, 4, env.observation_space.shape[0]))
    _, raw, actions = act(setup, ts, obs)
    assert raw.shape == actions.shape == (8, 4, 3)
    assert np.all(np.asarray(actions)[:, :2, 2] == 0.0) and np.all(np.asarray(raw)[:, :2, 2] == 0)
    assert np.all(np.asarray(actions)[:, 2:, 2] != 0.0)  # pickers do set their pick channel
    low, high = env.action_space.low, env.action_space.high
    assert np.all((np.asarray(actions) >= low) & (np.asarray(actions) <= high))

    denv = toy_env(b=64, action_mode="discrete")
    dsetup = Setup.make(_tiny(), denv)
    dts = init_train_state(dsetup, jax.random.PRNGKey(1))
    dobs = jnp.zeros((64, 4, denv.observation_space.shape[0]))
    seen = np.concatenate([np.asarray(act(dsetup, dts._replace(key=k), dobs)[2])[None]
                           for k in jax.random.split(jax.random.PRNGKey(3), 8)])  # fmt: skip
    assert seen[..., :2].max() == 4 and seen[..., 2:].max() == len(denv.task.discrete_table) - 1


@pytest.mark.parametrize("discrete", [False, True])
def test_log_probs_and_entropy_come_from_each_agents_group(discrete):
    env = toy_env(action_mode="discrete") if discrete else toy_env()
    setup = Setup.make(_tiny(), env)
    pol = setup.policy
    params = init_train_state(setup, jax.random.PRNGKey(4)).params["actor"]
    d = env.observation_space.shape[0]
    obs = jax.random.normal(jax.random.PRNGKey(5), (3, 4, d))
    raw = pol.sample(params, obs, jax.random.PRNGKey(6))
    logp, ent = pol.log_prob_entropy(params, obs, raw)
    assert logp.shape == ent.shape == (3, 4)
    for i in range(4):
        g, dg = ("scout", d - SCOUT_DROP) if i < 2 else ("picker", d)
        sub = pol.policies[0 if i < 2 else 1]
        out = sub.module.apply(params[g], obs[:, i, :dg])
        if discrete:
            lsm = jax.nn.log_softmax(out)
            want = lsm[jnp.arange(3), raw[:, i]]
            want_ent = -jnp.sum(jnp.exp(lsm) * lsm, -1)
        else:
            mean, log_std = out
            a = mean.shape[-1]
            want = jnp.sum(jnorm.logpdf(raw[:, i, :a], mean, jnp.exp(log_std)), -1)
            want_ent = jnp.sum(0.5 * jnp.log(2 * jnp.pi * jnp.e) + log_std, -1)
        np.testing.assert_allclose(logp[:, i], want, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(ent[:, i], want_ent, rtol=1e-5)
    if not discrete:  # a scout's entropy has its two channels' terms only
        assert float(ent[0, 0]) < float(ent[0, 2])


def _two_updates(r):
    ts, c = r.init()
    for _ in range(2):
        ts, c, _ = r.update(ts, c)
    return ts


def test_same_seed_same_params_after_two_updates(run):
    """The run fixture's 2 updates again, with its (compiled) runner: the same params."""
    r = run.result
    ts = _two_updates(r.runner)
    assert r.updates == 2 and int(ts.update[0]) == 2
    assert_trees_equal(ts.params, r.train_state.params)
    assert_trees_equal(ts.obs_stats, r.train_state.obs_stats)
    fresh = init_train_state(r.runner.setup, jax.random.PRNGKey(0)).params["actor"]["scout"]
    moved = jax.tree.map(lambda x: x[0], ts.params["actor"]["scout"])
    assert not np.allclose(fresh["params"]["MLP_0"]["Dense_2"]["kernel"],
                           moved["params"]["MLP_0"]["Dense_2"]["kernel"])  # fmt: skip


@pytest.mark.slow
def test_recurrent_ippo_same_seed_same_params(preset):
    r = Runner(preset, _tiny(algo="ippo", recurrent=True), {})
    a, b = _two_updates(r), _two_updates(r)
    assert_trees_equal(a.params, b.params)
    assert sorted(a.params["critic"]) == ["picker", "scout"]


def test_unsupported_options_are_refused_by_name(preset):
    env = toy_env()
    with pytest.raises(ValueError, match="cppo-cfb does not support agent groups"):
        Setup.make(_tiny(algo="cppo-cfb"), env)
    with pytest.raises(ValueError, match="critic-input agent-specific does not support"):
        Setup.make(_tiny(critic_input="agent-specific"), env)
    with pytest.raises(ValueError, match="num_envs = 4 does not split into --num-minibatches 8"):
        Setup.make(_tiny(recurrent=True, num_minibatches=8), env)


@pytest.fixture(scope="module")
def run(preset, tmp_path_factory):
    """A short ``mjmarl train`` run of the toy preset (with its final evaluation)."""
    from mjmarl.tools.runs import train

    out = tmp_path_factory.mktemp("run") / "run"
    args = _tiny(out_dir=str(out), progress=False, video=False, rerun=False, eval_episodes=4)
    return train("mappo", preset, args)


def test_checkpoint_round_trip_and_policy(preset, run):
    from mjmarl.policies import make_policy

    r = run.result
    meta = ckpt.read_meta(r.checkpoint)
    assert [g["name"] for g in meta["groups"]] == ["scout", "picker"]
    runner = r.runner
    ts0, c0 = runner.init()
    ts, _, _ = ckpt.restore(r.checkpoint, runner, ts0, c0)
    assert_trees_equal(ts, r.train_state)

    env = make_batch(preset, 3)
    state, obs = env.reset(jax.random.PRNGKey(0))
    loaded = make_policy(str(run.out_dir), env)
    np.testing.assert_array_equal(loaded(state, obs), r.policy(0)(state, obs))
    assert np.all(loaded(state, obs)[:, :2, 2] == 0.0)
    one_group = make_batch("picking-2ag-easy", 3, n_agents=4, max_steps=25)  # same spaces
    with pytest.raises(ckpt.CheckpointError, match="trained on agent groups"):
        ckpt.load_policy(r.checkpoint, one_group)

    # evaluation: each group's part of the team return; none for a task of one group
    e = evaluate(env, loaded, 3, seed=1)
    np.testing.assert_allclose(e.group_returns["scout"] + e.group_returns["picker"], e.returns)
    assert e.summary()["mean_return/picker"] == pytest.approx(e.group_returns["picker"].mean())
    assert evaluate(one_group, RandomPolicy(one_group, 0), 3).group_returns == {}


def test_per_group_returns_in_metrics_summary_and_evaluation(preset, run):
    out = run.out_dir
    lines = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    updates = [x for x in lines if "charts/episode_return" in x]
    assert updates  # 25-step episodes end inside each 16-step rollout of 4 envs
    for x in updates:
        assert x["return/scout"] == 0.0  # scouts never pick: individual rewards are 0
        assert x["return/scout"] + x["return/picker"] == pytest.approx(x["charts/episode_return"])
    final = [x for x in lines if "eval/team_return" in x][-1]
    assert final["eval/return/scout"] + final["eval/return/picker"] == pytest.approx(
        final["eval/team_return"]
    )
    summary = json.loads((out / "summary.json").read_text())
    assert summary["eval_return_mean/picker"] == pytest.approx(final["eval/return/picker"])
    assert summary["eval_team_return_mean"] == pytest.approx(float(run.eval_returns.mean()))


@pytest.mark.slow
def test_mappo_per_group_policies_learn_the_toy_task(tmp_path):
    """MAPPO, 40k env steps on the CPU (~30 s on 2 shared cores): the pickers' greedy
    return beats the random policy's.  Measured: random 0.11 (32 episodes of the
    maximum 1.0), trained 0.45 after 40k steps (0.42 after 65k); the training
    curve's picker return ends near 0.65-0.7."""
    from mjmarl.algos.ppo.train import train

    path = tmp_path / "two-kinds.toml"
    path.write_text(PRESET_TEXT.format(max_steps=100))
    curve = []
    args = Args(total_timesteps=40_960, num_envs=32, num_steps=64, gamma=0.97,
                out_dir=str(tmp_path / "run"), progress=False)  # fmt: skip
    r = train(str(path), args, progress_fn=lambda s, m: curve.append(m.get("return/picker")))
    env = make_batch(str(path), 32)
    trained = evaluate(env, r.policy(0), 32, seed=1).group_returns["picker"].mean()
    random = evaluate(env, RandomPolicy(env, 0), 32, seed=1).group_returns["picker"].mean()
    late = np.mean([x for x in curve[-4:] if x is not None])
    print(f"random {random:.3f}, trained {trained:.3f}, curve {curve}")
    assert late >= 0.3
    assert trained >= 2 * random and trained >= 0.2

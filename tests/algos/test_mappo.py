"""JAX MAPPO / IPPO end to end: learning on a small preset, the CLI run, the MJX update."""

from __future__ import annotations

import json

import jax
import numpy as np
import pytest

from mjmarl.algos.common import eval_seed
from mjmarl.algos.mappo import (
    Args,
    Runner,
    Setup,
    init_train_state,
    init_train_states,
    seed_keys,
)
from mjmarl.engine import make_batch
from mjmarl.evaluate import RandomPolicy, evaluate
from mjmarl.tools import cli

from ..helpers import run_optimised

PRESET = "picking-2ag-easy"


@pytest.mark.slow
def test_mappo_learns_picking_2ag_easy(tmp_path):
    """Two seeds of MAPPO on picking-2ag-easy (2 robots, 2 level-1 items, 100 steps).

    Measured on a 2-core CPU (300k env steps per seed, 45-80 s for both seeds):
    a uniformly random policy's team return is 0.15 +- 0.01 (1024 episodes;
    the maximum is 1.0, a full clear), trained seeds 0-7 reach 0.95-1.0 over
    64 deterministic evaluation episodes (default entropy bonus 0.01).  The
    test asserts, for each seed, at least 0.5 (half the maximum) and 3x the
    random policy on the same episodes.  The training runs in a child process
    with the XLA flags a user has (optimised code, ~40% faster here).
    """
    kw = dict(num_seeds=2, total_timesteps=300_000, gamma=0.97, eval_episodes=64)
    run_optimised(
        "import numpy as np\n"
        "from mjmarl.algos.mappo import Args\n"
        "from mjmarl.tools.runs import train\n"
        f"args = Args(out_dir={str(tmp_path)!r}, video=False, progress=False, **{kw!r})\n"
        f"r = train('mappo', {PRESET!r}, args)\n"
        f"np.savez({str(tmp_path / 'result.npz')!r}, finished=r.finished, "
        "eval_returns=r.eval_returns, env_steps_per_s=r.result.env_steps_per_s)\n"
    )
    result = np.load(tmp_path / "result.npz")
    assert result["finished"] and result["eval_returns"].shape == (2, 64)
    args = Args(**kw)
    env = make_batch(PRESET, 64)
    random = evaluate(env, RandomPolicy(env, seed=0), 64, seed=eval_seed(args.seed)).returns.mean()
    trained = result["eval_returns"].mean(-1)
    print(f"random {random:.3f}, trained {trained}, {result['env_steps_per_s']:.0f} env-steps/s")
    assert random < 0.3
    for ret in trained:
        assert ret >= 0.5 and ret >= 3 * random, (trained, random)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["eval_team_return_per_seed"] == pytest.approx(trained.tolist())


@pytest.mark.slow
def test_cli_train_writes_checkpoint_metrics_video_and_recording(tmp_path, capsys):
    out = tmp_path / "run"
    argv = [
        "train", PRESET, "--algo", "ippo", "--total-timesteps", "256", "--num-envs", "4",
        "--num-steps", "32", "--eval-episodes", "2", "--set", "max_steps=10",
        "--out-dir", str(out), "--no-progress",
    ]  # fmt: skip
    assert cli.main(argv) == 0
    text = capsys.readouterr().out
    assert "finished" in text and "eval team return" in text and "env-steps/s" in text
    for name in ("checkpoint.msgpack", "metrics.jsonl", "metrics.rrd", "policy.mp4", "eval.rrd"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    lines = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert [d["step"] for d in lines] == [128, 256, 256]
    keys = {"loss/policy", "loss/value", "loss/entropy", "loss/approx_kl", "loss/clip_frac"}
    keys |= {"charts/explained_variance", "perf/env_steps_per_s", "charts/episode_return"}
    assert keys <= set(lines[1]) and "eval/team_return" in lines[2]
    meta = json.loads((out / "summary.json").read_text())
    assert meta["algo"] == "ippo" and meta["finished"] and meta["updates"] == 2
    # the checkpoint drives `mjmarl eval`/`record` through --policy
    assert cli.main(["record", PRESET, "--policy", str(out / "checkpoint.msgpack"),
                     "--set", "max_steps=5", "--rerun", str(tmp_path / "r.rrd"),
                     "--quiet"]) == 0  # fmt: skip
    # bad options fail clearly, before anything runs
    assert cli.main(["train", PRESET, "--algo", "mappo", "--num-env", "4"]) == 2
    assert "unknown argument(s) --num-env" in capsys.readouterr().err


def _eqns(jaxpr):
    """Every equation of ``jaxpr``, including those of its sub-jaxprs (scan, cond, pjit)."""
    for e in jaxpr.eqns:
        yield e
        for p in e.params.values():
            for sub in p if isinstance(p, (list, tuple)) else [p]:
                if isinstance(sub, jax.extend.core.ClosedJaxpr):
                    yield from _eqns(sub.jaxpr)
                elif isinstance(sub, jax.extend.core.Jaxpr):
                    yield from _eqns(sub)


def test_seed_init_is_one_unbatched_qr_per_seed():
    """K seeds' parameters come from K single-matrix QRs (orthogonal init), each equal
    to a one-seed init: a vmapped init's batched QR hung XLA:CPU in CI (see
    ``init_train_states``)."""
    args = Args(num_seeds=3, num_envs=2)
    setup = Setup.make(args, make_batch(PRESET, 2), None)
    keys, _ = seed_keys(args)
    jaxpr = jax.make_jaxpr(lambda k: init_train_states(setup, k))(keys).jaxpr
    qrs = [e for e in _eqns(jaxpr) if "qr" in e.primitive.name or "geqrf" in e.primitive.name]
    assert qrs, "orthogonal init should factor matrices"
    assert all(e.invars[0].aval.ndim == 2 for e in qrs), [e.invars[0].aval for e in qrs]
    many = init_train_states(setup, keys)
    for k in range(3):
        one = init_train_state(setup, keys[k])
        for a, b in zip(jax.tree.leaves(one.params), jax.tree.leaves(many.params), strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b)[k])


@pytest.mark.slow
def test_mjx_update_compiles_and_runs_on_cpu():
    """One jitted MJX update (rollout scan over pure_step + GAE + epochs) for 2 seeds."""
    args = Args(
        backend="mjx",
        num_seeds=2,
        num_envs=2,
        num_steps=4,
        total_timesteps=8,
        num_minibatches=2,
        update_epochs=1,
    )
    runner = Runner(PRESET, args, {"max_steps": 3})
    ts0, carry0 = runner.init()
    before = jax.tree.map(np.asarray, (ts0.params, carry0.state.t))
    ts, carry, metrics = runner.update(ts0, carry0)
    jax.block_until_ready(metrics)
    assert np.asarray(ts.update).tolist() == [1, 1]
    # 4 steps of 3-step episodes: every env reset once and is 1 step into its next episode
    np.testing.assert_array_equal(np.asarray(carry.state.t), np.ones((2, 2)))
    assert np.asarray(metrics["charts/episodes"]).tolist() == [2, 2]
    for name, v in metrics.items():
        assert np.isfinite(np.asarray(v)).all(), name
    changed = jax.tree.map(lambda a, b: not np.array_equal(a, np.asarray(b)), before[0], ts.params)
    assert all(jax.tree.leaves(changed))
    # the two seeds differ (own parameters, own episodes)
    p = jax.tree.leaves(ts.params)[0]
    assert not np.array_equal(np.asarray(p[0]), np.asarray(p[1]))

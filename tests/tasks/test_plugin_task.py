"""A task written outside mjmarl works with every tool, given only its preset's path.

``tests/plugin/rendezvous.py`` defines the task (and ``rendezvous_policy.py`` its
scripted baseline); ``tests/plugin/rendezvous.toml`` names it as
``"rendezvous.py:Rendezvous"``.  Nothing under ``mjmarl/`` knows about it: every
tool below gets the TOML path and nothing else.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mjmarl
from mjmarl.baselines import scripted_policy
from mjmarl.engine import seed_key
from mjmarl.engine.registry import get_preset, load_preset_file
from mjmarl.evaluate import evaluate
from mjmarl.tasks import TASKS, Task

ROOT = Path(__file__).resolve().parents[2]
TOML = str(ROOT / "tests" / "plugin" / "rendezvous.toml")


def cli(*args: str, timeout: float = 600) -> str:
    """``mjmarl ARGS`` in a child process (the package of this checkout); its stdout."""
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.run(
        [sys.executable, "-m", "mjmarl.tools.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
        cwd=ROOT / "tests",  # not the TOML's folder: its path resolves the task file
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    return proc.stdout


def drive(env, state, sign=1.0):
    """Unicycle commands steering every robot towards (sign 1) or away from (-1) the point."""
    q = env.qpos(state)
    idx = env.task.robots.qpos
    xy, yaw = q[:, idx[:, :2]], q[:, idx[:, 2]]
    d = sign * (np.asarray(state.task.point)[:, None, :] - xy)
    off = np.arctan2(d[..., 1], d[..., 0]) - yaw
    err = np.arctan2(np.sin(off), np.cos(off))  # heading error in (-pi, pi]
    w = np.clip(4.0 * err, -3.0, 3.0)
    v = np.clip(2.0 * np.linalg.norm(d, axis=-1), 0.0, 1.0) * np.clip(np.cos(err), 0.0, 1.0)
    return np.stack([v, w], -1).astype(np.float32)


# ------------------------------------------------------------------ registration


def test_the_preset_registers_its_task_once():
    preset = get_preset(TOML)
    assert preset.task == "rendezvous" and preset.name == "rendezvous"
    cls = TASKS["rendezvous"]
    assert issubclass(cls, Task) and cls.__module__.startswith("mjmarl_user_rendezvous")
    load_preset_file(Path(TOML))  # loading again: the same class, no "name taken" error
    assert TASKS["rendezvous"] is cls and mjmarl.register_task(cls) is cls


def test_register_task_checks_what_it_is_given():
    with pytest.raises(TypeError, match="subclass of mjmarl.tasks.Task"):
        mjmarl.register_task(dict)

    class Nameless(Task):
        Config = dataclasses.make_dataclass("C", [])

    with pytest.raises(ValueError, match="must set a class attribute name"):
        mjmarl.register_task(Nameless)

    class NoConfig(Task):
        name = "no-config"

    with pytest.raises(ValueError, match="Config to a dataclass"):
        mjmarl.register_task(NoConfig)

    class Impostor(Task):
        name = "picking"
        Config = dataclasses.make_dataclass("C", [])

    with pytest.raises(ValueError, match="'picking' is taken by mjmarl.tasks.picking.Picking"):
        mjmarl.register_task(Impostor)
    assert TASKS["picking"].__module__ == "mjmarl.tasks.picking"


def test_bad_task_references_name_the_preset_file(tmp_path):
    cases = {
        '"rendezvus"': "not a known task.*Did you mean 'rendezvous'",
        '"missing.py:Task"': "missing.py:Task.*no such file",
        '"mjmarl.tasks.picking:Pickin"': "has no attribute 'Pickin'",
        '"mjmarl.config:field"': "subclass of mjmarl.tasks.Task",
        '"no_such_module_xyz:Task"': "No module named 'no_such_module_xyz'",
    }
    get_preset(TOML)  # registered, so the typo above gets a suggestion
    for task, msg in cases.items():
        path = tmp_path / "bad.toml"
        path.write_text(f"task = {task}\n")
        with pytest.raises(ValueError, match=msg) as err:
            get_preset(str(path))
        assert str(path) in str(err.value)


# ------------------------------------------------------------------ engine and wrappers


def test_pettingzoo_api():
    from pettingzoo.test import parallel_api_test

    env = mjmarl.parallel_env(TOML)
    assert env.possible_agents == ["robot_0", "robot_1", "robot_2"]
    parallel_api_test(env, num_cycles=60)
    assert env.state().shape == env.state_space.shape == (14,)
    env.close()


def test_rewards_and_events_follow_the_rules():
    """Approaching the point pays, leaving it costs; every arrival is an event, and the
    step all robots are there is the meeting: the bonus, the event, the termination."""
    env = mjmarl.make_batch(TOML, 2)
    state, obs = env.reset(seed_key(1))
    assert obs.shape == (2, 3, env.task.obs_dim)
    start = np.asarray(state.task.start_dist).copy()
    # away from the point first (turning, then driving): a negative approach reward
    away = np.zeros((2, 3))
    for _ in range(15):
        state, _, reward, term, _, info = env.step(state, drive(env, state, -1.0))
        away += info["reward_terms"]["approach"]
        assert not np.any(term) and not np.any(info["events"]["met"])
    assert np.all(away < -0.05), away
    toward = np.zeros((2, 3))
    arrived = np.zeros((2, 3), int)
    met_at = [None, None]  # the step each env's first episode met; later episodes not checked
    for t in range(150):
        was, start = (np.asarray(x).copy() for x in (state.task.last_dist, state.task.start_dist))
        state, _, reward, term, _, info = env.step(state, drive(env, state))
        now = np.asarray(info.get("final_state", state).task.last_dist)
        terms, events = info["reward_terms"], info["events"]
        np.testing.assert_allclose(terms["approach"] + terms["meet"], reward, atol=1e-6)
        np.testing.assert_allclose(terms["approach"], (was - now) / start, rtol=1e-4, atol=1e-6)
        for e in (e for e in range(2) if met_at[e] is None):
            arrived[e] += events["arrived"][e]
            toward[e] += terms["approach"][e]
            met = bool(events["met"][e])
            assert met == bool(np.all(now[e] <= env.task.cfg.meet_radius))
            assert np.all(term[e] == met) and np.all(terms["meet"][e] == float(met))
            if met:
                met_at[e] = t
        if all(m is not None for m in met_at):
            break
    assert all(m is not None for m in met_at), "the robots never met"
    assert np.all(arrived >= 1)  # each robot's arrival was an event
    assert np.all(toward > -away), (toward, away)  # closed its start distance and more
    assert env.task.max_return() == 6.0


@pytest.mark.slow
def test_mjx_agrees_with_cpu():
    """The same actions on both backends: positions within MJX's float32 tolerance
    (as tests/backends/test_mjx.py), events and terminations exactly, rewards closely."""
    cpu = mjmarl.make_batch(TOML, 2)
    mjx = mjmarl.make_batch(TOML, 2, backend="mjx")
    sc, oc = cpu.reset(jax.random.PRNGKey(3))
    sm, om = mjx.reset(jax.random.PRNGKey(3))
    np.testing.assert_allclose(np.asarray(om), oc, atol=1e-6)
    arrivals = 0
    for t in range(40):
        a = drive(cpu, sc)
        sc, oc, rc, tc, _, ic = cpu.step(sc, a)
        sm, om, rm, tm, _, im = mjx.step(sm, jnp.asarray(a))
        worst = float(np.abs(mjx.qpos(sm) - cpu.qpos(sc)).max())
        assert worst < 2e-3, f"step {t}: positions differ by {worst:.2e} m"
        for k, v in ic["events"].items():
            np.testing.assert_array_equal(np.asarray(im["events"][k]), np.asarray(v), err_msg=k)
        arrivals += int(np.sum(ic["events"]["arrived"]))
        np.testing.assert_allclose(np.asarray(rm), rc, atol=1e-4)
        np.testing.assert_array_equal(np.asarray(tm), tc)
        np.testing.assert_allclose(np.asarray(om), oc, atol=5e-3)
    assert arrivals >= 2  # the trajectories compared reach the point


def test_sb3_vec_env():
    pytest.importorskip("stable_baselines3")
    venv = mjmarl.sb3_vec_env(TOML, 2, seed=0)
    dim = venv.observation_space.shape[0]
    assert venv.num_envs == 6 and venv.action_space.shape == (2,)
    obs = venv.reset()
    assert obs.shape == (6, dim) and obs.dtype == np.float32
    rng = np.random.default_rng(0)
    for _ in range(5):
        acts = rng.uniform(venv.action_space.low, venv.action_space.high, (6, 2))
        obs, rew, done, infos = venv.step(acts.astype(np.float32))
        assert obs.shape == (6, dim) and rew.shape == (6,) and done.shape == (6,)
        assert len(infos) == 6 and np.all(np.isfinite(rew))
    venv.close()


# ------------------------------------------------------------------ tools


def test_evaluation_uses_the_tasks_progress_and_scripted_policy():
    env = mjmarl.make_batch(TOML, 8)
    res = evaluate(env, scripted_policy(env), episodes=8)
    assert res.completion_rate == 1.0 and res.max_return == 6.0
    arrivals = res.metrics["arrivals_per_agent"]  # a robot that starts there never arrives
    assert np.all((arrivals > 0.5) & (arrivals <= 1.0)) and arrivals.mean() > 0.9
    assert np.all((res.returns > 3.0) & (res.returns <= 6.0))  # 3 bonuses + most of the way
    assert np.all(res.steps_to_complete == res.episode_steps)  # meeting ends the episode


def test_a_task_that_declares_nothing_gets_the_defaults(monkeypatch):
    env = mjmarl.make_batch(TOML, 2, max_steps=5)
    for attr in ("progress", "max_return"):
        monkeypatch.setattr(env.task, attr, getattr(Task, attr).__get__(env.task))
    res = evaluate(env, "random", episodes=2)
    assert res.metrics == {} and res.max_return is None and res.return_fraction is None
    assert not res.completed.any() and np.isnan(res.steps_to_complete).all()
    monkeypatch.setattr(env.task, "scripted_policy", None)
    with pytest.raises(ValueError, match="no scripted policy for task 'rendezvous'"):
        scripted_policy(env)


@pytest.mark.slow
def test_cli_eval():
    rnd = json.loads(cli("eval", TOML, "--policy", "random", "--episodes", "4", "--json"))
    assert rnd["episodes"] == 4 and rnd["max_return"] == 6.0
    assert 0.0 <= rnd["completion_rate"] < 0.5 and rnd["mean_return"] < 1.5  # random drifts
    assert 0.0 <= rnd["arrivals_per_agent"] <= 1.0
    out = cli("eval", TOML, "--policy", "scripted", "--episodes", "4", "--json")
    scripted = json.loads(out)
    assert scripted["completion_rate"] == 1.0 and scripted["mean_return"] > 3.0


@pytest.mark.slow
def test_cli_record_writes_video_and_events_as_text(tmp_path):
    from mjmarl.viz.rrd import read_rrd, rows

    video, rrd = tmp_path / "r.mp4", tmp_path / "r.rrd"
    out = cli("record", TOML, "--policy", "scripted", "--video", str(video), "--rerun",
              str(rrd), "--width", "96", "--height", "96", "--quiet")  # fmt: skip
    assert "1 episode(s)" in out and video.stat().st_size > 0
    lines = [v[0] for v in rows(read_rrd(rrd)["/events"], "TextLog:text")[1] if v]
    for agent in ("robot_0", "robot_1", "robot_2"):
        assert f"{agent} reached the meeting point" in lines, lines
    assert "all robots met at the meeting point" in lines
    assert any("ended after" in s and "terminated" in s for s in lines), lines


def test_one_mappo_update():
    """One update of the JAX trainer (its cheapest settings, as tests/algos/test_mappo.py)."""
    from mjmarl.algos.mappo import Args, Runner

    args = Args(num_envs=2, num_steps=4, total_timesteps=8, num_minibatches=2, update_epochs=1)
    runner = Runner(TOML, args, {"max_steps": 3})
    ts0, carry0 = runner.init()
    before = jax.tree.map(np.asarray, ts0.params)
    ts, carry, metrics = runner.update(ts0, carry0)
    jax.block_until_ready(metrics)
    after = jax.tree.map(np.asarray, ts.params)
    pairs = zip(jax.tree.leaves(before), jax.tree.leaves(after), strict=True)
    changed = [not np.array_equal(a, b) for a, b in pairs]
    assert any(changed) and all(np.isfinite(x).all() for x in jax.tree.leaves(after))

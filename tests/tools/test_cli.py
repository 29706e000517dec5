"""The mjmarl command line: list, demo, bench --json."""

import json

import jax
import numpy as np

from mjmarl import list_tasks, make_batch
from mjmarl.tools import bench, cli


def test_list_shows_every_preset(capsys):
    assert cli.main(["list"]) == 0
    out = capsys.readouterr().out
    for name in list_tasks():
        assert name in out


def test_demo_prints_returns(capsys):
    assert cli.main(["demo", "picking-2ag-easy", "--steps", "20", "--seed", "1"]) == 0
    out = capsys.readouterr().out
    assert "robot_0: return" in out and "20 steps" in out


def test_unknown_preset_is_a_clear_error(capsys):
    assert cli.main(["demo", "picking-4a"]) == 2
    assert "Did you mean 'picking-4ag'" in capsys.readouterr().err


def test_bench_json_rows(capsys):
    argv = [
        "bench",
        "picking-2ag-easy",
        "--num-envs",
        "2",
        "--steps",
        "3",
        "--min-seconds",
        "0",
        "--json",
    ]
    assert cli.main(argv) == 0
    rows = json.loads(capsys.readouterr().out)
    keys = {
        "preset",
        "backend",
        "path",
        "num_envs",
        "agent_steps_per_s",
        "raw_agent_steps_per_s",
        "ratio",
    }
    assert [r["path"] for r in rows] == ["pettingzoo", "batched"]
    for r in rows:
        assert set(r) == keys
        assert r["agent_steps_per_s"] > 0 and r["raw_agent_steps_per_s"] > 0
        assert abs(r["ratio"] - r["agent_steps_per_s"] / r["raw_agent_steps_per_s"]) < 1e-9


def test_raw_physics_drives_the_scene_with_the_envs_own_controls():
    """The raw-physics baseline steps the scene as the env does: the controls of
    random actions through the task's mapping (drones held at cruise altitude,
    not sent to random depths), each held over a control step's substeps."""
    env = make_batch("coverage-4ag", 3)
    state, _ = env.reset(jax.random.PRNGKey(0))
    controls = bench.raw_controls(env, state, n=4)
    alt = env.task.drones.ctrl[:, 2]
    lo, hi = env.task.model.actuator_ctrlrange.T
    rng = np.random.default_rng(0)
    acts = bench._random_actions(env.action_space, env.action_shape, rng, n=4)
    assert len(controls) == 4
    for c, a in zip(controls, acts, strict=True):
        assert c.shape == (3, env.task.substeps, env.task.model.nu) and c.dtype == np.float64
        np.testing.assert_array_equal(c[:, 0], env.controls(state, a))
        np.testing.assert_array_equal(c[:, -1], c[:, 0])  # held over the substeps
        np.testing.assert_allclose(c[..., alt], env.task.cfg.cruise_altitude, rtol=1e-6)
        assert np.all(c >= lo - 1e-6) and np.all(c <= hi + 1e-6)
    assert not np.array_equal(controls[0], controls[1])


def test_bench_measures_ours_and_raw_in_alternating_turns():
    """The two loops of a ratio take turns (A B B A ...), each until both have
    their steps and seconds, and each rate is its units over its own time."""
    import time

    log = []

    def loop(name, units, sleep):
        def step():
            log.append(name)
            time.sleep(sleep)
            return units

        return step

    rates = bench.timed_turns(
        {"a": loop("a", 5, 0.004), "b": loop("b", 2, 0.002)},
        n_steps=3,
        min_seconds=0.05,
        turn_seconds=0.0,  # one call per turn
    )
    assert "".join(log[:8]) == "abbaabba"
    assert log.count("a") >= 3 and log.count("b") >= 3
    assert 0.5 * 5 / 0.004 < rates["a"] <= 5 / 0.004
    assert 0.5 * 2 / 0.002 < rates["b"] <= 2 / 0.002

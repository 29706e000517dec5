"""The mjmarl command line: list, demo, bench --json."""

import json

import jax
import numpy as np
import pytest

from mjmarl import bench, cli, list_tasks, make_batch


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

    rates = bench._timed_turns(
        {"a": loop("a", 5, 0.004), "b": loop("b", 2, 0.002)},
        n_steps=3,
        min_seconds=0.05,
        turn_seconds=0.0,  # one call per turn
    )
    assert "".join(log[:8]) == "abbaabba"
    assert log.count("a") >= 3 and log.count("b") >= 3
    assert 0.5 * 5 / 0.004 < rates["a"] <= 5 / 0.004
    assert 0.5 * 2 / 0.002 < rates["b"] <= 2 / 0.002


def test_pettingzoo_rows_compare_with_peers_measured_in_the_same_turns(monkeypatch):
    """With --peers a preset's PettingZoo row carries ours / peer for LBF and
    RWARE of its agent count and the LBF-4p reference, each peer stepped in the
    same turns; one env per peer id serves every preset; a peer that cannot be
    made is logged once and left out."""
    import sys
    import time
    import types

    made = []

    def fake_stepper(env_id):
        if env_id.startswith("rware"):
            raise ValueError(f"no layout {env_id}")
        made.append(env_id)

        def step():
            time.sleep(0.001)
            return 2

        return step

    for name in ("lbforaging", "rware"):
        monkeypatch.setitem(sys.modules, name, types.ModuleType(name))
    monkeypatch.setattr(bench, "gym_peer_stepper", fake_stepper)
    logged = []
    cache = {}
    peers = bench.companion_peers(2, cache, logged.append)
    assert list(peers) == ["Foraging-15x15-2p-4f-v3", bench.REFERENCE_PEER]
    assert len(logged) == 1 and "rware-small-2ag-v2" in logged[0]
    assert list(bench.companion_peers(2, cache, logged.append)) == list(peers)
    assert len(logged) == 1 and made == list(peers)  # cached, not made again

    row = bench.bench_pettingzoo("picking-2ag-easy", 5, 0.2, peers)
    assert set(row.peer_ratios) == set(peers)
    for ratio in row.peer_ratios.values():
        # the fake peer gives at most 2000 agent-steps/s (a 1 ms sleep per 2)
        assert row.agent_steps_per_s / 2000 <= ratio < row.agent_steps_per_s / 500
    assert bench.bench_pettingzoo("picking-2ag-easy", 5, 0.05).peer_ratios is None


def test_bench_peers_use_the_agent_count_of_the_presets_as_run(monkeypatch):
    """``--set n_agents=3`` changes the agent count of the peers: those measured
    in turns and the peer rows at the end (which once took each preset's default
    count, so ``bench --peers --set n_agents=3`` compared 3 robots with 2-agent
    peers)."""
    turns, ends = [], []
    monkeypatch.setattr(bench, "companion_peers", lambda n, cache, log=print: turns.append(n) or {})
    monkeypatch.setattr(
        bench, "bench_pettingzoo", lambda p, *a, **k: bench.Row(p, "cpu", "pettingzoo", 1, 1.0)
    )
    monkeypatch.setattr(bench, "bench_peers", lambda n, *a, **k: ends.append(n) or [])
    bench.run(["picking-2ag-easy"], [], 1, peers=True, log=lambda s: None)
    bench.run(["picking-2ag-easy"], [], 1, peers=True, log=lambda s: None, n_agents=3)
    assert turns == [2, 3] and ends == [2, 3]


def test_bench_peers_measure_every_installed_peer():
    """Each peer of ``bench --peers`` that is installed gives a row; mpe2 1.2
    renamed simple_spread_v3 to _v4, which once made the MPE row vanish as
    "not installed" (skipped in CI, which installs no peers)."""
    pytest.importorskip("mpe2")
    logged = []
    rows = bench.bench_peers(2, [1], steps=3, min_seconds=0, log=logged.append)
    names = {r.backend for r in rows}
    assert "mpe2" in names, logged
    mpe = next(r for r in rows if r.backend == "mpe2")
    assert mpe.preset == f"{bench._mpe_spread()[0]}-2ag" and mpe.agent_steps_per_s > 0

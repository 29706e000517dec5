"""benchmarks/peers.py: peer simulators measured in the same turns as ours, and their rows."""

import pytest

from mjmarl.tools import bench

from ..helpers import load_benchmark

peers_mod = load_benchmark("peers")


def test_pettingzoo_rows_compare_with_peers_measured_in_the_same_turns(monkeypatch):
    """With peers a preset's PettingZoo row carries ours / peer for LBF and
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
    monkeypatch.setattr(peers_mod, "gym_peer_stepper", fake_stepper)
    logged = []
    cache = {}
    peers = peers_mod.companion_peers(2, cache, logged.append)
    assert list(peers) == ["Foraging-15x15-2p-4f-v3", peers_mod.REFERENCE_PEER]
    assert len(logged) == 1 and "rware-small-2ag-v2" in logged[0]
    assert list(peers_mod.companion_peers(2, cache, logged.append)) == list(peers)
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
    count, so ``peers.py --set n_agents=3`` compared 3 robots with 2-agent
    peers)."""
    turns, ends = [], []
    monkeypatch.setattr(
        peers_mod, "companion_peers", lambda n, cache, log=print: turns.append(n) or {}
    )
    monkeypatch.setattr(
        bench, "bench_pettingzoo", lambda p, *a, **k: bench.Row(p, "cpu", "pettingzoo", 1, 1.0)
    )
    monkeypatch.setattr(peers_mod, "bench_peers", lambda n, *a, **k: ends.append(n) or [])
    bench.run(["picking-2ag-easy"], [], 1, peers=peers_mod.Peers(), log=lambda s: None)
    bench.run(["picking-2ag-easy"], [], 1, peers=peers_mod.Peers(), log=lambda s: None, n_agents=3)
    assert turns == [2, 3] and ends == [2, 3]


def test_bench_peers_measure_every_installed_peer():
    """Each peer of ``benchmarks/peers.py`` that is installed gives a row; mpe2 1.2
    renamed simple_spread_v3 to _v4, which once made the MPE row vanish as
    "not installed" (skipped in CI, which installs no peers)."""
    pytest.importorskip("mpe2")
    logged = []
    rows = peers_mod.bench_peers(2, [1], steps=3, min_seconds=0, log=logged.append)
    names = {r.backend for r in rows}
    assert "mpe2" in names, logged
    mpe = next(r for r in rows if r.backend == "mpe2")
    assert mpe.preset == f"{peers_mod._mpe_spread()[0]}-2ag" and mpe.agent_steps_per_s > 0


def test_peers_script_runs_mjmarl_bench_with_the_peer_hooks(monkeypatch, capsys):
    """``python benchmarks/peers.py ARGS`` is ``mjmarl bench ARGS`` plus the peers:
    the preset's PettingZoo row carries the ratios to the loops measured in its
    turns, and the peer rows follow the preset's rows in the JSON."""

    class FakePeers:
        def companions(self, n_agents, log=print):
            return {f"fake-{n_agents}p": lambda: n_agents}

        def rows(self, n_agents, num_envs_list, steps, min_seconds, log=print):
            return [bench.Row(f"fake-{n_agents}p", "fake", "gym", 1, 123.0)]

    monkeypatch.setattr(peers_mod, "Peers", FakePeers)
    argv = ["picking-2ag-easy", "--num-envs", "2", "--steps", "2", "--min-seconds", "0.05"]
    assert peers_mod.main([*argv, "--json"]) == 0
    import json

    rows = json.loads(capsys.readouterr().out)
    assert [r["path"] for r in rows] == ["pettingzoo", "batched", "gym"]
    assert set(rows[0]["peer_ratios"]) == {"fake-2p"} and rows[0]["peer_ratios"]["fake-2p"] > 0
    assert rows[2]["agent_steps_per_s"] == 123.0

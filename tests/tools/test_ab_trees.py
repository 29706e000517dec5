"""benchmarks/ab_trees.py: two trees measured in alternating turns, ratios per round."""

import json

from ..helpers import load_benchmark

ab = load_benchmark("ab_trees")


def test_alternating_order_and_ratios_per_round(monkeypatch, tmp_path):
    calls = []
    rates = {"a": iter([100.0, 110.0, 90.0]), "b": iter([50.0, 66.0, 45.0])}

    def fake(tree, bench_args, peers):
        which = "a" if tree.name == "A" else "b"
        calls.append(which)
        rate = next(rates[which])
        row = {"preset": "p", "backend": "cpu", "path": "pettingzoo", "num_envs": 1}
        return [{**row, "agent_steps_per_s": rate, "peer_ratios": {"lbf": rate / 100}}]

    monkeypatch.setattr(ab, "bench_once", fake)
    (tmp_path / "A").mkdir()
    (tmp_path / "B").mkdir()
    out = tmp_path / "ab.json"
    argv = [str(tmp_path / "A"), str(tmp_path / "B"), "--rounds", "3", "--out", str(out)]
    assert ab.main([*argv, "--", "p", "--num-envs", "1"]) == 0
    assert calls == ["a", "b", "b", "a", "a", "b"]  # each tree first in turn
    doc = json.loads(out.read_text())
    key = "p cpu pettingzoo B=1"
    assert doc["ratios_b_over_a"][key] == [0.5, 0.6, 0.5]
    assert doc["median_ratio_b_over_a"][key] == 0.5
    assert doc["peer_ratios"][key]["lbf"] == {"a": [1.0, 1.1, 0.9], "b": [0.5, 0.66, 0.45]}

"""benchmarks/interleaved.py: every loop measured in every round, ratios of the same rounds."""

import json

import pytest

from ..helpers import load_benchmark

pytest.importorskip("lbforaging")
pytest.importorskip("rware")


def test_rounds_and_ratios(tmp_path):
    load_benchmark("peers")
    mod = load_benchmark("interleaved")
    out = tmp_path / "r.json"
    peers = ["Foraging-15x15-4p-4f-v3", "rware-tiny-2ag-v2"]
    argv = ["picking-2ag-easy", "--rounds", "3", "--seconds", "0.05", "--out", str(out)]
    assert mod.main(argv + [x for p in peers for x in ("--peer", p)]) == 0
    doc = json.loads(out.read_text())
    rates = doc["agent_steps_per_s"]
    assert set(rates) == {"picking-2ag-easy", *peers}
    assert all(len(v) == 3 and min(v) > 0 for v in rates.values())
    for peer in peers:
        ratio = doc["ratios"][f"picking-2ag-easy / {peer}"]
        ours = rates["picking-2ag-easy"]
        assert ratio == pytest.approx([a / b for a, b in zip(ours, rates[peer], strict=True)])
    assert doc["meta"]["platform"] == "cpu" and "interleaved.py" in doc["command"]
    with pytest.raises(SystemExit):
        mod.main(["picking-2ag-easy", "--peer", peers[0], "--rounds", "0", "--out", str(out)])

"""benchmarks/interleaved.py: every loop measured in every round, ratios of the same rounds."""

import importlib.util
import json
from pathlib import Path

import pytest

pytest.importorskip("lbforaging")
pytest.importorskip("rware")

ROOT = Path(__file__).resolve().parents[1]


def test_rounds_and_ratios(tmp_path):
    spec = importlib.util.spec_from_file_location("interleaved", ROOT / "benchmarks/interleaved.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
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

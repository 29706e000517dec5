"""benchmarks/ingest_training.py: GPU training runs land in benchmarks/results/training whole."""

import importlib.util
import json
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
spec = importlib.util.spec_from_file_location("ingest", ROOT / "benchmarks" / "ingest_training.py")
ingest = importlib.util.module_from_spec(spec)
spec.loader.exec_module(ingest)

ITEM = "delivery-tiny-2ag mappo 0.99 70 100 40000000 --ent-coef 0.01"
SHAPED = "picking-4ag ippo 0.97 60 90 1000 --set shaping=1.0"


def _fake_out(tmp: Path) -> Path:
    out = tmp / "out"
    run = out / "mappo-delivery-tiny-2ag"
    run.mkdir(parents=True)
    (run / "summary.json").write_text(json.dumps({"eval_team_return_mean": 3.5}))
    (run / "metrics.jsonl").write_text('{"step": 1}\n')
    (run / "checkpoint.msgpack").write_bytes(b"x")
    log = [f"update {i}" for i in range(20)] + ["  eval team return 3.500"]
    (out / "mappo-delivery-tiny-2ag.log").write_text("\n".join(log) + "\n")
    # a run its timeout killed: a folder and a log, no summary
    (out / "ippo-picking-4ag-shaped").mkdir()
    (out / "ippo-picking-4ag-shaped.log").write_text("Killed\n")
    return out


def test_runs_are_copied_with_their_command_card_and_log_tail(tmp_path):
    dest = tmp_path / "training"
    done = ingest.ingest(_fake_out(tmp_path), "NVIDIA H100", "2026-12-19", [ITEM, SHAPED], dest)
    assert done == ["mappo-delivery-tiny-2ag"]
    got = dest / "mappo-delivery-tiny-2ag"
    assert sorted(p.name for p in got.iterdir()) == ["log.txt", "metrics.jsonl", "summary.json"]
    assert json.loads((got / "summary.json").read_text()) == {"eval_team_return_mean": 3.5}
    head, *tail = (got / "log.txt").read_text().splitlines()
    assert head.startswith("$ python3 training/train_mappo.py delivery-tiny-2ag --algo mappo ")
    assert "--total-timesteps 40000000 --time-limit 70 --gamma 0.99" in head
    assert head.endswith(
        "--ent-coef 0.01   # NVIDIA H100 (device tool), 2026-12-19, benchmarks/gpu_train.sh"
    )
    assert tail[-1] == "  eval team return 3.500" and len(tail) == 8
    # the killed run is left out entirely, and no temporary folder is left behind
    assert sorted(p.name for p in dest.iterdir()) == ["mappo-delivery-tiny-2ag"]


def test_runs_of_a_parallel_call_say_they_shared_the_card(tmp_path):
    dest = tmp_path / "training"
    ingest.ingest(_fake_out(tmp_path), "NVIDIA H200", "2026-12-20", [ITEM, SHAPED], dest, True)
    head = (dest / "mappo-delivery-tiny-2ag" / "log.txt").read_text().splitlines()[0]
    assert head.endswith(
        "# NVIDIA H200 (device tool), 2026-12-20, "
        "PARALLEL=1 benchmarks/gpu_train.sh, 2 runs at once on the card"
    )


def test_variants_are_named_as_gpu_train_names_them():
    assert ingest.run_name(SHAPED)[0] == "ippo-picking-4ag-shaped"
    assert ingest.run_name(ITEM)[0] == "mappo-delivery-tiny-2ag"
    agru = "coverage-4ag mappo 0.99 80 160 1 --critic-input agent-specific --recurrent"
    assert ingest.run_name(agru)[0] == "mappo-as-gru-coverage-4ag"
    cam = "picking-4ag-camera mappo 0.99 400 540 1 --backend warp --num-seeds 1 --seed 2"
    assert ingest.run_name(cam)[0] == "mappo-picking-4ag-camera-s2"
    assert ingest.run_name("picking-4ag ippo 0.99 80 160 1 --curriculum c.toml")[0] == (
        "ippo-cur-picking-4ag"
    )


def test_gpu_train_asks_ingest_for_its_folder_names(capsys):
    """One source of the naming rules: gpu_train.sh calls ``ingest_training.py --name``."""
    script = (ROOT / "benchmarks" / "gpu_train.sh").read_text()
    assert 'python3 benchmarks/ingest_training.py --name "$1"' in script
    assert ingest.main(["--name", "picking-4ag", "mappo", "0.99", "80", "160", "1"]) == 0
    assert capsys.readouterr().out == "mappo-picking-4ag\n"


def test_command_line_has_the_options_gpu_train_passes():
    script = (ROOT / "benchmarks" / "gpu_train.sh").read_text()
    theirs = set(
        re.findall(
            r"(--[a-z-]+)", script.split("python3 training/train_mappo.py", 1)[1].split(">", 1)[0]
        )
    )
    ours = set(re.findall(r"(--[a-z-]+)", ingest.command_line(*ingest.run_name(ITEM))))
    assert theirs and theirs <= ours

"""training/results.py: the results table pools seeds correctly and keeps the prose."""

import importlib.util
import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
spec = importlib.util.spec_from_file_location(
    "mjmarl_training_results", ROOT / "training" / "results.py"
)
results = importlib.util.module_from_spec(spec)
sys.modules["mjmarl_training_results"] = results  # dataclasses look their module up
spec.loader.exec_module(results)


def _mappo_dir(tmp: Path, name="mappo-run", finals=(0.8, 0.9, 1.0)) -> Path:
    d = tmp / name
    d.mkdir()
    k = len(finals)
    summary = {
        "preset": "picking-4ag",
        "algo": "mappo",
        "backend": "mjx",
        "seeds": list(range(k)),
        "updates": 10,
        "finished": False,
        "env_steps_per_seed": 655360,
        "wall_time_s": 70.0,
        "env_steps_per_s": 9362.3,
        "eval_team_return_mean": sum(finals) / k,
        "eval_team_return_per_seed": list(finals),
    }
    (d / "summary.json").write_text(json.dumps(summary))
    lines = [
        {"step": s, "time": s / 1e4, "charts/episode_return": 0.1 * j}
        | {f"seed{i}/episode_return": 0.1 * j + 0.01 * i for i in range(k)}
        for j, s in enumerate((65536, 131072, 196608))
    ]
    (d / "metrics.jsonl").write_text("\n".join(map(json.dumps, lines)) + "\n{cut")
    return d


def _sb3_dir(tmp: Path, seed: int, final: float) -> Path:
    d = tmp / f"sb3-s{seed}"
    d.mkdir()
    run = {"algo": "sb3-ppo", "preset": "picking-4ag", "seed": seed, "slots": 64}
    run["config"] = {"num_envs": 16}
    (d / "run.json").write_text(json.dumps(run))
    lines = [
        {"step": 0, "time": 1.0, "baseline/random_team_return": 0.1},
        {"step": 4000, "time": 5.0, "eval/team_return": 0.2},
        {"step": 8000, "time": 9.0, "eval/team_return": final, "eval/team_return_std": 0.1},
    ]
    (d / "metrics.jsonl").write_text("\n".join(map(json.dumps, lines)))
    return d


def test_seeds_pool_into_one_row_per_method(tmp_path):
    dirs = [_mappo_dir(tmp_path), _sb3_dir(tmp_path, 0, 0.4), _sb3_dir(tmp_path, 1, 0.6)]
    runs = results.pool(dirs)
    assert set(runs) == {("picking-4ag", "mappo", "mjx"), ("picking-4ag", "sb3-ppo", "cpu")}
    m = runs[("picking-4ag", "mappo", "mjx")]
    assert m.finals == [0.8, 0.9, 1.0]
    assert [len(c) for c in m.curves] == [3, 3, 3]  # the cut last line is skipped
    assert m.curves[2][0] == (65536, pytest.approx(0.02))
    assert m.env_steps_per_s == [pytest.approx(9362.3)]  # summary.json: of all 3 seeds
    s = runs[("picking-4ag", "sb3-ppo", "cpu")]
    assert s.finals == [0.4, 0.6]
    assert s.env_steps == [2000, 2000]  # SB3 logs agent-steps: 8000 / 4 agents
    assert s.curves[0] == [(1000, 0.2), (2000, 0.4)]
    base = {
        ("picking-4ag", "random"): {"mean_return": 0.059, "std_return": 0.091, "episodes": 20}
        | {"max_return": 1.0}
    }
    text = results.table(runs, base, expect=["ippo"])
    rows = [r for r in text.splitlines() if r.startswith("| picking-4ag")]
    assert [r.split(" | ")[1] for r in rows] == ["random", "sb3-ppo", "ippo", "mappo"]
    assert "0.900 ± 0.082" in rows[3] and "3 seeds" in rows[3]
    assert "0.500 ± 0.100" in rows[1] and "2 seeds" in rows[1]
    assert "0.059 ± 0.091" in rows[0] and "not run yet" in rows[2]


def test_runs_on_different_devices_are_separate_rows(tmp_path):
    gpu = _mappo_dir(tmp_path, "gpu", finals=(0.8, 0.9, 1.0))
    cpu = _mappo_dir(tmp_path, "cpu", finals=(0.5, 0.7, 0.6))
    s = json.loads((cpu / "summary.json").read_text())
    (cpu / "summary.json").write_text(json.dumps(s | {"backend": "cpu"}))
    runs = results.pool([gpu, cpu])
    assert set(runs) == {("picking-4ag", "mappo", "mjx"), ("picking-4ag", "mappo", "cpu")}
    rows = results.table(runs, {}, expect=["mappo@mjx", "ippo@mjx", "ippo"]).splitlines()[2:]
    cells = [[c.strip() for c in r.split("|")[1:-1]] for r in rows]
    assert [(c[1], c[2], c[-1]) for c in cells] == [
        ("ippo", "not run yet", "-"),
        ("ippo", "not run yet", "mjx"),
        ("mappo", "0.600 ± 0.082", "cpu"),
        ("mappo", "0.900 ± 0.082", "mjx"),
    ]
    # a CPU run does not stand in for the GPU run asked for
    only_cpu = results.table(results.pool([cpu]), {}, expect=["mappo@mjx"]).splitlines()[2:]
    assert len(only_cpu) == 2 and "not run yet" in only_cpu[1] and "cpu" in only_cpu[0]


def test_a_camera_preset_is_expected_on_a_backend_with_cameras(tmp_path):
    # MJX has no cameras: a camera preset's mappo@mjx is asked for on warp, and a
    # warp run meets it (no "not run yet" row for a run the backend would refuse)
    warp = _mappo_dir(tmp_path, "warp", finals=(0.479,))
    s = json.loads((warp / "summary.json").read_text())
    (warp / "summary.json").write_text(
        json.dumps(s | {"backend": "warp", "preset": "picking-4ag-camera"})
    )
    rows = results.table(results.pool([warp]), {}, expect=["ippo@mjx", "mappo@mjx"])
    cells = [[c.strip() for c in r.split("|")[1:-1]] for r in rows.splitlines()[2:]]
    assert [(c[0], c[1], c[2], c[-1]) for c in cells] == [
        ("picking-4ag-camera", "ippo", "not run yet", "warp"),
        ("picking-4ag-camera", "mappo", "0.479 ± 0.000", "warp"),
    ]
    assert results._device_for("picking-4ag", "mjx") == "mjx"  # no camera: unchanged
    assert results._device_for("no-such-preset", "mjx") == "mjx"  # an old folder's name


def test_a_shaped_run_is_its_own_method_with_its_task_return_curve(tmp_path):
    plain = _mappo_dir(tmp_path, "plain", finals=(0.1, 0.2, 0.3))
    shaped = _mappo_dir(tmp_path, "shaped", finals=(0.5, 0.6, 0.7))
    s = json.loads((shaped / "summary.json").read_text())
    (shaped / "summary.json").write_text(json.dumps(s | {"shaping_terms": ["progress"]}))
    lines = [
        {"step": 65536, "charts/episode_return": 3.0, "charts/task_return": 0.5}
        | {f"seed{i}/episode_return": 3.0 for i in range(3)}
        | {f"seed{i}/task_return": 0.5 + 0.1 * i for i in range(3)}
    ]
    (shaped / "metrics.jsonl").write_text("\n".join(map(json.dumps, lines)))
    runs = results.pool([plain, shaped])
    assert set(runs) == {("picking-4ag", "mappo", "mjx"), ("picking-4ag", "mappo+shaping", "mjx")}
    r = runs[("picking-4ag", "mappo+shaping", "mjx")]
    assert r.finals == [0.5, 0.6, 0.7]
    assert r.curves == [[(65536, 0.5)], [(65536, pytest.approx(0.6))], [(65536, 0.7)]]
    rows = results.table(runs, {}, expect=[]).splitlines()[2:]
    assert [r.split(" | ")[1] for r in rows] == ["mappo", "mappo+shaping"]


def test_splice_keeps_prose_and_replaces_only_the_block():
    doc = "# Results\n\nintro\n\n<!-- results:begin -->\nold\n<!-- results:end -->\n\noutro\n"
    new = results.splice(doc, "new table\n")
    assert new.startswith("# Results\n\nintro\n\n<!-- results:begin -->\nnew table\n")
    assert new.endswith("<!-- results:end -->\n\noutro\n") and "old" not in new
    assert results.splice("", "t\n") == "<!-- results:begin -->\nt\n<!-- results:end -->\n"
    assert results.splice("prose\n", "t\n").startswith("prose\n\n<!-- results:begin -->")


def test_a_directory_without_runs_is_an_error(tmp_path):
    with pytest.raises(ValueError, match="neither summary.json"):
        results.read_run(tmp_path)
    d = _mappo_dir(tmp_path)
    s = json.loads((d / "summary.json").read_text())
    del s["eval_team_return_per_seed"]
    (d / "summary.json").write_text(json.dumps(s))
    with pytest.raises(ValueError, match="no final evaluation"):
        results.read_run(d)


def test_main_writes_table_and_plots(tmp_path):
    pytest.importorskip("matplotlib")
    d = _mappo_dir(tmp_path)
    out = tmp_path / "docs" / "results.md"
    out.parent.mkdir()
    out.write_text("# Results\n\nkept\n")
    assert results.main([str(d), "--out", str(out), "--plots", str(tmp_path / "docs" / "png")]) == 0
    text = out.read_text()
    assert text.startswith("# Results\n\nkept\n\n<!-- results:begin -->")
    assert "![picking-4ag](png/picking-4ag.png)" in text
    png = (tmp_path / "docs" / "png" / "picking-4ag.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"


def test_gpu_table_lists_ours_raw_and_vmas_rows(tmp_path):
    spec = importlib.util.spec_from_file_location(
        "mjmarl_gpu_bench", ROOT / "benchmarks" / "gpu.py"
    )
    gpu = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gpu)
    rows = [
        {"preset": "picking-4ag", "backend": "mjx", "path": "rollout", "num_envs": 16384}
        | {"agent_steps_per_s": 1.2e7, "raw_agent_steps_per_s": 1.5e7, "ratio": 0.8}
        | {"compile_s": 12.34, "peak_gpu_mem_mb": 2048.0, "device": "NVIDIA H100"},
        {"preset": "simple_spread-4ag", "backend": "vmas", "path": "batched", "num_envs": 16384}
        | {"agent_steps_per_s": 3e6, "raw_agent_steps_per_s": None, "ratio": None},
    ]
    f = tmp_path / "gpu.json"
    f.write_text(json.dumps({"meta": {}, "rows": rows}))
    lines = gpu.table([f]).splitlines()
    assert lines[2] == (
        "| picking-4ag | mjx | 16,384 | 12,000,000 | 15,000,000 | 0.80 | - | - | 12.3 | 2,048 "
        "| NVIDIA H100 |"
    )
    assert lines[3] == (
        "| VMAS simple_spread-4ag | vmas | 16,384 | 3,000,000 | - | - | - | - | - | - | - |"
    )
    # a warp row with MuJoCo Warp's own loop (--native): ours / native too
    warp = rows[0] | {"backend": "warp", "raw_native_agent_steps_per_s": 2.4e7}
    f.write_text(json.dumps({"meta": {}, "rows": [warp]}))
    cells = gpu.table([f]).splitlines()[2].split(" | ")
    assert cells[1] == "warp" and cells[6:8] == ["24,000,000", "0.50"], cells
    # peaks are the process's high-water mark: a row that did not raise it is a bound
    more = [rows[0] | {"peak_gpu_mem_mb": 4096.0}, rows[0] | {"peak_gpu_mem_mb": 4096.0}]
    f.write_text(json.dumps({"meta": {}, "rows": [rows[0], *more]}))
    peaks = [ln.split(" | ")[9] for ln in gpu.table([f]).splitlines()[2:]]
    assert peaks == ["2,048", "4,096", "<= 4,096"]
    # `--table benchmarks/results/gpu-*.json` also globs gpu_profile.py's results
    # (variants, no backend): they are left out, not a KeyError
    prof = tmp_path / "gpu-profile.json"
    prof.write_text(json.dumps({"meta": {}, "rows": [{"preset": "picking-4ag", "variant": "x"}]}))
    assert gpu.table([prof, f]) == gpu.table([f])
    # rows measured with --set overrides name them: they are not the shipped scene
    f.write_text(json.dumps({"meta": {}, "overrides": {"solver": "cg"}, "rows": rows}))
    names = [ln.split(" | ")[0] for ln in gpu.table([f]).splitlines()[2:]]
    assert names == ["| picking-4ag (`solver=cg`)", "| VMAS simple_spread-4ag"]


def test_sb3_run_folder_of_summary_json_pools_with_older_run_json(tmp_path):
    """An SB3 run folder of today (summary.json, metrics in agent-steps) reads as the
    older run.json folders did: one seed, its evaluations as the curve in env steps."""
    old = _sb3_dir(tmp_path, 0, 0.5)
    new = tmp_path / "sb3-new"
    new.mkdir()
    summary = {
        "preset": "picking-4ag", "algo": "sb3-ppo", "backend": "cpu", "seeds": [1],
        "step_unit": "agent_steps", "n_agents": 4, "env_steps_per_seed": 2000,
        "wall_time_s": 9.0, "env_steps_per_s": 222.0, "shaping_terms": [],
        "eval_team_return_per_seed": [0.7],
    }  # fmt: skip
    (new / "summary.json").write_text(json.dumps(summary))
    lines = [
        {"step": 0, "time": 1.0, "baseline/random_team_return": 0.1},
        {"step": 4000, "time": 5.0, "eval/team_return": 0.3},
        {"step": 8000, "time": 9.0, "eval/team_return": 0.7},
    ]
    (new / "metrics.jsonl").write_text("\n".join(map(json.dumps, lines)))
    runs = results.pool([old, new])
    (run,) = runs.values()
    assert run.key == ("picking-4ag", "sb3-ppo", "cpu")
    assert run.finals == [0.5, 0.7]
    assert run.curves[1] == [(1000, 0.3), (2000, 0.7)]
    assert run.env_steps == [2000, 2000]


def test_agent_specific_and_curriculum_runs_are_methods_of_their_own(tmp_path):
    """``--critic-input agent-specific`` is ALGO+as, ``--recurrent`` +gru; a curriculum run is
    ALGO+curriculum, its
    curve the task return where a shaped stage logged one, else the episode return."""
    a = _mappo_dir(tmp_path, "as")
    s = json.loads((a / "summary.json").read_text())
    args = {"critic_input": "agent-specific", "recurrent": True}
    (a / "summary.json").write_text(json.dumps(s | {"args": args}))
    c = _mappo_dir(tmp_path, "cur", finals=(2.0,))
    s = json.loads((c / "summary.json").read_text())
    s |= {"algo": "cppo-cfb", "shaping_terms": [], "args": {"curriculum": "x.toml"}}
    (c / "summary.json").write_text(json.dumps(s))
    lines = [
        {"step": 1, "charts/episode_return": 5.0, "charts/task_return": 1.0},  # shaped stage
        {"step": 2, "charts/episode_return": 2.0},  # the target
    ]
    (c / "metrics.jsonl").write_text("\n".join(map(json.dumps, lines)))
    runs = results.pool([a, c])
    assert set(runs) == {
        ("picking-4ag", "mappo+as+gru", "mjx"),
        ("picking-4ag", "cppo-cfb+curriculum", "mjx"),
    }
    assert runs[("picking-4ag", "cppo-cfb+curriculum", "mjx")].curves == [[(1, 1.0), (2, 2.0)]]

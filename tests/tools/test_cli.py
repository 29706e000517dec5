"""The mjmarl command line: list, demo, bench, train --help, view, preset-file errors."""

import json
import os
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import jax
import numpy as np
import pytest

import mjmarl
from mjmarl import list_tasks, make_batch
from mjmarl.tools import bench, cli

ROOT = Path(__file__).resolve().parents[2]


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
    out, err = capsys.readouterr()
    rows = json.loads(out)  # stdout is the JSON alone
    # progress on stderr, a line before each measurement
    assert "[1/2] picking-2ag-easy cpu pettingzoo B=1" in err
    assert "[2/2] picking-2ag-easy cpu batched B=2" in err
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


@pytest.mark.slow
def test_bench_counts_the_camera_frames_of_a_camera_preset():
    """frames/s = B x N x env-steps/s: one camera per agent renders every step."""
    rows = [
        bench.bench_pettingzoo("picking-2ag-camera-small", 2, 0.0),
        bench.bench_batched("picking-2ag-camera-small", 3, 2, 1, 0.0),
    ]
    for r in rows:
        assert r.camera_frames_per_s == r.agent_steps_per_s > 0
        assert r.as_dict()["camera_frames_per_s"] == r.camera_frames_per_s
    assert bench.camera_frames(make_batch("picking-2ag-easy", 1), 5.0) is None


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


def test_bench_says_what_it_measures_before_each_measurement(monkeypatch):
    """``progress`` comes before each measurement (k of n), rows after it."""
    events = []

    def fake(path):
        def measure(preset, *args, **kw):
            B = 1 if path == "pettingzoo" else args[0]
            events.append(("measure", preset, path, B))
            return bench.Row(preset, "cpu", path, B, 1.0, 1.0, 1.0, n_agents=2)

        return measure

    monkeypatch.setattr(bench, "bench_pettingzoo", fake("pettingzoo"))
    monkeypatch.setattr(bench, "bench_batched", fake("batched"))
    rows = bench.run(
        ["p", "q"],
        [2, 8],
        1,
        log=lambda s: events.append(("row",)),
        progress=lambda s: events.append(("progress", s)),
    )
    assert len(rows) == 6
    kinds = [e[0] for e in events]
    assert kinds == ["progress", "measure", "row"] * 6
    lines = [e[1] for e in events if e[0] == "progress"]
    assert lines[0].startswith("# [1/6] p cpu pettingzoo B=1:")
    assert lines[5].startswith("# [6/6] q cpu batched B=8:")
    measured = [e[1:] for e in events if e[0] == "measure"]
    assert measured[2] == ("p", "batched", 8) and measured[3] == ("q", "pettingzoo", 1)


def test_train_help_lists_the_algorithms_and_how_to_see_their_flags(capsys):
    for flag in ("--help", "-h"):
        assert cli.main(["train", flag]) == 0
        out = capsys.readouterr().out
        for algo in ("mappo", "ippo", "sb3-ppo"):
            assert f"  {algo}  " in out, algo
        assert "mjmarl train PRESET --algo ALGO -h" in out
    assert cli.main(["train"]) == 2  # no preset: the help, and an error status


def test_demo_takes_config_overrides(capsys):
    argv = ["demo", "picking-2ag-easy", "--set", "max_steps=7", "--set", "n_items=1"]
    assert cli.main(argv) == 0
    assert "7 steps" in capsys.readouterr().out  # the episode ended at max_steps
    assert cli.main(["demo", "picking-2ag-easy", "--set", "max_step=7"]) == 2
    err = capsys.readouterr().err
    assert "unknown config key 'max_step'" in err and "Did you mean 'max_steps'" in err
    assert cli.main(["demo", "picking-2ag-easy", "--set", "max_steps"]) == 2
    assert "KEY=VALUE" in capsys.readouterr().err


def test_a_binary_preset_file_is_an_error_naming_the_file(tmp_path, capsys):
    garbage = tmp_path / "garbage.toml"
    garbage.write_bytes(bytes([0xE7, 0x00, 0x9F, 0xFF, 0x41]) * 20)
    video = str(tmp_path / "v.mp4")
    for cmd in (["eval"], ["demo"], ["record", "--video", video], ["bench"], ["train"]):
        assert cli.main([cmd[0], str(garbage), *cmd[1:]]) == 2, cmd
        err = capsys.readouterr().err
        assert f"preset file {garbage} is not a TOML text file" in err, (cmd, err)
        assert "byte 0xe7 at offset 0 is not UTF-8" in err
    with pytest.raises(ValueError, match=f"preset file {garbage} is not a TOML text file"):
        mjmarl.parallel_env(str(garbage))
    folder = tmp_path / "folder.toml"
    folder.mkdir()
    with pytest.raises(ValueError, match=f"preset file {folder} cannot be read"):
        mjmarl.make_batch(str(folder), 1)


def test_view_without_a_display_suggests_the_web_viewer(tmp_path, monkeypatch, capsys):
    rrd = tmp_path / "r.rrd"
    rrd.write_bytes(b"not opened")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(sys, "platform", "linux")
    assert cli.main(["view", str(rrd)]) == 2
    err = capsys.readouterr().err
    assert "no display" in err and f"mjmarl view {rrd} --web" in err
    assert cli.main(["view", str(tmp_path / "missing.rrd"), "--web"]) == 2
    assert "no such recording" in capsys.readouterr().err


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_view_web_serves_the_web_viewer_and_prints_its_url(tmp_path):
    """``mjmarl view R.rrd --web`` in a subprocess: the URL and the ssh forward are
    printed, the web viewer's port answers HTTP, and the process ends when terminated."""
    import rerun as rr

    rrd = tmp_path / "r.rrd"
    rec = rr.RecordingStream("mjmarl-test-view")
    rec.save(str(rrd))
    rec.log("x", rr.TextLog("hello"))
    rec.flush()
    rec.disconnect()
    port, grpc = _free_port(), _free_port()
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    cmd = [sys.executable, "-m", "mjmarl.tools.cli", "view", str(rrd), "--web"]
    cmd += ["--port", str(port), "--grpc-port", str(grpc)]
    out = dict(stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    proc = subprocess.Popen(cmd, env=env, **out)
    try:
        head = [proc.stdout.readline() for _ in range(4)]
        url = cli.web_viewer_url(port, grpc)
        # the address `rerun --serve-web` itself logs (for 127.0.0.1)
        assert url == f"http://localhost:{port}?url=rerun%2Bhttp%3A%2F%2Flocalhost%3A{grpc}%2Frelay"
        assert f"  {url}\n" in head, head
        assert f"ssh -L {port}:localhost:{port} -L {grpc}:localhost:{grpc}" in "".join(head)
        deadline = time.monotonic() + 15
        while True:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=2) as r:
                    assert r.status == 200 and b"<html" in r.read(4096).lower()
                break
            except OSError:
                assert proc.poll() is None, proc.stdout.read()
                assert time.monotonic() < deadline, "the web viewer did not answer in 15 s"
                time.sleep(0.2)
    finally:
        proc.terminate()
        proc.wait(timeout=10)
        proc.stdout.close()
    with socket.socket() as s:  # the port is free again: the server itself ended
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("127.0.0.1", port))

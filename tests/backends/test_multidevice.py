"""Data parallelism over devices (mjmarl.engine.multidevice, ``--devices``) on forced CPU devices.

XLA_FLAGS must be set before JAX starts, so each 4-device check runs in a
child Python process (``--xla_force_host_platform_device_count=4``) that
writes its arrays to an ``.npz`` file; the assertions run here.  MJX compiles
slowly on a CPU (~20 s per program), so each child compiles as few programs
as it can, at a low LLVM optimisation level.  Multi-host is checked with two
local processes of 2 CPU devices each under ``jax.distributed`` (no MJX).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from mjmarl.algos.mappo import Args, Runner, parse_args
from mjmarl.engine import multidevice as md

from ..helpers import run_python

PRESET = "picking-2ag-easy"
N_DEVICES = 4
CHILD_TIMEOUT = 600


def run_child(code: str, tmp_path) -> dict:
    """Run ``code`` with 4 CPU devices; ``OUT`` in it is a directory for its results.

    Returns the JSON object the code printed last.
    """
    flags = (
        f"--xla_force_host_platform_device_count={N_DEVICES} "
        # compile faster (both sides of every comparison use the same flags)
        "--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true "
        "--xla_cpu_multi_thread_eigen=false"  # see mjmarl/__init__.py
    )
    prelude = f"OUT = {str(tmp_path)!r}\n"
    code = prelude + textwrap.dedent(code)
    stdout = run_python(code, flags, CHILD_TIMEOUT, JAX_PLATFORMS="cpu", **{md.DISABLE_VAR: "0"})
    return last_json(stdout)


def last_json(stdout: str) -> dict:
    """The last JSON object that starts a line of ``stdout``.  Libraries print too,
    and C++ ones (Gloo's "[Gloo] Rank 0 is connected to 1 peer ranks") write to
    the same pipe unbuffered, so their text can follow the object on its line."""
    line = [line for line in stdout.splitlines() if line.startswith("{")][-1]
    return json.JSONDecoder().raw_decode(line)[0]


def assert_trees_close(a: dict, b: dict, what: str, rtol=1e-4, atol=1e-5):
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_allclose(a[k], b[k], rtol=rtol, atol=atol, err_msg=f"{what} {k}")


def split_npz(path) -> dict[str, dict]:
    """``{prefix: {name: array}}`` of an npz whose keys are ``prefix/name``."""
    out: dict[str, dict] = {}
    with np.load(path) as z:
        for k in z.files:
            prefix, name = k.split("/", 1)
            out.setdefault(prefix, {})[name] = z[k]
    return out


# ------------------------------------------------------------------ the trainer

TRAIN_CHILD = """
import json
import jax, numpy as np
from mjmarl.algos.ppo import checkpoint as ckpt
from mjmarl.algos.mappo import Args, Runner

base = dict(backend="mjx", num_seeds=2, num_envs=8, num_steps=8, total_timesteps=256,
            num_minibatches=2, update_epochs=2)
runners = {d: Runner("picking-2ag-easy", Args(devices=d, **base), {"max_steps": 5})
           for d in (1, 4)}
arrays, info = {}, {}

def record(prefix, tree):
    for path, x in jax.tree_util.tree_leaves_with_path(tree):
        arrays[prefix + "/" + jax.tree_util.keystr(path)] = np.asarray(x)

for d, r in runners.items():
    ts, carry = r.init()
    record(f"init{d}", ts.params)
    ts, carry, _ = r.update(ts, carry)
    if d == 4:  # checkpoint and restore between the two updates: same values, same shardings
        path = OUT + "/ckpt.msgpack"
        ckpt.save(path, r, ts, carry, 0.0)
        shardings = [x.sharding for x in jax.tree.leaves((ts, carry))]
        ts, carry, _ = ckpt.restore(path, r, ts, carry)
        info["restored_same_shardings"] = shardings == [
            x.sharding for x in jax.tree.leaves((ts, carry))]
    ts, carry, metrics = r.update(ts, carry)
    record(f"params{d}", ts.params)
    record(f"carry{d}", carry)
    record(f"metrics{d}", metrics)
    info[f"compiles{d}"] = r._update._cache_size()
    if d == 4:
        q = carry.state.phys.qpos
        info["qpos_devices"] = len(q.sharding.device_set)
        info["qpos_shards"] = sorted({tuple(s.data.shape) for s in q.addressable_shards})
        info["qpos_shape"] = list(q.shape)
        p = jax.tree.leaves(ts.params)[0]
        info["params_replicated"] = bool(p.sharding.is_fully_replicated)
        info["params_devices"] = len(p.sharding.device_set)
np.savez(OUT + "/train.npz", **arrays)
print(json.dumps(info))
"""


@pytest.mark.slow
def test_four_devices_give_the_one_device_update(tmp_path):
    """Two MAPPO updates (rollout + GAE + minibatch epochs) of 2 seeds x 8 envs.

    On 4 devices (2 envs each) the parameters, the env states and the metrics
    equal those of the same run on 1 device within float tolerance; the envs
    are really split (shards of 2 envs on 4 devices), the parameters are
    replicated, the update compiles once, and a checkpoint restores the split.
    """
    info = run_child(TRAIN_CHILD, tmp_path)
    r = split_npz(tmp_path / "train.npz")
    assert_trees_close(r["params1"], r["params4"], "params")
    assert_trees_close(r["carry1"], r["carry4"], "env carry", atol=1e-4)
    assert_trees_close(r["metrics1"], r["metrics4"], "metrics", atol=1e-4)
    # not a vacuous comparison: the updates changed the parameters
    moved = max(np.abs(r["params1"][k] - r["init1"][k]).max() for k in r["params1"])
    assert moved > 1e-3
    assert info["qpos_shape"][:2] == [2, 8] and info["qpos_devices"] == N_DEVICES
    assert info["qpos_shards"] == [[2, 8 // N_DEVICES, info["qpos_shape"][2]]]
    assert info["params_replicated"] and info["params_devices"] == N_DEVICES
    assert info["compiles1"] == 1 and info["compiles4"] == 1
    assert info["restored_same_shardings"]


# ------------------------------------------------------------------ the simulation

SIM_CHILD = """
import json
import jax, numpy as np
from mjmarl.engine import multidevice as md
from mjmarl.engine import make_batch

env = make_batch("picking-2ag-easy", 8, backend="mjx", max_steps=5)
sharded = md.ShardedBatchEnv(env, md.make_mesh(4))
act_dim = env.action_space.shape[0]

def policy(obs, key):
    return jax.random.uniform(key, obs.shape[:-1] + (act_dim,), minval=-1.0, maxval=1.0)

arrays, info = {}, {}
for name, e in (("one", env), ("four", sharded)):
    state, obs = e.reset(jax.random.PRNGKey(3))
    state, obs, traj = e.rollout(state, obs, policy, 12, jax.random.PRNGKey(4))
    for k, v in traj.items():
        arrays[f"{name}/traj_{k}"] = np.asarray(v)
    for path, x in jax.tree_util.tree_leaves_with_path((state, obs)):
        arrays[f"{name}/{jax.tree_util.keystr(path)}"] = np.asarray(x)
    if name == "four":
        info["state_devices"] = sorted({len(x.sharding.device_set) for x in jax.tree.leaves(state)})
        info["state_shards"] = sorted({x.addressable_shards[0].data.shape[0]
                                       for x in jax.tree.leaves(state)})
        r = traj["reward"]
        info["traj_devices"] = len(r.sharding.device_set)
        info["traj_shard"] = list(r.addressable_shards[0].data.shape)
np.savez(OUT + "/sim.npz", **arrays)
print(json.dumps(info))
"""


@pytest.mark.slow
def test_sharded_simulation_keeps_every_env_as_on_one_device(tmp_path):
    """8 envs split over 4 devices: 12 steps (two auto-resets: 5-step episodes) under
    random actions give per env what the unsplit batch gives, with the same keys."""
    info = run_child(SIM_CHILD, tmp_path)
    r = split_npz(tmp_path / "sim.npz")
    assert_trees_close(r["one"], r["four"], "rollout")
    assert r["one"]["traj_done"].sum() == 8 * 2  # episodes ended at steps 5 and 10
    assert info["state_devices"] == [N_DEVICES] and info["state_shards"] == [8 // N_DEVICES]
    assert info["traj_devices"] == N_DEVICES and info["traj_shard"][:2] == [12, 8 // N_DEVICES]


# ------------------------------------------------------------------ several processes

PROCESS_CHILD = """
import json, sys
from mjmarl.engine import multidevice as md
assert md.maybe_init_distributed()  # from JAX_COORDINATOR_ADDRESS, JAX_NUM_PROCESSES, ..._ID
import jax, numpy as np

mesh = md.make_mesh(0)
x = np.arange(8 * 3, dtype=np.float32).reshape(8, 3)
g = md.put(x, md.env_sharding(mesh))  # each process places its own devices' rows
y = jax.jit(lambda a: 2 * a, out_shardings=md.env_sharding(mesh))(g)
total = jax.jit(lambda a: a.sum(), out_shardings=md.replicated(mesh))(g)
try:
    md.resolve_devices(1)
    error = ""
except ValueError as e:
    error = str(e)
print(json.dumps({
    "process": jax.process_index(), "processes": jax.process_count(),
    "devices": jax.device_count(), "local": len(g.addressable_shards),
    "gathered": md.to_host(y).tolist(), "total": float(md.to_host(total)),
    "flag": md.broadcast_flag(jax.process_index() == 0), "primary": md.is_primary(),
    "error": error,
}))
"""


def test_two_processes_share_one_mesh(tmp_path):
    """jax.distributed from the JAX_* variables: 2 processes x 2 CPU devices form one
    4-device mesh; arrays placed from host values, gathered back, flags broadcast."""
    import socket

    with socket.socket() as sock:
        sock.bind(("localhost", 0))
        port = sock.getsockname()[1]
    procs = []
    for i in range(2):
        mine = ("SLURM_", "OMPI_", "JAX_", md.DISABLE_VAR)  # no launcher but this test's
        env = {k: v for k, v in os.environ.items() if not k.startswith(mine)}
        env = {
            **env,
            "XLA_FLAGS": "--xla_force_host_platform_device_count=2 "
            "--xla_cpu_multi_thread_eigen=false",
            "JAX_PLATFORMS": "cpu",
            "JAX_COORDINATOR_ADDRESS": f"localhost:{port}",
            "JAX_NUM_PROCESSES": "2",
            "JAX_PROCESS_ID": str(i),
        }
        cmd = [sys.executable, "-c", PROCESS_CHILD]
        procs.append(
            subprocess.Popen(
                cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
            )
        )
    results = []
    try:
        for proc in procs:
            out, err = proc.communicate(timeout=120)
            assert proc.returncode == 0, err[-4000:]
            results.append(last_json(out))
    finally:  # a failed process leaves the other waiting for it
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    x = np.arange(8 * 3).reshape(8, 3)
    for i, r in enumerate(results):
        assert (r["process"], r["processes"], r["devices"], r["local"]) == (i, 2, 4, 2)
        assert r["gathered"] == (2 * x).tolist() and r["total"] == x.sum()
        assert r["flag"] is True and r["primary"] == (i == 0)
        assert "a multi-host run uses every device of every process" in r["error"]


# ------------------------------------------------------------------ bad input


def test_devices_need_the_mjx_backend_and_divisible_envs():
    with pytest.raises(ValueError, match="--devices 4 needs --backend mjx"):
        Args(devices=4)
    with pytest.raises(ValueError, match="--devices 0 needs --backend mjx"):
        Args(devices=0)
    with pytest.raises(ValueError, match="--devices must be >= 0"):
        Args(backend="mjx", devices=-1)
    with pytest.raises(ValueError, match="--num-envs = 6 envs do not split evenly over 4 devices"):
        Args(backend="mjx", devices=4, num_envs=6)
    with pytest.raises(ValueError, match=r"multiple of 4 \(e\.g\. 4 or 8\)"):
        parse_args(["--backend", "mjx", "--devices", "4", "--num-envs", "6"])
    args, given = parse_args(["--backend", "mjx", "--devices", "0"])
    assert args.devices == 0 and "devices" in given


def test_more_devices_than_available_is_a_clear_error():
    n = md.resolve_devices(0)  # this process: every device there is
    assert n >= 1 and md.resolve_devices(n) == n
    with pytest.raises(ValueError, match=rf"--devices {n + 1}: only {n} JAX device.*XLA_FLAGS"):
        md.make_mesh(n + 1)
    args = Args(backend="mjx", devices=n + 1, num_envs=8 * (n + 1), total_timesteps=10**6)
    with pytest.raises(ValueError, match=rf"only {n} JAX device"):
        Runner(PRESET, args, {})
    with pytest.raises(ValueError, match="--devices must be an int >= 0"):
        md.resolve_devices(-2)


def test_sharded_env_needs_mjx_and_a_divisible_batch():
    from mjmarl.engine import make_batch

    mesh = md.make_mesh(1)
    with pytest.raises(ValueError, match="ShardedBatchEnv needs backend='mjx'"):
        md.ShardedBatchEnv(make_batch(PRESET, 2), mesh)
    with pytest.raises(ValueError, match="num_envs = 6 envs do not split evenly over 4 devices"):
        md.check_divisible(6, 4)
    md.check_divisible(8, 4)


# ------------------------------------------------------------------ multi-host start


@pytest.fixture
def no_launcher(monkeypatch):
    """No launcher variables; jax.distributed.initialize recorded instead of called."""
    for var in list(os.environ):
        if var.startswith(("SLURM_", "OMPI_", "JAX_COORDINATOR", "JAX_NUM_PROC", "JAX_PROC")):
            monkeypatch.delenv(var)
    monkeypatch.delenv(md.DISABLE_VAR, raising=False)
    calls = []
    monkeypatch.setattr(md.jax.distributed, "initialize", lambda **kw: calls.append(kw))
    monkeypatch.setattr(md.jax.distributed, "is_initialized", lambda: False)
    return calls


def test_distributed_starts_only_under_a_launcher(no_launcher, monkeypatch):
    calls = no_launcher
    assert md.launcher() is None and md.maybe_init_distributed() is False
    monkeypatch.setenv("SLURM_NTASKS", "1")  # one task (salloc / sbatch): a single process
    monkeypatch.setenv("SLURM_STEP_NODELIST", "node1")
    assert md.launcher() is None and md.maybe_init_distributed() is False
    monkeypatch.setenv("SLURM_NTASKS", "8")  # srun of 8 tasks: JAX reads SLURM's variables
    assert md.launcher() == "slurm" and md.maybe_init_distributed() is True
    assert calls == [{}]
    monkeypatch.setenv(md.DISABLE_VAR, "0")
    assert md.maybe_init_distributed() is False and len(calls) == 1


def test_distributed_from_jax_coordinator_variables(no_launcher, monkeypatch):
    calls = no_launcher
    monkeypatch.setenv("JAX_COORDINATOR_ADDRESS", "10.0.0.1:1234")
    with pytest.raises(ValueError, match="JAX_NUM_PROCESSES and JAX_PROCESS_ID"):
        md.maybe_init_distributed()
    monkeypatch.setenv("JAX_NUM_PROCESSES", "2")
    monkeypatch.setenv("JAX_PROCESS_ID", "1")
    assert md.launcher() == "jax" and md.maybe_init_distributed() is True
    assert calls == [{"num_processes": 2, "process_id": 1}]
    monkeypatch.setenv("OMPI_COMM_WORLD_SIZE", "4")
    monkeypatch.delenv("JAX_COORDINATOR_ADDRESS")
    assert md.launcher() == "ompi"

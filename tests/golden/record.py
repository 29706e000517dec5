"""Record (or check) golden trajectories: every preset, both backends, 200 steps.

``python -m tests.golden.record`` rewrites ``tests/golden/*.npz`` from the code
as it is; ``tests/engine/test_golden.py`` checks the code against them.  Recorded at
commit 205c7ec, before the redesign of issue 33, so the redesign provably keeps
behaviour: the CPU backend bit for bit, MJX within float32 tolerance.

Per preset and backend, B = 2 envs reset with ``PRNGKey(SEED)`` take 200 steps of
fixed uniform random actions (auto-reset included); stored are the rewards, the
terminated / truncated / done flags, every event array, the global state, each
step's observation checksum (sum of absolute values) and the observations
themselves at a few steps.  The PettingZoo wrapper's 200-step rollout (B = 1,
its own no-auto-reset path) is stored for the CPU backend: rewards, observation
and state checksums per step, and where episodes restarted.  Recorded with the
test processes' XLA flags (set below), which round a few float32 results of the
task logic differently from the optimised backend.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

if __name__ == "__main__":
    # the XLA flags of the test processes (tests/conftest.py): -O0 rounds a few
    # float32 results differently from the optimised backend
    os.environ["XLA_FLAGS"] = (
        "--xla_cpu_multi_thread_eigen=false --xla_backend_optimization_level=0 "
        "--xla_llvm_disable_expensive_passes=true"
    )

import jax
import numpy as np

import mjmarl

HERE = Path(__file__).resolve().parent
STEPS = 200
B = 2
SEED = 11
MJX_OBS_STEPS = (0, 1, 10, 50, 100, 199)


def actions(env, n_steps: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    if env.discrete:
        return rng.integers(0, env.action_space.n, (n_steps,) + env.action_shape).astype(np.int32)
    lo = np.broadcast_to(env.action_space.low, env.action_shape)
    hi = np.broadcast_to(env.action_space.high, env.action_shape)
    return rng.uniform(lo, hi, (n_steps,) + env.action_shape).astype(np.float32)


def _checksum(x) -> np.float64:
    if isinstance(x, list) and len({np.shape(a) for a in x}) > 1:  # agents of several groups
        x = np.concatenate([np.ravel(a) for a in x])
    return np.abs(np.asarray(x, np.float64)).sum()


def batch_trajectory(preset: str, backend: str) -> dict[str, np.ndarray]:
    env = mjmarl.make_batch(preset, B, backend=backend)
    acts = actions(env, STEPS, seed=len(preset))
    state, obs = env.reset(jax.random.PRNGKey(SEED))
    out: dict[str, list] = {"reward": [], "terminated": [], "truncated": [], "done": []}
    out["global_state"] = [np.asarray(state.global_state)]
    obs_sum, obs_at, events = [_checksum(obs)], {0: np.asarray(obs)}, {}
    for t in range(STEPS):
        state, obs, rew, term, trunc, info = env.step(state, acts[t])
        out["reward"].append(np.asarray(rew))
        out["terminated"].append(np.asarray(term))
        out["truncated"].append(np.asarray(trunc))
        out["done"].append(np.asarray(info["done"]))
        out["global_state"].append(np.asarray(state.global_state))
        for k, v in info["events"].items():
            events.setdefault(k, []).append(np.asarray(v))
        obs_sum.append(_checksum(obs))
        if t + 1 in MJX_OBS_STEPS:
            obs_at[t + 1] = np.asarray(obs)
    arrays = {k: np.stack(v) for k, v in out.items()}
    arrays.update({f"event_{k}": np.stack(v) for k, v in events.items()})
    arrays["obs_sum"] = np.array(obs_sum)
    arrays.update({f"obs_{t}": v for t, v in obs_at.items()})
    return arrays


def pettingzoo_trajectory(preset: str) -> dict[str, np.ndarray]:
    env = mjmarl.parallel_env(preset)
    rng = np.random.default_rng(len(preset) + 1)
    obs, _ = env.reset(seed=SEED)
    sums = [[_checksum([obs[a] for a in env.possible_agents]), _checksum(env.state())]]
    rewards, resets = [], []
    for _ in range(STEPS):
        if not env.agents:
            obs, _ = env.reset()
            sums.append([_checksum([obs[a] for a in env.possible_agents]), _checksum(env.state())])
            rewards.append(np.full(len(env.possible_agents), np.nan, np.float32))
            resets.append(True)
            continue
        acts = {}
        for a in env.agents:
            space = env.action_space(a)  # its group's
            acts[a] = (
                np.int64(rng.integers(space.n))
                if hasattr(space, "n")
                else rng.uniform(space.low, space.high).astype(np.float32)
            )
        obs, rew, term, trunc, _ = env.step(acts)
        sums.append([_checksum([obs[a] for a in sorted(obs)]), _checksum(env.state())])
        rewards.append(np.array([rew.get(a, np.nan) for a in env.possible_agents], np.float32))
        resets.append(False)
    return {"pz_sums": np.array(sums), "pz_reward": np.stack(rewards), "pz_reset": np.array(resets)}


def golden_presets() -> list[str]:
    """Presets with golden files: all but the camera presets (their images depend on
    the OpenGL implementation; tests/sensors/test_camera.py checks them)."""
    return [p for p in mjmarl.list_tasks() if mjmarl.make_task(p).camera is None]


def mjx_presets() -> list[str]:
    """Presets MJX runs (the wheeled robot and cameras are CPU-only)."""
    return [
        p
        for p in golden_presets()
        if getattr(mjmarl.make_task(p).cfg, "robot", "planar") != "wheeled"
    ]


def path(preset: str, backend: str) -> Path:
    return HERE / f"{preset}.{backend}.npz"


def main(argv: list[str]) -> int:
    backends = argv or ["cpu", "mjx"]
    for preset in golden_presets():
        for backend in backends:
            if backend == "mjx" and preset not in mjx_presets():
                continue
            arrays = batch_trajectory(preset, backend)
            if backend == "cpu":
                arrays.update(pettingzoo_trajectory(preset))
            np.savez_compressed(path(preset, backend), **arrays)
            print(preset, backend, "recorded", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

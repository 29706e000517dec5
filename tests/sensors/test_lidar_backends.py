"""Lidar readings agree across backends: MJX-JAX and MuJoCo Warp against MuJoCo C,
over 60 steps of the same random actions with an auto-reset in between (B = 2).

Each backend steps its own physics, so the poses drift apart by float32 rounding;
the readings are compared within ``ATOL`` (range units: 1 = ``lidar_range``) and
the hit classes must agree on all but ``CLASS_MISMATCH`` of the rays (a ray that
grazes a geom may hit on one backend and miss on the other).  The compiles (MJX
~1 min, Warp ~1 min on 2 cores) happen once per backend, in module fixtures.
The golden recordings of the lidar presets are compared too (no compile).
"""

from __future__ import annotations

import jax
import numpy as np
import pytest

import mjmarl

PRESET = "picking-4ag"
OVERRIDES = dict(lidar_rays=16, lidar_classes=True, obs="state+sensors", max_steps=40)
B, STEPS, R = 2, 60, 16
ATOL = 1e-3
CLASS_MISMATCH = 0.01


def _run(backend: str) -> tuple[np.ndarray, object]:
    env = mjmarl.make_batch(PRESET, B, backend=backend, **OVERRIDES)
    rng = np.random.default_rng(0)
    lo, hi = env.task.action_low, env.task.action_high
    acts = rng.uniform(lo, hi, (STEPS, *env.action_shape)).astype(np.float32)
    state, obs = env.reset(jax.random.PRNGKey(4))
    out = [np.asarray(obs)]
    for a in acts:
        state, obs, _, _, trunc, _ = env.step(state, a)
        out.append(np.asarray(obs))
    return np.stack(out), env


@pytest.fixture(scope="module")
def cpu():
    return _run("cpu")[0]


def _agree(got: np.ndarray, want: np.ndarray) -> None:
    d = want.shape[-1] - 2 * R
    np.testing.assert_allclose(got[..., :d], want[..., :d], atol=1e-3)  # the state part
    ranges, classes = slice(d, d + R), slice(d + R, None)
    np.testing.assert_allclose(got[..., ranges], want[..., ranges], atol=ATOL)
    assert np.mean(got[..., classes] != want[..., classes]) <= CLASS_MISMATCH
    assert np.any(want[..., classes] == 2) and np.any(want[..., classes] == 3)  # robots, items


@pytest.mark.slow
def test_mjx_lidar_agrees_with_cpu(cpu):
    got, env = _run("mjx")
    _agree(got, cpu)
    # the pure reset gives the same first readings as reset()
    keys = env.env_keys(jax.random.PRNGKey(4))
    _, obs = env.pure_reset(env.sim, keys)
    np.testing.assert_allclose(np.asarray(obs), got[0], atol=1e-6)


@pytest.mark.slow
def test_warp_lidar_agrees_with_cpu(cpu):
    pytest.importorskip("mujoco_warp")
    got, _ = _run("warp")
    _agree(got, cpu)


@pytest.mark.parametrize(
    ("preset", "steps"), [("coverage-4ag-lidar", 199), ("picking-4ag-lidar", 100)]
)
def test_golden_recordings_of_the_lidar_presets_agree_across_backends(preset, steps):
    """The CPU and MJX golden trajectories of the lidar presets (which
    tests/engine/test_golden.py pins to the code) read the same lidar: drones
    (coverage: no lidar height, a fixed heading) over all 200 steps, picking until
    its robots' contacts have drifted apart (MJX and C solve contacts differently)."""
    from ..golden.record import MJX_OBS_STEPS, path

    cpu, mjx = np.load(path(preset, "cpu")), np.load(path(preset, "mjx"))
    for t in (s for s in MJX_OBS_STEPS if s <= steps):
        np.testing.assert_allclose(mjx[f"obs_{t}"], cpu[f"obs_{t}"], atol=1e-4, err_msg=str(t))

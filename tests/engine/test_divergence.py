"""Physics divergence: detected, the env truncated and reset, observations stay finite."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from mjmarl.engine import BatchEnv
from mjmarl.engine.registry import make_task


def exploding_env(backend="cpu"):
    """picking-2ag-easy whose robots' forward actuators have an absurd control gain
    (force = 1e12 x command; the velocity feedback is unchanged, so a robot that
    is commanded nothing stays calm)."""
    task = make_task("picking-2ag-easy")
    ids = task.robots.ctrl[:, 0]
    task.model.actuator_gainprm[ids, 0] *= 1e12
    return BatchEnv(task, 2, backend)


def forward_in_env0(env):
    a = np.zeros(env.action_shape, np.float32)
    a[0, :, 0] = env.action_space.high[0]  # env 0 drives; env 1 stands still
    return a


@pytest.mark.parametrize("backend", ["cpu", pytest.param("mjx", marks=pytest.mark.slow)])
def test_divergence_truncates_and_resets_the_env(backend):
    env = exploding_env(backend)
    state, obs = env.reset(jax.random.PRNGKey(0))
    seen = False
    for _ in range(5):
        state, obs, reward, term, trunc, info = env.step(state, forward_in_env0(env))
        div = np.asarray(info["diverged"])
        assert not div[1]  # the quiet env is untouched
        assert np.isfinite(np.asarray(obs)).all() and np.isfinite(np.asarray(reward)).all()
        assert np.isfinite(env.qpos(state)).all()
        if div[0]:
            seen = True
            assert bool(np.asarray(trunc)[0]) and bool(np.asarray(info["done"])[0])
            assert np.asarray(reward)[0].sum() == 0.0
            assert int(np.asarray(state.t)[0]) == 0  # a new episode started
    assert seen
    counts = np.asarray(state.divergences)
    assert counts[0] >= 1 and counts[1] == 0


def test_silent_mujoco_reset_on_bad_control_is_reported():
    """MuJoCo C zeroes all controls on a NaN control and carries on: flagged, not hidden."""
    task = make_task("picking-2ag-easy")
    env = BatchEnv(task, 2)
    state, _ = env.reset(jax.random.PRNGKey(0))
    a = np.zeros(env.action_shape, np.float32)
    a[1, 0, 0] = np.nan  # the fast path does not check (documented)
    state, obs, reward, term, trunc, info = env.step_unchecked(state, a)
    assert info["diverged"].tolist() == [False, True]
    assert np.isfinite(obs).all() and state.divergences.tolist() == [0, 1]
    # a clean step after it flags nothing; the next bad control (now in env 0)
    # is flagged again (the warning counters are compared with the last step's)
    state, *_, info = env.step_unchecked(state, np.zeros_like(a))
    assert info["diverged"].tolist() == [False, False]
    a = np.zeros_like(a)
    a[0, 1, 1] = np.nan  # (an inf would be clipped to the limit by the act)
    state, *_, info = env.step_unchecked(state, a)
    assert info["diverged"].tolist() == [True, False]
    assert state.divergences.tolist() == [1, 1]


def test_divergence_bound_is_a_config_field():
    with pytest.raises(ValueError, match="divergence_qvel"):
        make_task("picking-2ag-easy", divergence_qvel=-1.0)

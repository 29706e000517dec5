"""mjmarl: multi-robot MARL in MuJoCo (batched CPU/MJX physics, PettingZoo API)."""

from __future__ import annotations

import os as _os
import sys as _sys

# Offscreen rendering: with no display, use EGL unless the user chose a GL
# backend.  This must happen before MuJoCo initialises its GL (on import).
if (
    "MUJOCO_GL" not in _os.environ
    and _sys.platform.startswith("linux")
    and not _os.environ.get("DISPLAY")
    and not _os.environ.get("WAYLAND_DISPLAY")
):
    _os.environ["MUJOCO_GL"] = "egl"
    _os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

# CPU defaults, applied only while JAX has not started (docs/performance.md has
# the measurements): XLA's Eigen intra-op pool off (it once deadlocked a run on
# 2 cores and does not speed up our small ops) and JAX's async CPU dispatch off
# (our CPU step is a few tiny jitted calls, each read at once).  A value the user
# set wins.


# JAX reads XLA_FLAGS and its CPU client's settings when it creates its backends;
# importing JAX alone does not, so ``import jax`` before ``import mjmarl`` (the
# order isort gives) still gets the settings below
from mjmarl.util.forking import jax_started as _jax_started  # noqa: E402

_flags = _os.environ.get("XLA_FLAGS", "")
_started = _jax_started()
if not _started and "xla_cpu_multi_thread_eigen" not in _flags:
    _os.environ["XLA_FLAGS"] = (_flags + " --xla_cpu_multi_thread_eigen=false").strip()

if not _started and "JAX_CPU_ENABLE_ASYNC_DISPATCH" not in _os.environ:
    import jax as _jax

    _jax.config.update("jax_cpu_enable_async_dispatch", False)

from mjmarl.engine import BatchEnv, EnvState, make_batch  # noqa: E402
from mjmarl.engine.registry import get_preset, list_tasks, make_task, register_task  # noqa: E402

__version__ = "0.1.0"


def parallel_env(name, render_mode: str | None = None, **overrides):
    """PettingZoo ``ParallelEnv`` of preset ``name`` (B = 1 batched core); ``name``
    may also be a :class:`~mjmarl.tasks.Task` instance (no overrides then).  Agents
    of a task with several groups get their group's spaces
    (:mod:`mjmarl.wrappers.pettingzoo`)."""
    from mjmarl.wrappers.pettingzoo import MjMarlParallelEnv

    return MjMarlParallelEnv(name, render_mode=render_mode, **overrides)


def gym_env(name: str, render_mode: str | None = None, **overrides):
    """The whole team of one env of preset ``name`` as a single-agent
    ``gymnasium.Env`` (joint observation and action; see :mod:`mjmarl.wrappers.gym`)."""
    from mjmarl.wrappers.gym import TeamEnv

    return TeamEnv(name, render_mode=render_mode, **overrides)


def sb3_vec_env(name: str, num_envs: int = 1, seed: int = 0, **kwargs):
    """Stable-Baselines3 ``VecEnv`` of preset ``name``: one slot per agent of each env.

    ``num_envs * n_agents`` slots share one SB3 policy; see :mod:`mjmarl.wrappers.sb3`
    for the slot layout, dones and the dead-agent convention.  ``kwargs`` are
    ``render_mode``, ``threads`` and Config overrides.  Needs stable-baselines3.
    """
    from mjmarl.wrappers.sb3 import sb3_vec_env as _make

    return _make(name, num_envs, seed, **kwargs)


__all__ = [
    "BatchEnv",
    "EnvState",
    "make_batch",
    "parallel_env",
    "gym_env",
    "sb3_vec_env",
    "list_tasks",
    "get_preset",
    "make_task",
    "register_task",
    "__version__",
]

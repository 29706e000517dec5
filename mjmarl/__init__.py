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

from .engine import BatchEnv, EnvState, make_batch  # noqa: E402
from .registry import get_preset, list_tasks, make_task  # noqa: E402

__version__ = "0.1.0"


def parallel_env(name: str, render_mode: str | None = None, **overrides):
    """PettingZoo ``ParallelEnv`` of preset ``name`` (B = 1 batched core)."""
    from .wrappers.pettingzoo import MjMarlParallelEnv

    return MjMarlParallelEnv(name, render_mode=render_mode, **overrides)


__all__ = [
    "BatchEnv",
    "EnvState",
    "make_batch",
    "parallel_env",
    "list_tasks",
    "get_preset",
    "make_task",
    "__version__",
]

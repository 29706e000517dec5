"""Policies by name for ``mjmarl eval|record --policy``: random, scripted, or a trained run.

A policy is a callable ``policy(state, obs) -> actions`` over the whole batch
of a :class:`~mjmarl.engine.BatchEnv`.  :func:`make_policy` resolves the CLI's
``--policy`` value; :func:`load_checkpoint` loads a run folder or checkpoint
file of any trainer through :data:`CHECKPOINT_FORMATS`, which recognises the
file by its own header (a new trainer adds an entry, not a branch).
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from mjmarl.evaluate import RandomPolicy

Policy = Callable[[Any, Any], np.ndarray]

__all__ = ["CHECKPOINT_FORMATS", "Policy", "RandomPolicy", "load_checkpoint", "make_policy"]


@dataclasses.dataclass(frozen=True)
class CheckpointFormat:
    """A trainer's checkpoint: its file name in a run folder, a test of a file's
    header, and the loader of a deterministic policy for an env."""

    trainer: str
    filename: str
    matches: Callable[[Path], bool]
    load: Callable[[Path, Any], Policy]


def _ppo():
    from mjmarl.algos.ppo import checkpoint

    return checkpoint


def _sb3():
    from mjmarl.algos import sb3_ppo

    return sb3_ppo


CHECKPOINT_FORMATS: tuple[CheckpointFormat, ...] = (
    CheckpointFormat(
        "mappo / ippo",
        "checkpoint.msgpack",
        lambda p: _ppo().is_checkpoint(p),
        lambda p, env: _ppo().load_policy(p, env),
    ),
    CheckpointFormat(
        "sb3-ppo",
        "checkpoint.zip",
        lambda p: _sb3().is_checkpoint(p),
        lambda p, env: _sb3().load_sb3_policy(os.fspath(p), env),
    ),
)


def load_checkpoint(path, env) -> Policy:
    """The deterministic policy of a run folder or checkpoint file of ``mjmarl train``.

    A folder is read through the checkpoint file it holds (``checkpoint.msgpack``,
    ``checkpoint.zip``); a file through the first format whose header it has."""
    p = Path(path)
    if p.is_dir():
        found = [f for f in CHECKPOINT_FORMATS if (p / f.filename).is_file()]
        if not found:
            names = ", ".join(f.filename for f in CHECKPOINT_FORMATS)
            raise ValueError(
                f"no checkpoint in run folder {os.fspath(path)!r} (looked for {names})"
            )
        return found[0].load(p / found[0].filename, env)
    if not p.is_file():
        raise ValueError(f"no such checkpoint file or run folder: {os.fspath(path)!r}")
    for f in CHECKPOINT_FORMATS:
        if f.matches(p):
            return f.load(p, env)
    kinds = ", ".join(f"{f.trainer} ({f.filename})" for f in CHECKPOINT_FORMATS)
    raise ValueError(f"{os.fspath(path)!r} is not a checkpoint of any mjmarl trainer ({kinds})")


def make_policy(spec: str, env, seed: int = 0, allocator: str = "greedy") -> Policy:
    """The policy named by ``spec`` for ``env``: ``"random"`` (uniform, seeded),
    ``"scripted"`` (the task's baseline, with ``allocator``), or a path of a run
    folder or checkpoint file."""
    if spec == "random":
        return RandomPolicy(env, seed)
    if spec == "scripted":
        from mjmarl.baselines import scripted_policy

        return scripted_policy(env, allocator, seed)
    if os.path.exists(spec):
        return load_checkpoint(spec, env)
    raise ValueError(
        f"unknown policy {spec!r}: use 'random', 'scripted' or the path of a run folder or "
        "checkpoint file written by mjmarl train (no such file)"
    )

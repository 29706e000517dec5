"""Policies that drive a :class:`~mjmarl.engine.BatchEnv` (for record / eval).

A policy is a callable ``policy(state, obs) -> actions`` over the whole batch:
``obs`` (B, N, D) and the env state in, an action array of ``env.action_shape``
out.  :func:`make_policy` builds one from the CLI's ``--policy`` value:

- ``"random"``: uniform in the action box (or uniform discrete actions), from a
  NumPy generator seeded by ``seed`` (never global state);
- ``"scripted"``: the task's scripted baseline (:mod:`mjmarl.baselines`);
- a path to a checkpoint written by ``mjmarl train``.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

import numpy as np

Policy = Callable[[Any, Any], np.ndarray]


class RandomPolicy:
    """Uniform random actions for every agent of every env."""

    def __init__(self, env, seed: int = 0):
        self.env = env
        self.rng = np.random.default_rng(seed)

    def __call__(self, state, obs) -> np.ndarray:
        env = self.env
        if env.discrete:
            return self.rng.integers(0, env.action_space.n, env.action_shape, dtype=np.int32)
        lo, hi = env.action_space.low, env.action_space.high
        return self.rng.uniform(lo, hi, env.action_shape).astype(np.float32)


def make_policy(spec: str, env, seed: int = 0, **kwargs) -> Policy:
    """The policy named by ``spec`` for ``env`` (see the module docs)."""
    if spec == "random":
        return RandomPolicy(env, seed)
    if spec == "scripted":
        from .baselines import scripted_policy

        return scripted_policy(env, **kwargs)
    if os.path.exists(spec):
        from .algos.checkpoint import load_policy

        return load_policy(spec, env)
    raise ValueError(
        f"unknown policy {spec!r}: use 'random', 'scripted' or the path of a checkpoint "
        "file written by mjmarl train (no such file)"
    )

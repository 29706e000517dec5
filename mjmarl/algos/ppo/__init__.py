"""The PPO family in JAX (MAPPO / IPPO), split as Brax's ``agents/ppo``.

:mod:`.args` (options), :mod:`.networks`, :mod:`.losses`, :mod:`.gae`,
:mod:`.normalize`, :mod:`.state` (setup, train state, acting), :mod:`.learn`
(one update), :mod:`.rollout` (CPU loop, MJX scan, :class:`~.rollout.Runner`),
:mod:`.train` (the loop, with a progress callback) and :mod:`.checkpoint`.
"""

from __future__ import annotations

from .args import Args, args_from_dict, parse_args
from .checkpoint import CHECKPOINT_NAME, CheckpointError, load_policy
from .rollout import EnvCarry, Runner
from .state import GreedyPolicy, Setup, TrainState
from .train import TrainResult, train

__all__ = [
    "CHECKPOINT_NAME",
    "Args",
    "CheckpointError",
    "EnvCarry",
    "GreedyPolicy",
    "Runner",
    "Setup",
    "TrainResult",
    "TrainState",
    "args_from_dict",
    "load_policy",
    "parse_args",
    "train",
]

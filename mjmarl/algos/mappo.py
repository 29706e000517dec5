"""MAPPO, IPPO and CPPO-CFB in JAX (``mjmarl train PRESET --algo mappo|ippo|cppo-cfb``).

One shared actor drives every agent (a task of several agent groups: one shared
actor per group, :class:`~mjmarl.algos.ppo.networks.GroupPolicy`); MAPPO's
critic sees the global state with the agent's one-hot id, IPPO's the agent's
own observation, CPPO-CFB's is a Q(s, u) of MAPPO's input and the joint
action, which gives every agent a counterfactual baseline
(:mod:`mjmarl.algos.ppo.cfb`).  Options that combine with them:
``--critic-input agent-specific`` (:mod:`~mjmarl.algos.ppo.critic_state`),
``--recurrent`` (GRU actor and critic) and ``--curriculum``
(:mod:`~mjmarl.algos.ppo.curriculum`).  The code lives in
:mod:`mjmarl.algos.ppo`; this module gathers its public names.  What the
trainer does, its outputs, resume, devices and seeds: ``docs/training.md``.
"""

from __future__ import annotations

from mjmarl.algos.options import field_docs
from mjmarl.algos.ppo.args import SESSION_FIELDS, Args, args_from_dict, parse_args
from mjmarl.algos.ppo.learn import learn
from mjmarl.algos.ppo.networks import GroupCritic, GroupPolicy, Policy
from mjmarl.algos.ppo.rollout import EnvCarry, Runner, mjx_update
from mjmarl.algos.ppo.state import (
    GreedyPolicy,
    Setup,
    TrainState,
    Transition,
    act,
    greedy_actions,
    init_train_state,
    init_train_states,
    seed_keys,
)
from mjmarl.algos.ppo.train import TrainResult, default_out_dir, resolve_resume, train

__all__ = [
    "SESSION_FIELDS",
    "Args",
    "EnvCarry",
    "GreedyPolicy",
    "GroupCritic",
    "GroupPolicy",
    "Policy",
    "Runner",
    "Setup",
    "TrainResult",
    "TrainState",
    "Transition",
    "act",
    "args_from_dict",
    "default_out_dir",
    "field_docs",
    "greedy_actions",
    "init_train_state",
    "init_train_states",
    "learn",
    "mjx_update",
    "parse_args",
    "resolve_resume",
    "seed_keys",
    "train",
]

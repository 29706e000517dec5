"""Checkpoints of the JAX PPO trainers (``checkpoint.msgpack``), and :func:`load_policy`.

One file: ``b"MJMARL-JAX-CKPT\\n"`` (16 bytes), the payload length (8 bytes,
little-endian), ``sha256(payload)`` (32 bytes), then a flax msgpack of
``{"meta": JSON text, "train": {...}, "env": {...}}``.  ``meta`` holds the
format and its version, the algorithm, the preset and overrides, every
:class:`~.args.Args` field (the ``cnn_*`` image encoder among them), the shapes
(with a camera, ``obs_layout``: the observation's image entries,
:class:`~.obs.ObsLayout`), the update counter, env steps, wall time and
versions; ``train`` the leaves of the K-seed train state and ``env`` those of the
rollout carry, so a resumed run continues exactly where it stopped.  The
file is written atomically (:mod:`mjmarl.util.atomic`); a truncated, corrupted or
foreign file raises :class:`CheckpointError` (a ``ValueError``) saying which.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import struct
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from mjmarl.algos import common

MAGIC = b"MJMARL-JAX-CKPT\n"
FORMAT = "mjmarl-jax-ppo"
VERSION = 1
CHECKPOINT_NAME = "checkpoint.msgpack"
_HEADER = len(MAGIC) + 8 + 32


class CheckpointError(ValueError):
    """A file that is not a readable mjmarl checkpoint (or not one for this use)."""


def checkpoint_file(path) -> Path:
    """The checkpoint file of ``path``: the file itself, or ``DIR/checkpoint.msgpack``."""
    p = Path(path)
    if p.is_dir():
        p = p / CHECKPOINT_NAME
    if not p.is_file():
        raise CheckpointError(f"no checkpoint at {os.fspath(path)!r} (looked for {p})")
    return p


# ------------------------------------------------------------------ the file format


def write(path, meta: dict, train_leaves: list, env_leaves: list) -> None:
    """Write a checkpoint file atomically (see the module docs)."""
    from flax import serialization

    from mjmarl.util.atomic import atomic_path

    tree = {
        "meta": json.dumps(meta),
        "train": {str(i): np.asarray(x) for i, x in enumerate(train_leaves)},
        "env": {str(i): np.asarray(x) for i, x in enumerate(env_leaves)},
    }
    payload = serialization.msgpack_serialize(tree)
    header = MAGIC + struct.pack("<Q", len(payload)) + hashlib.sha256(payload).digest()
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(header)
            f.write(payload)
            f.flush()
            os.fsync(f.fileno())


def read(path) -> tuple[dict, list[np.ndarray], list[np.ndarray]]:
    """``(meta, train leaves, env leaves)`` of a checkpoint file, or CheckpointError."""
    from flax import serialization

    path = Path(path)
    data = path.read_bytes()
    if not data.startswith(MAGIC):
        if data[: len(MAGIC)] == MAGIC[: len(data)]:
            raise CheckpointError(f"{path} is truncated ({len(data)} bytes, header incomplete)")
        raise CheckpointError(
            f"{path} is not an mjmarl JAX checkpoint (it does not start with {MAGIC!r})"
        )
    if len(data) < _HEADER:
        raise CheckpointError(f"{path} is truncated ({len(data)} bytes, header incomplete)")
    (length,) = struct.unpack("<Q", data[len(MAGIC) : len(MAGIC) + 8])
    digest = data[len(MAGIC) + 8 : _HEADER]
    payload = data[_HEADER:]
    if len(payload) < length:
        raise CheckpointError(
            f"{path} is truncated: {len(payload)} of {length} payload bytes present"
        )
    if len(payload) > length or hashlib.sha256(payload).digest() != digest:
        raise CheckpointError(f"{path} is corrupted (its checksum does not match)")
    tree = serialization.msgpack_restore(payload)
    meta = json.loads(tree["meta"])
    if meta.get("format") != FORMAT:
        raise CheckpointError(f"{path} holds format {meta.get('format')!r}, not {FORMAT!r}")
    if meta.get("version") != VERSION:
        raise CheckpointError(
            f"{path} is version {meta.get('version')} of the checkpoint format; this mjmarl "
            f"reads version {VERSION}"
        )

    def leaves(d):
        return [np.array(d[str(i)]) for i in range(len(d))]

    return meta, leaves(tree["train"]), leaves(tree["env"])


def read_meta(path) -> dict:
    """The ``meta`` dict of a checkpoint file."""
    return read(path)[0]


def versions() -> dict:
    """Versions of the packages a JAX run depends on (checkpoints, ``summary.json``)."""
    return common.versions("flax", "optax")


def is_checkpoint(path) -> bool:
    """Whether ``path`` is a file that starts as a JAX checkpoint does (or a prefix of one)."""
    p = Path(path)
    if not p.is_file():
        return False
    with open(p, "rb") as f:
        head = f.read(len(MAGIC))
    return bool(head) and MAGIC.startswith(head)


def provenance(runner) -> dict:
    """What reproduces a run without its arrays: the config overrides, every Args
    field and the versions (in checkpoints and ``summary.json``)."""
    return {
        "overrides": runner.overrides,
        "args": dataclasses.asdict(runner.args),
        "versions": versions(),
    }


def _unflatten(template, leaves: list[np.ndarray], what: str, path):
    """``leaves`` in the structure of ``template``, checking count, shapes and dtypes."""
    t_leaves, treedef = jax.tree.flatten(template)
    if len(t_leaves) != len(leaves):
        raise CheckpointError(
            f"{path}: the {what} has {len(leaves)} arrays but this run expects "
            f"{len(t_leaves)} (saved by another mjmarl version or for another setup?)"
        )
    for i, (t, x) in enumerate(zip(t_leaves, leaves, strict=True)):
        if tuple(t.shape) != x.shape or np.dtype(t.dtype) != x.dtype:
            raise CheckpointError(
                f"{path}: {what} array {i} is {x.dtype}{list(x.shape)} but this run expects "
                f"{np.dtype(t.dtype)}{list(t.shape)}"
            )
    return jax.tree.unflatten(treedef, leaves)


# ------------------------------------------------------------------ trainer state


def _meta(runner, updates: np.ndarray, wall_time: float) -> dict:
    """The ``meta`` dict of a checkpoint; ``updates`` is the (K,) update counter."""
    setup, env = runner.setup, runner.env
    update = int(np.asarray(updates)[0])
    pol = setup.policy
    return {
        "format": FORMAT,
        "version": VERSION,
        "algo": runner.args.algo,
        "preset": runner.preset,
        **provenance(runner),
        "n_agents": setup.n_agents,
        "obs_dim": setup.obs_dim,
        "state_dim": int(env.global_state_space.shape[0]),
        "critic_dim": setup.critic_dim,
        "critic_obs_columns": list(setup.critic_obs_columns),
        "action": {
            "discrete": pol.discrete,
            "n": pol.n,
            "low": list(getattr(pol, "low", ())),
            "high": list(getattr(pol, "high", ())),
        },
        **({"groups": group_meta(setup.groups)} if setup.grouped else {}),
        **({"obs_layout": setup.layout.as_dict()} if setup.layout is not None else {}),
        "num_seeds": runner.k,
        "update": update,
        "env_steps": update * runner.args.num_envs * runner.args.num_steps,
        "wall_time": wall_time,
        "saved_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }


def group_meta(groups) -> list[dict]:
    """What a checkpoint records of a task's agent groups (several groups only): each
    group's name, agents and spaces, which a policy loaded for an env must match."""
    return [
        {
            "name": g.name,
            "start": int(g.start),
            "count": int(g.count),
            "obs_dim": int(g.obs_dim),
            "act_dim": int(g.act_dim),
            "n_discrete": None if g.n_discrete is None else int(g.n_discrete),
            "action_low": [float(x) for x in g.action_low],
            "action_high": [float(x) for x in g.action_high],
        }
        for g in groups
    ]


def save(path, runner, ts, carry, wall_time: float, extra: dict | None = None) -> None:
    """Checkpoint a run: ``runner`` (a :class:`~.rollout.Runner`), its states; ``extra``
    joins the meta (a curriculum's progress).

    Arrays split over several devices are saved whole (the file does not depend
    on the number of devices).  Multi-host: every process must call this (the
    env states are gathered from all of them); process 0 writes the file.
    """
    from mjmarl.engine.multidevice import is_primary, to_host

    train_leaves, env_leaves = to_host((jax.tree.leaves(ts), jax.tree.leaves(carry)))
    if is_primary():
        meta = {**_meta(runner, to_host(ts.update), wall_time), **(extra or {})}
        write(path, meta, train_leaves, env_leaves)


def restore(path, runner, ts_template, carry_template):
    """``(train state, env carry, meta)`` of a checkpoint, in the runner's structure."""
    meta, train, env = read(path)
    if meta["preset"] != runner.preset:
        raise CheckpointError(
            f"{path} is a run of preset {meta['preset']!r}, not {runner.preset!r}"
        )
    saved_cols = tuple(meta.get("critic_obs_columns", ()))
    if saved_cols != runner.setup.critic_obs_columns:
        raise CheckpointError(
            f"{path}: the agent-specific critic input keeps observation columns {saved_cols}, "
            f"this run's env {runner.setup.critic_obs_columns} (another task version?)"
        )
    ts = _unflatten(ts_template, train, "train state", path)
    ts = jax.tree.map(jnp.asarray, ts)
    carry = _unflatten(carry_template, env, "env state", path)
    ts, carry = runner.commit(ts, carry)
    return ts, carry, meta


# ------------------------------------------------------------------ policies


def load_policy(path, env, seed_index: int = 0):
    """The deterministic policy ``(state, obs) -> actions`` of a checkpoint, for ``env``.

    ``path`` is a checkpoint file or run directory of ``mjmarl train --algo
    mappo|ippo`` (seed ``seed_index`` of a multi-seed run).  The env must have
    the observation and action spaces the policy was trained on (with a camera: the
    same image entries, which rebuild the policy's image encoder).
    """
    p = checkpoint_file(path)
    meta, train, _ = read(p)
    from mjmarl.algos.ppo.args import args_from_dict
    from mjmarl.algos.ppo.networks import Policy
    from mjmarl.algos.ppo.obs import ObsLayout
    from mjmarl.algos.ppo.state import GreedyPolicy, Setup, init_train_state

    act = meta["action"]
    if bool(env.discrete) != bool(act["discrete"]):
        kind = "discrete" if act["discrete"] else "continuous"
        raise CheckpointError(f"{p}: the policy has {kind} actions; this env does not")
    obs_dim = int(env.observation_space.shape[0])
    if env.n_agents != meta["n_agents"] or obs_dim != meta["obs_dim"]:
        raise CheckpointError(
            f"{p}: the policy was trained with {meta['n_agents']} agents and observations of "
            f"size {meta['obs_dim']}; this env has {env.n_agents} agents and size {obs_dim} "
            f"(trained on preset {meta['preset']!r} with overrides {meta['overrides']})"
        )
    args = args_from_dict(meta["args"])
    saved_layout = ObsLayout.from_dict(meta.get("obs_layout"), meta["obs_dim"])
    try:
        layout = ObsLayout.for_env(env, lidar=saved_layout.lidar is not None)
    except ValueError as e:  # a lidar-encoder policy, an env without that lidar
        raise CheckpointError(f"{p}: the policy was trained with its lidar encoder: {e}") from None
    if saved_layout != layout:
        raise CheckpointError(
            f"{p}: the policy was trained on observations {saved_layout.describe()}; this "
            f"env's are {layout.describe()} (trained on preset {meta['preset']!r} with "
            f"overrides {meta['overrides']})"
        )
    n_act = int(env.action_space.n) if env.discrete else int(env.action_space.shape[0])
    if n_act != act["n"]:
        raise CheckpointError(f"{p}: the policy has {act['n']} actions; this env has {n_act}")
    saved_groups = meta.get("groups")
    env_groups = tuple(env.groups) if env.grouped else ()
    if (saved_groups or []) != (group_meta(env_groups) if env_groups else []):
        have = [g.name for g in env_groups] or "one group"
        want = [g["name"] for g in saved_groups] if saved_groups else "one group"
        raise CheckpointError(
            f"{p}: the policy was trained on agent groups {want}; this env has {have} "
            "(or the groups' agents or spaces differ)"
        )
    if env_groups:
        from mjmarl.algos.ppo.networks import GroupPolicy

        policy = GroupPolicy.for_groups(env_groups, args.hidden, args.init_log_std, args.recurrent)
    else:
        policy = Policy(
            act["discrete"],
            act["n"],
            tuple(args.hidden),
            args.init_log_std,
            tuple(act["low"]),
            tuple(act["high"]),
            args.recurrent,
        )
    cols = tuple(meta.get("critic_obs_columns", ()))
    setup = Setup.build(
        args, policy, meta["n_agents"], meta["obs_dim"], meta["state_dim"],
        critic_obs_columns=cols, groups=env_groups, layout=layout,
    )  # fmt: skip
    k = int(meta["num_seeds"])
    if not 0 <= seed_index < k:
        raise ValueError(f"seed_index {seed_index} out of range: {p} holds {k} seed(s)")
    keys = jnp.zeros((k, 2), jnp.uint32)
    template = jax.eval_shape(jax.vmap(lambda kk: init_train_state(setup, kk)), keys)
    ts = _unflatten(template, train, "train state", p)
    one = jax.tree.map(lambda x: jnp.asarray(x[seed_index]), ts)
    return GreedyPolicy(setup, one.params["actor"], one.obs_stats, env.action_dtype)

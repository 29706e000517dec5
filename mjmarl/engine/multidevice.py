"""Data-parallel simulation and training over the JAX devices (GPUs) of one or many hosts.

The envs of a batch are split evenly over a 1-D device mesh whose one axis is
:data:`ENV_AXIS`; everything else (policy parameters, optimiser state,
normaliser statistics, the MJX model) is replicated on every device.

- **Physics runs per device on its own slice of the envs**: the MJX step and
  reset are wrapped in ``jax.shard_map`` (:func:`sharded_step`,
  :func:`sharded_reset`).  Under automatic partitioning, MJX's batched
  while-loops (the constraint solver's iterations, run until *every* env of
  the batch converged) would need a cross-device reduction per iteration;
  inside ``shard_map`` each device loops over its own envs only.
- **Everything around the physics** (policy sampling, GAE, minibatch SGD) is
  plain ``jit`` over sharded inputs, partitioned by XLA: the per-sample work
  is split over the devices and the sums of the loss (hence the gradients)
  are all-reduced.  It is the same global program as on one device, so a run
  on N devices computes what a run on one device computes, up to the order of
  float summation: the env keys, the random actions (JAX's random numbers do
  not depend on how an array is sharded) and the minibatches are the same.

:class:`ShardedBatchEnv` offers the sharded batch to users and benchmarks
(``reset`` / ``step`` / ``rollout`` like :class:`~mjmarl.engine.BatchEnv`);
the trainer (``mjmarl train --backend mjx --devices N``,
:mod:`mjmarl.algos.mappo`) uses the same pieces.

**Multi-host.**  :func:`maybe_init_distributed` calls
``jax.distributed.initialize()`` when the process was started by a
multi-process launcher: ``JAX_COORDINATOR_ADDRESS`` (with
``JAX_NUM_PROCESSES`` and ``JAX_PROCESS_ID``), a SLURM step of several tasks
(``srun``) or Open MPI (``mpirun``); JAX itself reads the coordinator, process
count and id from them.  Then ``jax.devices()`` lists the devices of every
process and the mesh spans them all; each process feeds and reads only its
own devices' shards.  ``MJMARL_DISTRIBUTED=0`` turns the detection off.
``training/README.md`` shows how to launch.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from functools import partial
from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from mjmarl.engine import check_n_steps, scan_rollout

#: the name of the mesh axis the envs are split along
ENV_AXIS = "envs"
#: set to "0" to never call ``jax.distributed.initialize()`` automatically
DISABLE_VAR = "MJMARL_DISTRIBUTED"

# ------------------------------------------------------------------ multi-host start


def _env_int(name: str) -> int:
    try:
        return int(os.environ.get(name, "0"))
    except ValueError:
        return 0


def launcher() -> str | None:
    """The multi-process launcher this process runs under, or None (a single process).

    ``"jax"`` (``JAX_COORDINATOR_ADDRESS`` set), ``"slurm"`` (inside ``srun``
    with ``SLURM_NTASKS`` > 1) or ``"ompi"`` (``mpirun`` with more than one
    process).  A SLURM allocation of one task is a single process.
    """
    if os.environ.get("JAX_COORDINATOR_ADDRESS"):
        return "jax"
    if _env_int("SLURM_NTASKS") > 1 and "SLURM_STEP_NODELIST" in os.environ:
        return "slurm"
    if _env_int("OMPI_COMM_WORLD_SIZE") > 1:
        return "ompi"
    return None


def maybe_init_distributed() -> bool:
    """Initialise ``jax.distributed`` if a multi-process launch is detected; True if active.

    Call it before any JAX computation (the trainer and ``benchmarks/scaling.py``
    do, first thing).  Nothing happens for a single process, when
    ``MJMARL_DISTRIBUTED=0``, or when ``jax.distributed`` is already initialised
    (then it returns True).
    """
    if jax.distributed.is_initialized():
        return True
    how = launcher()
    if how is None or os.environ.get(DISABLE_VAR, "").strip() == "0":
        return False
    kw: dict[str, Any] = {}
    if how == "jax":  # JAX reads the address itself, not the process count and id
        for arg, var in (("num_processes", "JAX_NUM_PROCESSES"), ("process_id", "JAX_PROCESS_ID")):
            if var in os.environ:
                kw[arg] = int(os.environ[var])
        missing = {"num_processes", "process_id"} - set(kw)
        if missing and not (
            os.environ.get("SLURM_NTASKS") or os.environ.get("OMPI_COMM_WORLD_SIZE")
        ):
            raise ValueError(
                "JAX_COORDINATOR_ADDRESS is set but JAX_NUM_PROCESSES and JAX_PROCESS_ID are "
                "not (and no SLURM / Open MPI launch provides them): set both on every "
                f"process, or set {DISABLE_VAR}=0 to run without jax.distributed"
            )
    try:
        jax.distributed.initialize(**kw)
    except RuntimeError as e:
        raise RuntimeError(
            f"jax.distributed.initialize() failed under a {how} launch: {e}. It must run "
            "before any JAX computation in the process; set "
            f"{DISABLE_VAR}=0 to run each process on its own devices instead"
        ) from e
    return True


def is_primary() -> bool:
    """True in the process that writes files (process 0; the only one without multi-host)."""
    return jax.process_index() == 0


# ------------------------------------------------------------------ the mesh


def device_kind(d) -> str:
    """The name of JAX device ``d``: the card (``"NVIDIA H100 80GB HBM3"``), else its
    platform (``"cpu"``)."""
    return getattr(d, "device_kind", d.platform)


def resolve_devices(devices: int) -> int:
    """The number of devices that ``--devices devices`` asks for (0: every device).

    ValueError if it is negative, more than there are, or (multi-host) not
    every device of every process.
    """
    if isinstance(devices, bool) or not isinstance(devices, (int, np.integer)) or devices < 0:
        raise ValueError(f"--devices must be an int >= 0 (0: all), got {devices!r}")
    available = jax.device_count()
    n = available if devices == 0 else int(devices)
    if n > available:
        kinds = sorted({device_kind(d) for d in jax.devices()})
        raise ValueError(
            f"--devices {devices}: only {available} JAX device(s) available "
            f"({', '.join(kinds)}, platform {jax.default_backend()}); on a CPU, "
            "XLA_FLAGS=--xla_force_host_platform_device_count=N (set before JAX starts) "
            "makes N host devices"
        )
    if jax.process_count() > 1 and n != available:
        raise ValueError(
            f"--devices {devices}: a multi-host run uses every device of every process "
            f"({available} over {jax.process_count()} processes); pass --devices 0"
        )
    return n


def make_mesh(devices: int = 0) -> Mesh:
    """A 1-D mesh (axis :data:`ENV_AXIS`) of the first ``devices`` devices (0: all).

    Multi-host, it spans the devices of every process.
    """
    n = resolve_devices(devices)
    return Mesh(np.array(jax.devices()[:n]), (ENV_AXIS,))


def check_divisible(num_envs: int, n_devices: int, what: str = "num_envs") -> None:
    """ValueError unless ``num_envs`` splits evenly over ``n_devices`` devices."""
    if num_envs % n_devices:
        lo = num_envs // n_devices * n_devices
        hint = f"{lo} or {lo + n_devices}" if lo else f"{n_devices}"
        raise ValueError(
            f"{what} = {num_envs} envs do not split evenly over {n_devices} devices: "
            f"use a multiple of {n_devices} (e.g. {hint})"
        )


def replicated(mesh: Mesh) -> NamedSharding:
    """The sharding of arrays held whole by every device of ``mesh``."""
    return NamedSharding(mesh, P())


def env_sharding(mesh: Mesh, axis: int = 0) -> NamedSharding:
    """The sharding of arrays split along their env axis ``axis`` over ``mesh``."""
    return NamedSharding(mesh, P(*([None] * axis), ENV_AXIS))


# ------------------------------------------------------------------ moving arrays


def put(tree, sharding: NamedSharding):
    """``tree``'s arrays as global arrays of ``sharding``.

    Leaves that already have ``sharding`` are kept; others go through the host
    (:func:`to_host`) and each process places its own devices' shards, so this
    also works multi-host, given the same values in every process.
    """

    def one(x):
        if isinstance(x, jax.Array) and x.sharding == sharding:
            return x
        h = to_host(x)
        return jax.make_array_from_callback(h.shape, sharding, lambda idx: h[idx])

    return jax.tree.map(one, tree)


def to_host(tree):
    """``tree``'s arrays as NumPy arrays of their global values.

    A sharded array whose shards are not all in this process is gathered from
    every process (``process_allgather``, a collective: every process must
    make the same call).
    """

    def one(x):
        if not isinstance(x, jax.Array) or x.is_fully_addressable:
            return np.asarray(x)
        if x.is_fully_replicated:
            return np.asarray(x.addressable_data(0))
        from jax.experimental import multihost_utils

        return np.asarray(multihost_utils.process_allgather(x, tiled=True))

    return jax.tree.map(one, tree)


def broadcast_flag(flag: bool) -> bool:
    """Process 0's ``flag`` in every process (a collective when multi-host), else ``flag``."""
    if jax.process_count() == 1:
        return bool(flag)
    from jax.experimental import multihost_utils

    return bool(multihost_utils.broadcast_one_to_all(np.asarray(flag)))


# ------------------------------------------------------------------ sharded physics


def sharded_step(env, mesh: Mesh) -> Callable:
    """``env.pure_step(sim, state, actions)`` with each device stepping its own envs.

    ``sim`` is replicated, ``state`` and ``actions`` are split along their
    leading env axis (so are the outputs).  A pure function for use inside
    ``jit`` / ``lax.scan`` (also under ``vmap``: the trainer maps it over seeds).
    """
    return _per_device(env.pure_step, mesh, 2)


def sharded_reset(env, mesh: Mesh) -> Callable:
    """``env.pure_reset(sim, keys)`` with each device resetting its own envs (keys (B, 2))."""
    return _per_device(env.pure_reset, mesh, 1)


def _per_device(fn: Callable, mesh: Mesh, n_env_args: int) -> Callable:
    """``fn(sim, *env_args)`` under ``shard_map``: ``sim`` replicated, the rest and the
    outputs split along their leading env axis.

    ``check_vma=False``: MJX's internals (``lax.cond`` over replicated and
    per-device values) do not type-check as varying-across-devices; nothing
    inside communicates, so there is nothing to check.
    """
    envs = P(ENV_AXIS)
    specs = (P(),) + (envs,) * n_env_args
    return jax.shard_map(fn, mesh=mesh, in_specs=specs, out_specs=envs, check_vma=False)


class ShardedBatchEnv:
    """An MJX :class:`~mjmarl.engine.BatchEnv` whose envs are split over ``mesh``'s devices.

    ``reset``, ``step`` and ``rollout`` take and return the same values as the
    BatchEnv's (env ``i`` of the batch is the same env however the batch is
    split), as global arrays split along the env axis; ``env.num_envs`` must
    be a multiple of the mesh size.  ``sim`` is the replicated MJX model.
    """

    def __init__(self, env, mesh: Mesh):
        env.require("sharded", "ShardedBatchEnv")
        check_divisible(env.num_envs, mesh.size)
        self.env, self.mesh = env, mesh
        self.num_envs = env.num_envs
        self.sharding = env_sharding(mesh)
        self.sim = put(env.sim, replicated(mesh))
        step = sharded_step(env, mesh)
        self._reset = jax.jit(sharded_reset(env, mesh), out_shardings=self.sharding)
        self._step = jax.jit(step, out_shardings=self.sharding)
        out = (self.sharding, self.sharding, env_sharding(mesh, 1))  # state, obs, (T, B) traj
        self._rollout = jax.jit(
            partial(scan_rollout, step), static_argnums=(3, 4), out_shardings=out
        )

    def reset(self, key):
        """Like :meth:`BatchEnv.reset`: a PRNGKey (split into B env keys) or (B, 2) keys."""
        keys = put(self.env.env_keys(key), self.sharding)
        return self._reset(self.sim, keys)

    def step(self, state, actions):
        """:meth:`BatchEnv.step_unchecked` of the sharded batch (``actions`` (B, N, ...))."""
        return self._step(self.sim, state, put(actions, self.sharding))

    def rollout(self, state, obs, policy, n_steps: int, key):
        """:meth:`BatchEnv.rollout` of the sharded batch, as one jitted ``lax.scan``.

        ``policy(obs, key)`` sees the whole (global) batch, so its random
        actions do not depend on the number of devices; ``traj`` arrays are
        (n_steps, B, ...) split along B.
        """
        return self._rollout(self.sim, state, obs, policy, check_n_steps(n_steps), key)

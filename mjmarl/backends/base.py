"""What every backend offers the engine (:class:`mjmarl.engine.BatchEnv`).

A backend steps B envs of one task: it owns the physics state and jits the
engine's backend-neutral step pieces (a ``TaskCore``, handed in by the engine)
its own way.  Optional features are named :data:`CAPABILITIES`; a backend lists
those it has, and the engine refuses the others with an error naming the
backends that have them.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

#: optional features: ``pure`` (``sim``, ``pure_step``, ``pure_reset`` and a
#: jitted rollout, for use inside the user's own ``jit``), ``sharded`` (a batch
#: split over several devices: :mod:`mjmarl.engine.multidevice`, ``--devices``),
#: ``no_autoreset`` (``autoreset=False``), ``reuse_outputs`` (``reuse_outputs=True``),
#: ``camera`` (a task with cameras: :meth:`Backend.images`)
CAPABILITIES = ("pure", "sharded", "no_autoreset", "reuse_outputs", "camera")


class Backend:
    """B envs of one task on one physics engine (subclass it; see the module docs).

    ``physics`` is the physics object (``to_mjdata``, ``qpos``, ``replace``, ...);
    ``xp`` the array module of the engine's host-side arrays (keys, zeros of a
    reset); ``device_actions``: a ``jax.Array`` of actions is validated on the
    device, without a copy to the host; ``renders_in_step`` (with capability
    ``camera``): ``reset`` / ``step`` / the pure functions / ``rollout`` return the
    camera dicts themselves (rendered inside the backend's jitted step), else the
    engine adds :meth:`images` to the backend's plain outputs.  ``final_images``
    (the engine's option): False tells a backend that ``renders_in_step`` to leave
    the images out of ``info["final_obs"]``; the others ignore it.
    """

    name: ClassVar[str]
    capabilities: ClassVar[frozenset[str]] = frozenset()
    device_actions: ClassVar[bool] = False
    renders_in_step: ClassVar[bool] = False
    xp: ClassVar[Any] = np
    physics: Any

    def __init__(self, core, num_envs: int, **options):
        """B = ``num_envs`` envs of ``core``'s task.  ``options`` are the engine's
        (:class:`~mjmarl.engine.BatchEnv`): ``threads``, ``autoreset``,
        ``reuse_outputs`` and ``final_images``; a backend without the capability an
        option's non-default needs is never given it (the engine refuses first)."""
        raise NotImplementedError

    def reset(self, keys):
        """``(state, obs)`` of new episodes drawn from the (B, 2) env ``keys``."""
        raise NotImplementedError

    def step(self, state, actions):
        """One unchecked step: ``(state, obs, reward, terminated, truncated, info)``."""
        raise NotImplementedError

    def controls(self, state, actions):
        """Controls (B, nu) of ``actions`` at ``state`` (the task's act)."""
        raise NotImplementedError

    def rollout(self, state, obs, policy, n_steps: int, key):
        """``n_steps`` steps under ``policy``: ``(state, obs, traj)``."""
        raise NotImplementedError

    def warmup(self, state, actions) -> None:
        """Compile every jitted piece, starting from ``state`` with ``actions``."""
        raise NotImplementedError

    def compile_counts(self) -> dict[str, int]:
        """Compiled variants of each jitted piece, by name."""
        raise NotImplementedError

    # capability "camera"
    def images(self, phys, envs=None) -> dict:
        """The agents' camera images ``{key: (B', N, H, W, C)}`` (keys and layout of
        :attr:`mjmarl.sensors.Camera.spaces`) of the envs ``envs`` (default: all) of
        the physics state ``phys``."""
        raise NotImplementedError

    # capability "pure"
    @property
    def sim(self):
        raise NotImplementedError

    def pure_step(self, sim, state, actions):
        raise NotImplementedError

    def pure_reset(self, sim, keys):
        raise NotImplementedError

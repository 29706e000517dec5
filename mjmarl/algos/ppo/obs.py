"""Observations of the PPO trainers: a plain array, or a camera env's dict of entries.

Without a camera an observation is the env's (..., N, D) float32 array, and
every function here is the identity on it (the trainers compute exactly what
they did before).  With a camera (:mod:`mjmarl.sensors.camera`) the env's
observation is a dict ``{"state": float32 (..., N, D), "rgb": uint8 (..., N, H,
W, 3), "depth": float32 (..., N, H, W, 1), ...}``, and the trainers keep it a
dict (a JAX pytree) everywhere: rollout storage, minibatch shuffling and the
``lax.scan`` rollout all map over its leaves, so that the same code moves both
kinds.

Why a pytree and not one flattened float32 array per step: the images stay in
their own dtype (uint8 RGB is a quarter of float32: a rollout of 32 envs x 64
steps x 4 agents of 64 x 64 RGB holds 100 MB instead of 400 MB, twice that with
the ``final_obs`` the learner keeps), no layout object has to cut columns back
into images inside the networks, and observation normalisation applies to the
``"state"`` entry only, by construction.  The image entries reach the networks
raw; :class:`~.networks.ObsEncoder` scales each to [0, 1] by its space's bounds
and runs a small CNN on it.

:class:`ObsLayout` is what a run knows of the entries (from the env's
:class:`~mjmarl.sensors.camera.Camera`), and what a checkpoint records so that
:func:`~.checkpoint.load_policy` rebuilds the same encoder.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from mjmarl.engine.batch import STATE  # the dict entry of the state vector (the one normalised)


@dataclasses.dataclass(frozen=True)
class ImageEntry:
    """One image entry of a camera observation: name, (H, W, C), dtype and value bounds."""

    name: str
    shape: tuple[int, int, int]
    dtype: str  # "uint8" or "float32"
    low: float
    high: float

    def __post_init__(self):
        object.__setattr__(self, "low", float(self.low))
        object.__setattr__(self, "high", float(self.high))

    def as_dict(self) -> dict:
        return {"name": self.name, "shape": list(self.shape), "dtype": self.dtype,
                "low": self.low, "high": self.high}  # fmt: skip

    @classmethod
    def from_dict(cls, d: dict) -> ImageEntry:
        return cls(d["name"], tuple(int(s) for s in d["shape"]), d["dtype"],
                   float(d["low"]), float(d["high"]))  # fmt: skip


@dataclasses.dataclass(frozen=True)
class LidarEntry:
    """Where a lidar's readings lie in the state vector, for the lidar encoder
    (:class:`~.networks.LidarCNN`): the trailing block from column ``start``, ``rays``
    ranges / max range in [0, 1], then with ``n_classes > 0`` the ``rays`` class ids
    (0 = nothing, ``1 .. n_classes - 1`` the task's classes; :mod:`mjmarl.sensors.lidar`).
    ``circular``: the fan is a full circle (ray 0 follows the last ray)."""

    start: int
    rays: int
    n_classes: int  # 0: no class columns
    circular: bool

    @property
    def width(self) -> int:
        return self.rays * (2 if self.n_classes else 1)

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> LidarEntry:
        return cls(int(d["start"]), int(d["rays"]), int(d["n_classes"]), bool(d["circular"]))


@dataclasses.dataclass(frozen=True)
class ObsLayout:
    """The entries of an observation: the ``"state"`` width, the image entries of a dict
    observation in the env's order, and with the lidar encoder (``--lidar-encoder
    conv``) where the lidar's readings lie in the state vector.  ``images == ()`` is a
    plain array observation; no images and no ``lidar``: no encoder at all."""

    state_dim: int
    images: tuple[ImageEntry, ...] = ()
    lidar: LidarEntry | None = None

    @property
    def has_images(self) -> bool:
        return bool(self.images)

    @property
    def encoded(self) -> bool:
        """Whether the networks get an encoder (images, or the lidar encoder)."""
        return self.has_images or self.lidar is not None

    @classmethod
    def for_env(cls, env, lidar: bool = False) -> ObsLayout:
        """The layout of a :class:`~mjmarl.engine.BatchEnv` (its ``camera``'s spaces; with
        ``lidar``, where its task's lidar block lies: ValueError naming the problem when
        the task has no lidar)."""
        d = int(env.observation_space.shape[0])  # the "state" entry's Box
        entry = lidar_entry(env, d) if lidar else None
        if env.camera is None:
            return cls(d, (), entry)
        images = tuple(
            ImageEntry(name, tuple(int(s) for s in shape), np.dtype(dtype).name, lo, hi)
            for name, (shape, dtype, lo, hi) in env.camera.spaces.items()
        )
        return cls(d, images, entry)

    def example(self, lead: tuple[int, ...] = (1,)):
        """Zero observations of leading shape ``lead`` (what a network's init sees)."""
        state = jnp.zeros(lead + (self.state_dim,), jnp.float32)
        if not self.has_images:
            return state
        out = {STATE: state}
        for e in self.images:
            out[e.name] = jnp.zeros(lead + e.shape, e.dtype)
        return out

    def as_dict(self) -> dict:
        """What a checkpoint records (``meta["obs_layout"]``)."""
        out = {"state_dim": self.state_dim, "images": [e.as_dict() for e in self.images]}
        if self.lidar is not None:
            out["lidar"] = self.lidar.as_dict()
        return out

    @classmethod
    def from_dict(cls, d: dict | None, state_dim: int) -> ObsLayout:
        """The layout of a checkpoint's ``meta["obs_layout"]`` (absent: a plain array)."""
        if d is None:
            return cls(int(state_dim))
        lidar = LidarEntry.from_dict(d["lidar"]) if d.get("lidar") else None
        images = tuple(ImageEntry.from_dict(e) for e in d["images"])
        return cls(int(d["state_dim"]), images, lidar)

    def describe(self) -> str:
        parts = [f"state ({self.state_dim},)"]
        parts += [f"{e.name} {e.dtype}{list(e.shape)}" for e in self.images]
        if self.lidar is not None:
            e = self.lidar
            parts.append(
                f"lidar {e.rays} rays from column {e.start}"
                + (f" with {e.n_classes} classes" if e.n_classes else "")
                + (" (circular)" if e.circular else "")
            )
        return ", ".join(parts)


def lidar_entry(env, state_dim: int) -> LidarEntry:
    """The :class:`LidarEntry` of a BatchEnv's task lidar (the trailing block of the state
    vector, as every task with a lidar appends it); ValueError when there is none."""
    lidar = getattr(env.task, "lidar", None)
    if lidar is None:
        raise ValueError(
            f"--lidar-encoder conv needs a lidar, and {env.task.name!r} has none here: set "
            "lidar_rays > 0 (e.g. --set lidar_rays=16) or use --lidar-encoder mlp"
        )
    n_classes = len(lidar.class_names) if lidar.classes else 0
    entry = LidarEntry(state_dim - lidar.dim, int(lidar.n_rays), n_classes,
                       bool(lidar.fov >= 360.0))  # fmt: skip
    if entry.start < 0 or entry.width != lidar.dim:
        raise ValueError(f"the lidar block ({lidar.dim} columns) does not fit the state "
                         f"vector of {state_dim} columns")  # fmt: skip
    return entry


def state_of(obs):
    """The state vector of an observation: the array itself, or its ``"state"`` entry."""
    return obs[STATE] if isinstance(obs, dict) else obs


def with_state(obs, state):
    """``obs`` with its state vector replaced by ``state`` (images kept as they are)."""
    if isinstance(obs, dict):
        return {**obs, STATE: state}
    return state


def to_host(obs):
    """Every entry as a NumPy array."""
    return jax.tree.map(np.asarray, obs)


def as_inputs(obs):
    """A policy call's observation as JAX arrays: the state float32, images in their dtype."""
    if isinstance(obs, dict):
        return {k: jnp.asarray(v, jnp.float32 if k == STATE else None) for k, v in obs.items()}
    return jnp.asarray(obs, jnp.float32)

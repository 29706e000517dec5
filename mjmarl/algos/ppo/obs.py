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

STATE = "state"  # the dict entry of the state vector (the one normalised)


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
class ObsLayout:
    """The entries of a dict observation: the ``"state"`` width and the image entries
    in the env's order.  ``images == ()`` is a plain array observation."""

    state_dim: int
    images: tuple[ImageEntry, ...] = ()

    @property
    def has_images(self) -> bool:
        return bool(self.images)

    @classmethod
    def for_env(cls, env) -> ObsLayout:
        """The layout of a :class:`~mjmarl.engine.BatchEnv` (its ``camera``'s spaces)."""
        d = int(env.observation_space.shape[0])  # the "state" entry's Box
        if env.camera is None:
            return cls(d)
        images = tuple(
            ImageEntry(name, tuple(int(s) for s in shape), np.dtype(dtype).name, lo, hi)
            for name, (shape, dtype, lo, hi) in env.camera.spaces.items()
        )
        return cls(d, images)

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
        return {"state_dim": self.state_dim, "images": [e.as_dict() for e in self.images]}

    @classmethod
    def from_dict(cls, d: dict | None, state_dim: int) -> ObsLayout:
        """The layout of a checkpoint's ``meta["obs_layout"]`` (absent: a plain array)."""
        if d is None:
            return cls(int(state_dim))
        return cls(int(d["state_dim"]), tuple(ImageEntry.from_dict(e) for e in d["images"]))

    def describe(self) -> str:
        parts = [f"state ({self.state_dim},)"]
        parts += [f"{e.name} {e.dtype}{list(e.shape)}" for e in self.images]
        return ", ".join(parts)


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

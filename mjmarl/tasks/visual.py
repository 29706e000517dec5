"""The data a task gives renderers: colours and markers of its state, as plain arrays.

Video (:mod:`mjmarl.viz.render`) and Rerun (:mod:`mjmarl.viz.rerun_rec`) read it; a task
imports this module, never a renderer.  MJX cannot change the model per env, so
task state that the physics does not show by itself (item levels, requested
shelves, dead drones ...) is drawn at review time from one env's task state, on
the host:

- ``Visual.geom_rgba`` (ngeom, 4): the colour of every model geom in this
  frame (the model's own colours, recoloured by the task, e.g. requested
  shelves red);
- ``Visual.markers``: extra decorations that are not model geoms (level
  discs above robots and items, a cross where a drone died), with stable
  names so a recording keeps one entity per marker.  A marker that should not
  be seen in this frame has alpha 0.

Each task's ``visual(task_state, qpos)`` builds one from numpy arrays of one env
(:func:`env_slice` cuts them out of a batched state).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import numpy as np

#: colours of levels 1, 2, 3, ... (higher levels repeat the last)
LEVEL_RGBA = np.array(
    [
        [0.95, 0.85, 0.2, 1.0],  # 1 yellow
        [0.95, 0.5, 0.1, 1.0],  # 2 orange
        [0.85, 0.15, 0.15, 1.0],  # 3 red
        [0.6, 0.15, 0.7, 1.0],  # 4 purple
        [0.2, 0.2, 0.75, 1.0],  # 5+ blue
    ],
    np.float32,
)


def level_rgba(level) -> np.ndarray:
    """(..., 4) colour of integer levels >= 1."""
    idx = np.clip(np.asarray(level, int) - 1, 0, len(LEVEL_RGBA) - 1)
    return LEVEL_RGBA[idx]


class Marker(NamedTuple):
    """A decoration drawn on top of the model's geoms (MuJoCo conventions).

    ``shape`` is ``"sphere"``, ``"box"`` or ``"cylinder"``; ``size`` holds
    half-sizes (sphere: radius; cylinder: radius, half-height); ``pos`` is the
    world position of the centre.
    """

    name: str
    shape: str
    pos: np.ndarray  # (3,)
    size: np.ndarray  # (3,)
    rgba: np.ndarray  # (4,)


class Visual(NamedTuple):
    """Colours of model geoms and extra markers of one frame (see module docs)."""

    geom_rgba: np.ndarray  # (ngeom, 4) float32
    markers: tuple[Marker, ...] = ()


def env_slice(tree, i: int):
    """Env ``i`` of a batched pytree (leading axis B) as numpy arrays."""
    return jax.tree.map(lambda x: np.asarray(x)[i], tree)


def disc(name: str, xy, z: float, radius: float, rgba, visible: bool = True) -> Marker:
    """A flat cylinder marker centred at (x, y, z)."""
    rgba = np.array(rgba, np.float32)
    if not visible:
        rgba = rgba.copy()
        rgba[3] = 0.0
    return Marker(
        name,
        "cylinder",
        np.array([xy[0], xy[1], z], np.float32),
        np.array([radius, 0.004, 0.0], np.float32),
        rgba,
    )

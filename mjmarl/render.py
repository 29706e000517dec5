"""Offscreen rendering of one env of a batched state with ``mujoco.Renderer``.

With no display, :mod:`mjmarl` selects ``MUJOCO_GL=egl`` on import (unless
you set ``MUJOCO_GL`` yourself), so rendering works headless; on Debian it needs
``libegl1 libegl-mesa0 libgl1-mesa-dri``.
"""

from __future__ import annotations

import mujoco
import numpy as np


class FrameRenderer:
    """Renders env ``i`` of a :class:`~mjmarl.engine.BatchEnv` state to RGB arrays."""

    def __init__(self, env, width: int = 480, height: int = 480, camera: str = "overview"):
        model = env.task.model
        if width > model.vis.global_.offwidth or height > model.vis.global_.offheight:
            model.vis.global_.offwidth = max(width, model.vis.global_.offwidth)
            model.vis.global_.offheight = max(height, model.vis.global_.offheight)
        self.env = env
        self.camera = camera
        self.data = mujoco.MjData(model)
        try:
            self.renderer = mujoco.Renderer(model, height=height, width=width)
        except Exception as e:  # GL context creation failed
            raise RuntimeError(
                f"offscreen rendering failed ({e}); on a headless Linux machine install "
                "libegl1 libegl-mesa0 libgl1-mesa-dri and use MUJOCO_GL=egl"
            ) from e

    def render(self, state, env_index: int = 0) -> np.ndarray:
        """(height, width, 3) uint8 frame of env ``env_index``."""
        self.env.physics.to_mjdata(state.phys, env_index, self.data)
        self.renderer.update_scene(self.data, camera=self.camera)
        return self.renderer.render().copy()

    def close(self) -> None:
        self.renderer.close()

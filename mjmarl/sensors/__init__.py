"""Sensors of the agents, below the engine beside the backends (DESIGN.md section 1).

A task describes the sensors it wants as data (:class:`~mjmarl.sensors.lidar.Lidar`:
which bodies carry one, which geoms it sees and as what class; a
:class:`~mjmarl.sensors.camera.Camera`: the agents' cameras, rendered by the
engine beside the observations); every backend hands
the geom and body poses that the data names to the engine, which turns them into
readings with the same JAX code on every backend.
"""

from mjmarl.sensors.camera import Camera
from mjmarl.sensors.lidar import Frames, Lidar

__all__ = ["Camera", "Frames", "Lidar"]

"""Sensors of the agents, below the engine beside the backends (DESIGN.md section 1).

A task describes the sensors it wants as data (:class:`~mjmarl.sensors.lidar.Lidar`:
which bodies carry one, which geoms it sees and as what class); every backend hands
the geom and body poses that the data names to the engine, which turns them into
readings with the same JAX code on every backend.
"""

from mjmarl.sensors.lidar import Frames, Lidar

__all__ = ["Frames", "Lidar"]

"""Physics backends.  ``cpu``: MuJoCo's C engine over a batch of simulations."""

from .cpu import CpuPhysics

BACKENDS = ("cpu", "mjx")

__all__ = ["BACKENDS", "CpuPhysics"]

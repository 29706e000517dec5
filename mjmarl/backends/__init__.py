"""Physics backends.  ``cpu``: MuJoCo's C engine over a batch of simulations."""

from .cpu import CpuPhysics

BACKENDS = ("cpu",)

__all__ = ["BACKENDS", "CpuPhysics"]

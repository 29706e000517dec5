"""Physics backends, by name: ``cpu`` (MuJoCo's C engine over a batch of
simulations), ``mjx`` (MuJoCo XLA, fused with the task logic, for GPUs) and
``warp`` (MuJoCo Warp through MJX, the same fused step; imports warp only when
an env is built).

A backend is a :class:`~mjmarl.backends.base.Backend` subclass in a module of its
own; adding one is that module and an entry in :data:`BACKENDS`.
"""

from mjmarl.backends.base import CAPABILITIES, Backend
from mjmarl.backends.cpu import CpuBackend, CpuPhysics
from mjmarl.backends.mjx import MjxBackend
from mjmarl.backends.warp import WarpBackend

#: backend classes by the name ``make_batch(..., backend=NAME)`` takes
BACKENDS: dict[str, type[Backend]] = {"cpu": CpuBackend, "mjx": MjxBackend, "warp": WarpBackend}


def supporting(capability: str) -> list[str]:
    """Names of the backends that have ``capability`` (see :data:`CAPABILITIES`)."""
    return [name for name, cls in BACKENDS.items() if capability in cls.capabilities]


__all__ = [
    "BACKENDS",
    "CAPABILITIES",
    "Backend",
    "CpuBackend",
    "CpuPhysics",
    "MjxBackend",
    "WarpBackend",
    "supporting",
]

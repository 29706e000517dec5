"""Tasks: pure array logic (JAX) plus scene building.  One module per task.

Tasks never import a backend; backends never import a task.  The registry in
:mod:`mjmarl.registry` maps preset names to tasks.
"""

from .base import Phys, Task
from .coverage import Coverage
from .delivery import Delivery
from .picking import Picking

#: task name (the ``task`` key of a preset) -> Task class
TASKS: dict[str, type[Task]] = {t.name: t for t in (Picking, Delivery, Coverage)}

__all__ = ["TASKS", "Phys", "Task", "Picking", "Delivery", "Coverage"]

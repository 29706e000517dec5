"""Tasks: pure array logic (JAX) plus scene building, and all else about each task.

One module per task.  Tasks never import a backend or a renderer; backends
never import a task.  The registry in :mod:`mjmarl.engine.registry` maps preset names
to tasks, and :func:`mjmarl.register_task` adds tasks defined elsewhere.
"""

from mjmarl.tasks.base import Phys, Progress, Task
from mjmarl.tasks.coverage import Coverage
from mjmarl.tasks.delivery import Delivery
from mjmarl.tasks.groups import AgentGroup
from mjmarl.tasks.picking import Picking
from mjmarl.tasks.scout import ScoutPick

#: task name (the ``task`` key of a preset) -> Task class (see mjmarl.register_task)
TASKS: dict[str, type[Task]] = {t.name: t for t in (Picking, Delivery, Coverage, ScoutPick)}

__all__ = [
    "TASKS",
    "AgentGroup",
    "Phys",
    "Progress",
    "Task",
    "Picking",
    "Delivery",
    "Coverage",
    "ScoutPick",
]

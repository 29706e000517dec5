"""Presets: TOML files in ``tasks/`` naming a task and overrides of its Config.

A preset file looks like::

    task = "picking"
    description = "4 robots, 4 items, levels 1-2"
    [config]
    n_agents = 4
    [train.sb3]           # optional: trainer defaults for this preset, per algorithm
    net_arch = [128, 128]

A preset is named by its file's stem, or given as the path of any ``.toml``
file (``mjmarl eval my_preset.toml``).

**Tasks of your own.**  ``task`` names a registered task (``picking``,
``delivery``, ``coverage`` and whatever :func:`register_task` added), or points
to a Task class that the preset's loading imports and registers:

- ``task = "rendezvous.py:Rendezvous"``: class ``Rendezvous`` of the file
  ``rendezvous.py``, a path relative to the TOML file (or absolute);
- ``task = "mypackage.tasks:Rendezvous"``: an importable module's class.

So a task written in one file, next to its preset, works with every tool
(``mjmarl eval rendezvous.toml``, ``mjmarl.make_batch("rendezvous.toml", 8)``)
without flags or edits to mjmarl.  See ``docs/adding-a-task.md``.

The registry is built from the files on disk: there is no list of names to
keep in sync with them.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib
import importlib.util
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mjmarl.config import build_config, shaping_fields, suggest

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib
from mjmarl.tasks import TASKS, Task
from mjmarl.util.paths import presets_dir


@dataclass(frozen=True)
class Preset:
    name: str
    task: str
    description: str
    config: dict
    path: Path
    #: trainer defaults by algorithm (the ``[train.ALGO]`` tables), e.g. ``{"sb3": {...}}``
    train: dict = dataclasses.field(default_factory=dict)


def register_task(cls: type[Task]) -> type[Task]:
    """Register a Task class under its ``name`` so presets can name it; returns ``cls``.

    ``cls`` must subclass :class:`~mjmarl.tasks.Task` and declare a ``name`` and
    a ``Config`` dataclass.  Registering the same class again does nothing;
    another class under a taken name raises ValueError.  Usable as a decorator.
    """
    if not (isinstance(cls, type) and issubclass(cls, Task)):
        raise TypeError(f"register_task needs a subclass of mjmarl.tasks.Task, got {cls!r}")
    name = cls.__dict__.get("name")
    if not (isinstance(name, str) and name):
        raise ValueError(f"task class {cls.__qualname__} must set a class attribute name = '...'")
    config = getattr(cls, "Config", None)
    if not (isinstance(config, type) and dataclasses.is_dataclass(config)):
        raise ValueError(f"task class {cls.__qualname__} must set Config to a dataclass")
    taken = TASKS.get(name)
    if taken is not None and taken is not cls:
        raise ValueError(
            f"task name {name!r} is taken by {taken.__module__}.{taken.__qualname__}; "
            f"{cls.__module__}.{cls.__qualname__} needs another name"
        )
    TASKS[name] = cls
    return cls


def load_object(ref: str, base_dir: Path | str | None = None) -> Any:
    """The object a ``"module:attr"`` or ``"path/file.py:attr"`` reference names.

    A ``.py`` path is relative to ``base_dir`` (default: the working directory);
    each file is imported once per process (a second load returns the same
    objects, so a task class stays one class).
    """
    mod_ref, sep, attr = str(ref).rpartition(":")
    if not (sep and mod_ref and attr):
        raise ValueError(f"{ref!r} is not a reference of the form 'module:attr' or 'file.py:attr'")
    if mod_ref.endswith(".py"):
        file = (Path(base_dir or ".") / mod_ref).resolve()
        if not file.is_file():
            raise ImportError(f"no such file {file}")
        digest = hashlib.sha1(str(file).encode()).hexdigest()[:12]
        mod_name = f"mjmarl_user_{file.stem}_{digest}"
        module = sys.modules.get(mod_name)
        if module is None:
            spec = importlib.util.spec_from_file_location(mod_name, file)
            module = importlib.util.module_from_spec(spec)
            sys.modules[mod_name] = module  # before exec: dataclasses look the module up
            try:
                spec.loader.exec_module(module)
            except BaseException:
                del sys.modules[mod_name]
                raise
    else:
        module = importlib.import_module(mod_ref)
    try:
        return getattr(module, attr)
    except AttributeError:
        raise AttributeError(f"{mod_ref} has no attribute {attr!r}") from None


def load_preset_file(path: Path) -> Preset:
    """Parse one preset file; malformed files raise ValueError naming the file."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise ValueError(f"preset file {path} does not exist") from None
    except OSError as e:  # a directory, no permission, ...
        raise ValueError(f"preset file {path} cannot be read: {e.strerror or e}") from None
    try:
        text = raw.decode("utf-8")  # TOML is UTF-8 by definition
    except UnicodeDecodeError as e:
        raise ValueError(
            f"preset file {path} is not a TOML text file: byte {raw[e.start]:#04x} at "
            f"offset {e.start} is not UTF-8"
        ) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"preset file {path} is not valid TOML: {e}") from None
    allowed = {"task", "description", "config", "train"}
    extra = set(data) - allowed
    if extra:
        k = sorted(extra)[0]
        raise ValueError(
            f"preset file {path}: unknown top-level key {k!r}; allowed: {sorted(allowed)}"
            f".{suggest(k, allowed)}"
        )
    task = data.get("task")
    if isinstance(task, str) and ":" in task:
        try:
            cls = load_object(task, path.parent)
            task = register_task(cls).name
        except (ImportError, AttributeError, TypeError, ValueError) as e:
            raise ValueError(f"preset file {path}: task {task!r}: {e}") from e
    if task not in TASKS:
        raise ValueError(
            f"preset file {path}: task {task!r} is not a known task; choose one of "
            f"{sorted(TASKS)}, or a class as 'file.py:Class' / 'module:Class'."
            f"{suggest(task, TASKS)}"
        )
    config = data.get("config", {})
    if not isinstance(config, dict):
        raise ValueError(f"preset file {path}: [config] must be a table")
    train = data.get("train", {})
    if not isinstance(train, dict) or not all(isinstance(v, dict) for v in train.values()):
        raise ValueError(
            f"preset file {path}: [train] must hold one table per algorithm, e.g. [train.sb3]"
        )
    return Preset(path.stem, task, str(data.get("description", "")), config, path, train)


def presets() -> dict[str, Preset]:
    """All presets shipped with mjmarl, by name."""
    files = sorted(presets_dir().glob("*.toml"), key=lambda p: p.stem)
    return {p.stem: load_preset_file(p) for p in files}


def list_tasks() -> list[str]:
    """Names of all presets (``picking-4ag``, ...), sorted."""
    return sorted(presets())


def get_preset(name: str) -> Preset:
    """A preset by name, or by path to a TOML file; typos get a suggestion."""
    if str(name).endswith(".toml"):
        return load_preset_file(Path(name))
    table = presets()
    if name not in table:
        raise ValueError(
            f"unknown preset {name!r}.{suggest(name, table)} Available presets: {', '.join(table)}."
        )
    return table[name]


def evaluation_overrides(name: str, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """The overrides an evaluation of a policy trained with ``overrides`` runs under.

    Reward-shaping fields (``field(..., shaping=True)``, e.g. delivery's
    ``shaping``) that the preset or ``overrides`` set are reset to their
    defaults, so evaluations report the task's own return; everything else is
    kept.
    """
    preset = get_preset(name)
    out = dict(overrides or {})
    cls = TASKS[preset.task].Config
    defaults = {f.name: f.default for f in dataclasses.fields(cls)}
    for k in shaping_fields(cls):
        if k in out or k in preset.config:
            out[k] = defaults[k]
    return out


def make_task(name: str, **overrides: Any) -> Task:
    """Build the Task of a preset with ``overrides`` applied to its Config."""
    preset = get_preset(name)
    cls = TASKS[preset.task]
    cfg = build_config(cls.Config, preset.config, source=f"preset {preset.name!r}")
    if overrides:
        merged = {**preset.config, **overrides}
        cfg = build_config(cls.Config, merged, source="overrides")
    return cls(cfg)

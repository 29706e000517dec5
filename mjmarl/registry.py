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

The registry is built from the files on disk: there is no list of names to
keep in sync with them.
"""

from __future__ import annotations

import dataclasses
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .config import build_config, shaping_fields, suggest

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib
from .paths import presets_dir
from .tasks import TASKS, Task


@dataclass(frozen=True)
class Preset:
    name: str
    task: str
    description: str
    config: dict
    path: Path
    #: trainer defaults by algorithm (the ``[train.ALGO]`` tables), e.g. ``{"sb3": {...}}``
    train: dict = dataclasses.field(default_factory=dict)


def load_preset_file(path: Path) -> Preset:
    """Parse one preset file; malformed files raise ValueError naming the file."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"preset file {path} does not exist") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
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
    if task not in TASKS:
        raise ValueError(
            f"preset file {path}: task {task!r} is not a known task; choose one of "
            f"{sorted(TASKS)}.{suggest(task, TASKS)}"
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

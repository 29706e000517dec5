"""Curricula of the JAX PPO trainers (``mjmarl train PRESET --curriculum FILE.toml``).

A curriculum is an ordered list of **stages**, each a set of config overrides
of the preset (on top of the run's ``--set``), trained in turn; after the last
listed stage comes the **target**, the preset itself with the run's ``--set``,
which trains until ``--total-timesteps``.  The train state (parameters,
optimiser, normalisation statistics, learning-rate schedule) carries over
from stage to stage; each stage starts its envs afresh.  A file::

    preset = "delivery-tiny-2ag"     # optional: the preset it is written for
    description = "..."              # optional

    [[stage]]
    name = "shaped"                  # for logs and summary.json
    set = { shaping = 1.0, station_radius = 0.5 }
    promote_return = 1.0             # promote once the mean task return ...
    window = 10                      # ... of the last 10 updates with episodes reaches 1.0
    max_steps = 2_000_000            # or after this many env steps (per seed) in the stage

Stages are not cumulative: each one's ``set`` applies to the preset (and the
run's ``--set``) alone.  The stages' budgets count within ``--total-timesteps``
(and the learning-rate schedule runs over the whole run).
A stage needs ``promote_return`` or ``max_steps`` (else it never ends);
with both, whichever comes first promotes.  The **task return** is the team
return without reward-shaping terms (``charts/task_return``, else
``charts/episode_return``), the mean over seeds of each update's finished
episodes: all seeds move together, as they share the env.

Stages must keep the spaces of the target: agents, observation size, action
space and (for a centralised critic) the global state size; a stage that
changes them is an error naming it (e.g. delivery's shelf layout sets the
state size: change times, radii, requests or shaping instead).  Action boxes
may differ: the policy's normalised actions map onto each stage's box.

``curriculum/stage`` (0-based; the target is ``len(stages)``) and
``curriculum/stage_steps`` are logged every update (``metrics.jsonl`` and
Rerun's ``metrics.rrd``); checkpoints hold the stage and its return window, so
a resumed run continues in its stage; the final evaluation and the recording
always run on the target.  Shipped curricula live in ``tasks/curricula/`` and
are found by name (``--curriculum delivery-tiny-2ag``).
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path
from typing import Any, NamedTuple

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

STAGE_KEYS = ("name", "set", "promote_return", "window", "max_steps")
FILE_KEYS = ("preset", "description", "stage")


@dataclasses.dataclass(frozen=True)
class Stage:
    """One stage: config overrides and when to move on."""

    name: str
    set: dict[str, Any]
    promote_return: float | None = None
    window: int = 10
    max_steps: int | None = None


@dataclasses.dataclass(frozen=True)
class Curriculum:
    """The stages before the target (the preset with the run's ``--set``)."""

    path: str
    stages: tuple[Stage, ...]
    preset: str | None = None
    description: str = ""

    @property
    def target(self) -> int:
        """Index of the target stage."""
        return len(self.stages)

    def name(self, k: int) -> str:
        return "target" if k == self.target else self.stages[k].name

    def overrides(self, k: int, base: dict) -> dict:
        """Config overrides of stage ``k``: ``base`` (the run's ``--set``), then the stage's."""
        return dict(base) if k == self.target else {**base, **self.stages[k].set}

    def as_dict(self) -> dict:
        """JSON-ready (checkpoints, summary.json)."""
        return {
            "path": self.path,
            "preset": self.preset,
            "stages": [dataclasses.asdict(s) for s in self.stages],
        }


def curricula_dir() -> Path:
    """Where the shipped curricula are (``tasks/curricula``)."""
    from mjmarl.util.paths import presets_dir

    return presets_dir() / "curricula"


def resolve(name: str) -> Path:
    """The file of ``--curriculum NAME``: a path to a TOML file, or a shipped curriculum."""
    p = Path(name)
    if p.suffix == ".toml":
        if not p.is_file():
            raise ValueError(f"--curriculum {name}: no such file")
        return p
    shipped = {f.stem: f for f in sorted(curricula_dir().glob("*.toml"))}
    if name not in shipped:
        from mjmarl.config import suggest

        raise ValueError(
            f"--curriculum {name!r} is neither a .toml file nor a shipped curriculum."
            f"{suggest(name, shipped)} Shipped: {', '.join(shipped) or 'none'}."
        )
    return shipped[name]


def load(name: str) -> Curriculum:
    """Parse and check a curriculum file (see the module docs); errors name the file,
    the stage and the key."""
    from mjmarl.config import suggest

    path = resolve(name)
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"curriculum {path} is not valid TOML: {e}") from None
    for k in data:
        if k not in FILE_KEYS:
            raise ValueError(
                f"curriculum {path}: unknown key {k!r}.{suggest(k, FILE_KEYS)} "
                f"Valid keys: {', '.join(FILE_KEYS)}."
            )
    raw = data.get("stage", [])
    if not isinstance(raw, list) or not raw:
        raise ValueError(f"curriculum {path}: no [[stage]] tables (a curriculum needs >= 1)")
    stages, names = [], set()
    for i, st in enumerate(raw):
        where = f"curriculum {path}, stage {i + 1}"
        for k in st:
            if k not in STAGE_KEYS:
                raise ValueError(
                    f"{where}: unknown key {k!r}.{suggest(k, STAGE_KEYS)} "
                    f"Valid keys: {', '.join(STAGE_KEYS)}."
                )
        name_i = str(st.get("name", f"stage{i + 1}"))
        if name_i in names or name_i == "target":
            raise ValueError(f"{where}: the name {name_i!r} is taken (or reserved: 'target')")
        names.add(name_i)
        over = st.get("set", {})
        if not isinstance(over, dict):
            raise ValueError(f"{where}: 'set' must be a table of config overrides")
        ret, steps, window = st.get("promote_return"), st.get("max_steps"), st.get("window", 10)
        if ret is None and steps is None:
            raise ValueError(f"{where} ({name_i}): needs promote_return or max_steps (or both)")
        if steps is not None and (not isinstance(steps, int) or steps < 1):
            raise ValueError(f"{where} ({name_i}): max_steps must be a positive int, got {steps}")
        if not isinstance(window, int) or window < 1:
            raise ValueError(f"{where} ({name_i}): window must be a positive int, got {window}")
        over = {k: tuple(v) if isinstance(v, list) else v for k, v in over.items()}
        r = None if ret is None else float(ret)
        stages.append(Stage(name_i, over, r, window, steps))
    return Curriculum(str(path), tuple(stages), data.get("preset"), data.get("description", ""))


def check(cur: Curriculum, preset: str, base: dict, centralised: bool) -> None:
    """Every stage builds and keeps the target's spaces (module docs), else ValueError."""
    from mjmarl.engine.registry import get_preset, make_task

    if cur.preset is not None and get_preset(cur.preset).path != get_preset(preset).path:
        raise ValueError(f"curriculum {cur.path} is for preset {cur.preset!r}, not {preset!r}")
    target = make_task(preset, **base)

    def spaces(t):
        act = ("discrete", len(t.discrete_table)) if t.discrete_table is not None else t.act_dim
        out = {"n_agents": t.n_agents, "observation size": t.obs_dim, "action space": act}
        if centralised:
            out["global state size"] = t.state_dim
        return out

    want = spaces(target)
    for k, st in enumerate(cur.stages):
        try:
            task = make_task(preset, **cur.overrides(k, base))
        except (ValueError, TypeError) as e:
            raise ValueError(f"curriculum {cur.path}, stage {st.name!r}: {e}") from None
        got = spaces(task)
        for what, v in got.items():
            if v != want[what]:
                raise ValueError(
                    f"curriculum {cur.path}, stage {st.name!r} changes the {what} "
                    f"({v} instead of the target's {want[what]}, overrides {st.set}): stages "
                    "must keep the target's spaces"
                )


class Progress(NamedTuple):
    """Where a run is in its curriculum (saved in checkpoints)."""

    stage: int = 0
    stage_start: int = 0  # env steps per seed when the stage began
    returns: tuple[float, ...] = ()  # task returns of the stage's last updates (its window)
    promotions: tuple[int, ...] = ()  # env steps of each promotion so far

    def as_dict(self) -> dict:
        return {
            "stage": self.stage,
            "stage_start": self.stage_start,
            "returns": list(self.returns),
            "promotions": list(self.promotions),
        }

    @classmethod
    def from_dict(cls, d: dict) -> Progress:
        return cls(
            int(d["stage"]), int(d["stage_start"]), tuple(d["returns"]), tuple(d["promotions"])
        )


def advance(cur: Curriculum, p: Progress, step: int, task_return: float | None) -> Progress:
    """``p`` after an update that ended at ``step`` env steps with ``task_return`` (None:
    no episode ended): promoted to the next stage when the window's mean return reaches
    ``promote_return`` or the stage has run ``max_steps``."""
    if p.stage >= cur.target:
        return p
    st = cur.stages[p.stage]
    returns = p.returns
    if task_return is not None:
        returns = (returns + (float(task_return),))[-st.window :]
    by_return = (
        st.promote_return is not None
        and len(returns) == st.window
        and sum(returns) / st.window >= st.promote_return
    )
    by_steps = st.max_steps is not None and step - p.stage_start >= st.max_steps
    if by_return or by_steps:
        return Progress(p.stage + 1, step, (), p.promotions + (step,))
    return p._replace(returns=returns)

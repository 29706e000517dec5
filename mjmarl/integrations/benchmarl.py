"""BenchMARL tasks over mjmarl presets: any BenchMARL algorithm runs on any preset.

::

    from benchmarl.algorithms import MappoConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models import MlpConfig
    from mjmarl.integrations import benchmarl as mjb

    experiment = Experiment(
        task=mjb.task("picking-4ag", max_steps=100),  # a preset (or .toml path) + overrides
        algorithm_config=MappoConfig.get_from_yaml(),
        model_config=MlpConfig.get_from_yaml(),
        seed=0,
        config=ExperimentConfig.get_from_yaml(),
    )
    experiment.run()

:class:`MjMarlTaskClass` is a BenchMARL ``TaskClass``: ``name`` is the preset
(a shipped preset's name, or the path of a ``.toml`` preset file: then ``name``
is the file's stem, which BenchMARL puts in folder names, and ``preset`` holds
the path) and ``config`` holds overrides of the task's Config.

**The env** BenchMARL builds is TorchRL's ``PettingZooWrapper`` over
:func:`mjmarl.parallel_env` (``render_mode="rgb_array"``; frames are drawn only
when asked for): one TorchRL (and so BenchMARL) group per agent group of the
task (:mod:`mjmarl.tasks.groups`: ``"robot"``, ``"drone"``, or both in a mixed
team; ``group_map`` is the ParallelEnv's ``group_map``), each with its own
observation and action specs, so BenchMARL gives every group its own policy
(and, for MAPPO, critic); ``(group, "observation")``, the task's global state
as ``"state"`` (MAPPO's critic and QMIX's mixer read it), a ``(group, "mask")``
of the agents still in the episode, and the episode done when *every* agent is
(``done_on_any=False``): a coverage episode goes on after a drone dies; the dead
drone's observation and reward are zero and the action TorchRL still sends for
it is ignored by the env.

**Actions**: BenchMARL asks for continuous or discrete actions.  Continuous
keeps the preset's ``action_mode``; discrete sets ``action_mode="discrete"``
(``Discrete(k)``, sent as categorical integers).  An ``action_mode`` in
``config`` pins the choice: only that kind is then supported.

**Seeds**: the k-th env one env function builds is seeded ``seed + k``, so the
envs of a ``SerialEnv`` (BenchMARL's default collection; TorchRL builds one env
first to read its specs, so the collecting envs get ``seed + 1``, ``seed + 2``,
...) run different episodes; every later episode of an env draws its seed from
the env's own generator.  With ``parallel_collection=True`` every worker
process gets its own copy of the function as it stood (one env built), so all
workers start from ``seed + 1``: their episodes differ only by their actions.

**Pickling**: a task is its name, preset and config; BenchMARL pickles it into
the experiment's ``config.pkl`` (``Experiment.reload_from_file``) and deep-copies
it freely.  Envs are never pickled: the env function (a plain picklable object)
builds them in the process that runs them.

BenchMARL's hydra entry point (``benchmarl/run.py task=env/task``) reads tasks
from its own package's enum list; use the Python API above instead.
"""

from __future__ import annotations

import copy
import dataclasses
from pathlib import Path
from typing import Any

from benchmarl.environments.common import TaskClass
from torchrl.data import Composite
from torchrl.envs import EnvBase, PettingZooWrapper

import mjmarl
from mjmarl.engine.registry import make_task

__all__ = ["MjMarlTaskClass", "make_env", "task"]


def make_env(
    preset: str, *, seed: int | None = None, device: Any = "cpu", **overrides: Any
) -> PettingZooWrapper:
    """TorchRL env of one mjmarl env of ``preset``, as BenchMARL runs it (see module docs)."""
    env = mjmarl.parallel_env(preset, render_mode="rgb_array", **overrides)
    return PettingZooWrapper(
        env,
        group_map=env.group_map,
        return_state=True,
        use_mask=True,
        categorical_actions=True,
        done_on_any=False,
        seed=seed,
        device=device,
    )


@dataclasses.dataclass
class EnvFunction:
    """Picklable env constructor BenchMARL calls once per env; the k-th env gets ``seed + k``."""

    preset: str
    overrides: dict
    seed: int | None
    device: Any
    built: int = 0

    def __call__(self) -> PettingZooWrapper:
        seed = None if self.seed is None else self.seed + self.built
        self.built += 1
        return make_env(self.preset, seed=seed, device=self.device, **copy.deepcopy(self.overrides))


class MjMarlTaskClass(TaskClass):
    """A BenchMARL task: an mjmarl preset with Config overrides (see module docs).

    Args:
        name: the task's name in BenchMARL (experiment and folder names); also
            the preset to build unless ``preset`` is given.
        config: overrides of the task's Config, e.g. ``{"max_steps": 100}``.
        preset: a preset name or ``.toml`` path, when it differs from ``name``.
    """

    def __init__(self, name: str, config: dict[str, Any] | None, preset: str | None = None):
        super().__init__(name, config)
        self.preset = name if preset is None else str(preset)

    def _built(self):
        """Our Task of this preset and config (its Config checked, its model built)."""
        return make_task(self.preset, **self.config)

    def _discrete_now(self) -> bool:
        return self._built().discrete_table is not None

    def supports_continuous_actions(self) -> bool:
        return not self._discrete_now()

    def supports_discrete_actions(self) -> bool:
        if self._discrete_now():
            return True
        if "action_mode" in self.config:  # pinned to a continuous mode
            return False
        fields = {f.name: f for f in dataclasses.fields(self._built().cfg)}
        mode = fields.get("action_mode")
        return mode is not None and "discrete" in (mode.metadata.get("choices") or ())

    def get_env_fun(
        self, num_envs: int, continuous_actions: bool, seed: int | None, device: Any
    ) -> EnvFunction:
        """The env function of this task; ``num_envs`` is left to BenchMARL's SerialEnv."""
        overrides = copy.deepcopy(self.config)
        discrete_now = self._discrete_now()
        if continuous_actions and discrete_now:
            raise ValueError(f"{self}: action_mode='discrete' has no continuous actions")
        if not continuous_actions and not discrete_now:
            if not self.supports_discrete_actions():
                raise ValueError(f"{self}: this task has no discrete action_mode")
            overrides["action_mode"] = "discrete"
        return EnvFunction(self.preset, overrides, seed, device)

    def max_steps(self, env: EnvBase) -> int:
        return self._built().max_steps

    def has_render(self, env: EnvBase) -> bool:
        return True

    @staticmethod
    def render_callback(experiment, env: EnvBase, data) -> Any:
        """The current frame, (H, W, 3) uint8, of the env BenchMARL evaluates."""
        return env.render()

    def group_map(self, env: EnvBase) -> dict[str, list[str]]:
        return env.group_map

    def _group_entries(self, env: EnvBase, key: str) -> Composite:
        """The env's observation spec with only ``key`` in each group (no state)."""
        spec = env.observation_spec.clone()
        for group in self.group_map(env):
            for k in list(spec[group].keys()):
                if k != key:
                    del spec[group][k]
        if "state" in spec.keys():
            del spec["state"]
        return spec

    def observation_spec(self, env: EnvBase) -> Composite:
        return self._group_entries(env, "observation")

    def _optional_entries(self, env: EnvBase, key: str) -> Composite | None:
        spec = self._group_entries(env, key)
        for group in self.group_map(env):
            if spec[group].is_empty():
                del spec[group]
        return None if spec.is_empty() else spec

    def info_spec(self, env: EnvBase) -> Composite | None:
        return self._optional_entries(env, "info")

    def action_mask_spec(self, env: EnvBase) -> Composite | None:
        return self._optional_entries(env, "action_mask")

    def state_spec(self, env: EnvBase) -> Composite | None:
        if "state" in env.observation_spec.keys():
            return Composite({"state": env.observation_spec["state"].clone()})
        return None

    def action_spec(self, env: EnvBase) -> Composite:
        return env.full_action_spec

    @staticmethod
    def env_name() -> str:
        return "mjmarl"

    def __eq__(self, other):
        return super().__eq__(other) and self.preset == other.preset

    def __repr__(self):
        where = "" if self.preset == self.name else f", preset={self.preset!r}"
        return f"{type(self).__name__}.{self.name}: (config={self.config}{where})"


def task(preset: str, **overrides: Any) -> MjMarlTaskClass:
    """The BenchMARL task of ``preset`` (a name or a ``.toml`` path) with Config ``overrides``.

    The preset and overrides are checked here (a typo raises now, not inside
    the experiment).  A ``.toml`` path is made absolute, so worker processes
    started elsewhere find it.
    """
    preset = str(preset)
    if preset.endswith(".toml"):
        path = Path(preset).resolve()
        out = MjMarlTaskClass(path.stem, dict(overrides), preset=str(path))
    else:
        out = MjMarlTaskClass(preset, dict(overrides))
    out._built()
    return out

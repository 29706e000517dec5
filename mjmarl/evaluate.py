"""Evaluate a policy over N episodes of a preset, all episodes batched.

:func:`evaluate` runs ``episodes`` episodes on one :class:`~mjmarl.engine.BatchEnv`
of ``B = episodes`` envs (or ``B = num_envs``; env ``i`` then plays episodes ``i,
i + B, ...`` so every env plays its share and early-finishing envs do not bias the
sample) and returns an :class:`EvalResult` with, per episode:

- the **team return**: the sum over agents of the episode's return, and for a task
  of several agent groups (:mod:`mjmarl.tasks.groups`) each group's part of it
  (``group_returns``; ``mean_return/<group>`` in the summary);
- **completion**, as the task's :meth:`~mjmarl.tasks.Task.progress` declares it:
  the episode's total of one event reaches a goal (picking: every item
  collected; delivery: ``n_agents`` shelves delivered, one per agent on average;
  coverage: every target covered); never, for a task that declares no progress;
- **steps to complete**: the control step (1-based) at which completion happened,
  NaN if it never did;
- the task's metrics, event totals over divisors (picking ``collected_fraction``;
  delivery ``deliveries_per_agent``, ``returns_per_agent``; coverage
  ``covered_fraction``, ``deaths``);

plus the allocation time of a scripted policy (``solve_time_s``: total seconds in
:func:`mjmarl.baselines.allocation.solve` over the run, 0 for other policies) and
``max_return``, the task's :meth:`~mjmarl.tasks.Task.max_return` (the largest team
return the reward allows; None where it has none, e.g. delivery's grows with time).

Episode ``i`` of a run with ``seed`` is env ``i``'s episode of
``reset(seed_key(seed))`` (``jax.random.PRNGKey(seed)`` below 2**32) on ``B`` envs,
so results depend on ``B``.
``mjmarl eval`` (:mod:`mjmarl.tools.cli`) prints a table or, with ``--json``, one object with
the keys ``preset, policy, allocator, episodes, mean_return, std_return,
completion_rate, mean_steps_to_complete, solve_time_s`` (and a few more, see
:meth:`EvalResult.summary`).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from mjmarl.engine import BatchEnv, make_batch, seed_key

__all__ = ["EvalResult", "RandomPolicy", "as_policy", "evaluate"]

SUMMARY_KEYS = (
    "preset",
    "policy",
    "allocator",
    "episodes",
    "mean_return",
    "std_return",
    "completion_rate",
    "mean_steps_to_complete",
    "solve_time_s",
)


@dataclasses.dataclass(frozen=True, eq=False)
class EvalResult:
    """Per-episode results of :func:`evaluate` (arrays of length ``episodes``)."""

    preset: str
    policy: str
    allocator: str | None
    seed: int
    num_envs: int
    returns: np.ndarray  # (E,) team return (sum over agents)
    completed: np.ndarray  # (E,) bool
    steps_to_complete: np.ndarray  # (E,) float, NaN when never completed
    episode_steps: np.ndarray  # (E,) int control steps of each episode
    metrics: dict[str, np.ndarray]  # task metrics, (E,) each
    max_return: float | None
    solve_time_s: float  # total allocation time of the run
    n_solves: int
    wall_s: float
    #: per agent group (tasks of several groups only): (E,) the group's agents' summed return
    group_returns: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)

    @property
    def episodes(self) -> int:
        return int(len(self.returns))

    @property
    def mean_return(self) -> float:
        return float(np.mean(self.returns))

    @property
    def std_return(self) -> float:
        return float(np.std(self.returns))

    @property
    def completion_rate(self) -> float:
        return float(np.mean(self.completed))

    @property
    def mean_steps_to_complete(self) -> float | None:
        """Mean over the completed episodes; None when none completed."""
        done = self.steps_to_complete[np.isfinite(self.steps_to_complete)]
        return float(np.mean(done)) if done.size else None

    @property
    def return_fraction(self) -> float | None:
        """Mean team return / ``max_return`` (None where no maximum is defined)."""
        if not self.max_return:
            return None
        return self.mean_return / self.max_return

    def summary(self) -> dict[str, Any]:
        """JSON-ready dict: :data:`SUMMARY_KEYS`, then extras and mean task metrics."""
        out: dict[str, Any] = {
            "preset": self.preset,
            "policy": self.policy,
            "allocator": self.allocator,
            "episodes": self.episodes,
            "mean_return": self.mean_return,
            "std_return": self.std_return,
            "completion_rate": self.completion_rate,
            "mean_steps_to_complete": self.mean_steps_to_complete,
            "solve_time_s": self.solve_time_s,
            "solve_time_per_episode_s": self.solve_time_s / self.episodes,
            "n_solves": self.n_solves,
            "max_return": self.max_return,
            "return_fraction": self.return_fraction,
            "num_envs": self.num_envs,
            "seed": self.seed,
            "wall_s": self.wall_s,
        }
        for g, v in self.group_returns.items():
            out[f"mean_return/{g}"] = float(np.mean(v))
        for k, v in self.metrics.items():
            out[k] = float(np.mean(v))
        return out


class _Tracker:
    """Completion and metrics of the running episode of every env, as the task's
    :meth:`~mjmarl.tasks.Task.progress` declares them (none where it returns None)."""

    def __init__(self, task, b: int):
        self.spec = spec = task.progress()
        names = [] if spec is None else [spec.goal_event, *(e for e, _ in spec.metrics.values())]
        self.counts = {e: np.zeros(b, np.int64) for e in dict.fromkeys(names)}
        self.done_at = np.full(b, np.nan)

    def step(self, events, t):
        if self.spec is None:
            return
        for name, total in self.counts.items():
            ev = np.asarray(events[name])
            total += ev.reshape(ev.shape[0], -1).sum(-1)
        now = np.isnan(self.done_at) & (self.counts[self.spec.goal_event] >= self.spec.goal)
        self.done_at = np.where(now, t, self.done_at)

    def metrics(self, i: int) -> dict[str, float]:
        if self.spec is None:
            return {}
        return {k: self.counts[e][i] / d for k, (e, d) in self.spec.metrics.items()}

    def clear(self, i: int):
        for total in self.counts.values():
            total[i] = 0
        self.done_at[i] = np.nan


def _positive_int(x, name):
    if not isinstance(x, (int, np.integer)) or isinstance(x, bool) or x < 1:
        raise ValueError(f"{name} must be a positive int, got {x!r}")
    return int(x)


class RandomPolicy:
    """Uniform random actions for every agent of every env, from a NumPy generator
    seeded by ``seed`` (never global state)."""

    __name__ = "random"

    def __init__(self, env, seed: int = 0):
        self.env = env
        self.rng = np.random.default_rng(seed)

    def __call__(self, state, obs) -> np.ndarray:
        env = self.env
        if env.discrete:
            return self.rng.integers(0, env.action_space.n, env.action_shape, dtype=np.int32)
        lo, hi = env.action_space.low, env.action_space.high
        return self.rng.uniform(lo, hi, env.action_shape).astype(np.float32)


def as_policy(policy, env, seed: int = 0):
    """``policy`` as a callable ``policy(state, obs) -> actions`` for ``env``:
    ``"random"`` is :class:`RandomPolicy` seeded by ``seed``, a callable is itself;
    anything else raises ValueError (:func:`mjmarl.policies.make_policy` resolves
    other names, run folders and checkpoints)."""
    if isinstance(policy, str) and policy == "random":
        return RandomPolicy(env, seed)
    if callable(policy):
        return policy
    raise ValueError(
        f"policy must be a callable policy(state, obs) -> actions or 'random', got "
        f"{policy!r} (mjmarl.policies.make_policy resolves names and checkpoints)"
    )


def evaluate(
    preset_or_env: str | BatchEnv,
    policy: Callable | str = "random",
    episodes: int = 10,
    *,
    seed: int = 0,
    num_envs: int | None = None,
    name: str | None = None,
    **overrides,
) -> EvalResult:
    """Run ``episodes`` episodes under ``policy`` and collect the results (module docs).

    Args:
        preset_or_env: a preset name (``overrides`` replace its config fields) or a
            BatchEnv (its ``num_envs`` is the batch size; no overrides then).
        policy: a callable ``policy(state, obs) -> actions`` for the env's batch, or
            ``"random"`` (:class:`RandomPolicy` seeded by ``seed``); other names and
            checkpoints are resolved by :func:`mjmarl.policies.make_policy`.
        episodes: number of episodes.
        seed: seed of the episodes and of the random policy.
        num_envs: envs stepped at once (default: all episodes at once).
        name: the policy's name in the result (default: the callable's name).
    """
    episodes = _positive_int(episodes, "episodes")
    if num_envs is not None:
        num_envs = _positive_int(num_envs, "num_envs")
    if isinstance(preset_or_env, BatchEnv):
        if overrides:
            raise ValueError("config overrides need a preset name, not a BatchEnv")
        env = preset_or_env
        preset = getattr(env.task, "preset_name", env.task.name)
    else:
        preset = preset_or_env
        b = episodes if num_envs is None else min(num_envs, episodes)
        env = make_batch(preset, b, **overrides)
    b = env.num_envs
    act = as_policy(policy, env, seed)
    name = name or getattr(act, "__name__", type(act).__name__)
    alloc_name = getattr(act, "allocator", None)
    solve0 = float(getattr(act, "solve_time_s", 0.0))
    nsolve0 = int(getattr(act, "n_solves", 0))

    quota = np.array([len(range(i, episodes, b)) for i in range(b)])
    played = np.zeros(b, np.int64)
    results: list[list[tuple]] = [[] for _ in range(b)]
    tracker = _Tracker(env.task, b)
    steps = np.zeros(b, np.int64)
    start = time.perf_counter()
    groups = env.groups if env.grouped else ()
    state, obs = env.reset(seed_key(seed))
    while np.any(played < quota):
        actions = act(state, obs)
        state, obs, _, _, _, info = env.step(state, actions)
        steps += 1
        tracker.step(info["events"], steps)
        done = np.asarray(info["done"])
        if done.any():
            ret = np.asarray(info["episode_return"])
            for i in np.flatnonzero(done):
                if played[i] < quota[i]:
                    results[i].append(
                        (
                            float(ret[i].sum()),
                            bool(np.isfinite(tracker.done_at[i])),
                            float(tracker.done_at[i]),
                            int(steps[i]),
                            tracker.metrics(i),
                            [float(ret[i, g.start : g.stop].sum()) for g in groups],
                        )
                    )
                    played[i] += 1
                tracker.clear(i)
                steps[i] = 0
    wall = time.perf_counter() - start
    # episode k is env k % B's (k // B)-th episode
    rows = [results[k % b][k // b] for k in range(episodes)]
    metric_names = list(rows[0][4])
    return EvalResult(
        preset=str(preset),
        policy=name,
        allocator=alloc_name,
        seed=int(seed),
        num_envs=b,
        returns=np.array([r[0] for r in rows], np.float64),
        completed=np.array([r[1] for r in rows], bool),
        steps_to_complete=np.array([r[2] for r in rows], np.float64),
        episode_steps=np.array([r[3] for r in rows], np.int64),
        metrics={k: np.array([r[4][k] for r in rows], np.float64) for k in metric_names},
        max_return=env.task.max_return(),
        solve_time_s=float(getattr(act, "solve_time_s", 0.0)) - solve0,
        n_solves=int(getattr(act, "n_solves", 0)) - nsolve0,
        wall_s=wall,
        group_returns={
            g.name: np.array([r[5][j] for r in rows], np.float64) for j, g in enumerate(groups)
        },
    )

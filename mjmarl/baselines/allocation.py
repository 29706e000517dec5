"""Allocation of agents to tasks: greedy, Hungarian, LP rounding and exact MILP.

One entry point, :func:`solve`::

    from mjmarl.baselines.allocation import solve

    alloc = solve(utility, method="milp", capacity=2, requirement=[2, 0, 1])
    alloc.assignment   # (A, T) int8 0/1 matrix
    alloc.agent_task   # (A,) task index per agent, -1 = idle
    alloc.value        # objective of the assignment (see "Value" below)

Model
-----
``utility`` is a finite float ``(A, T)`` matrix: ``utility[a, t]`` is what agent ``a``
earns on task ``t``.  NaN and +-inf are rejected with a ``ValueError``; to forbid
pairs pass ``allowed=``, an ``(A, T)`` bool array (False = ``a`` may not do ``t``).

* Every agent does at most one task; staying idle is always allowed.
* ``capacity``: an int or a ``(T,)`` int array, the most agents a task takes
  (default 1).  Capacity 0 closes a task.
* ``requirement``: ``None`` (no requirement), an int or a ``(T,)`` array.
  Without ``levels`` it counts agents: task ``t`` counts only with at least
  ``requirement[t]`` agents (integers).  With ``levels=``, an ``(A,)`` array of
  non-negative agent levels, it is a level threshold: task ``t`` counts only if the
  summed level of its agents is ``>= requirement[t]`` (level-based foraging).
  ``requirement[t] = 0`` means no requirement; a count of 1 is the same as none.

Value
-----
A task is *active* when it has at least one agent and its requirement is met.
The value of an assignment is the summed utility of the agents on active tasks;
agents on a task whose requirement is not met are wasted (they add nothing, not
even their negative utilities).  :func:`allocation_value` computes it, and every
solver reports its result through the same function.  The exact solvers model
it with a binary "task active" variable ``y_t`` for each task with a requirement::

    max  sum U[a,t] x[a,t]
    s.t. sum_t x[a,t] <= 1                     (one task per agent)
         sum_a x[a,t] <= cap[t] * y[t]          (capacity; y[t] = 1 without requirement)
         sum_a need[a] x[a,t] >= L[t] * y[t]    (need = 1, or the agent's level)
         x[a,t] <= y[t],  x, y in {0, 1}

Since the objective is maximised and idling is free, no solver assigns a pair that
does not add value: a pair with ``utility <= 0`` is assigned only when that agent is
needed to meet a task's requirement and the task's total stays positive.  Every
solver's result goes through the same clean-up (drop agents with utility <= 0 a task
can do without, agents on tasks whose requirement is unmet, and active tasks whose
total utility is <= 0), so all solvers agree on this and on ties.

Infeasible tasks
----------------
A task whose requirement cannot be met even by the whole team -- more agents needed
than its capacity or than there are allowed agents, or more level than the best
``capacity`` allowed agents have -- is *infeasible*: it is listed in
``Allocation.infeasible`` and left unassigned.  With ``strict=True``, ``solve``
raises a ``ValueError`` naming those tasks instead.  ``Allocation.uncovered`` lists
every task left without an active assignment (it includes the infeasible ones; a
closed or worthless task is uncovered, not infeasible).  Tasks that can each be met
but not all at once are simply uncovered.

Solvers
-------
``"greedy"`` (the default)
    Repeatedly takes the best *move*, scored by utility per agent, while that is
    positive.  A move is either one free agent joining an open task with room (an
    open task: one without requirement, or whose requirement is met), or a group
    of free agents that meets the requirement of a task not yet open, which opens
    it.  A task's group is the better (in summed utility) of two: its largest-need
    agents, fewest first; and its best-utility agents, taken one by one among those
    that still leave the requirement reachable within the capacity (for a count:
    the k best utilities).  With capacity 1 and no requirement this is the classic
    best-pair-first greedy.  The result is feasible, so its value is <= the
    optimum, but it is myopic: an agent with a better single pair is taken before a
    group that would earn more together.  Group moves wait in a heap and are only
    recomputed when one of their agents was taken (lazy greedy).
``"hungarian"``
    ``scipy.optimize.linear_sum_assignment`` on the positive utilities (the others
    as 0, dropped afterwards), for the one-agent-per-task case only: every capacity
    <= 1.  A requirement then only says which single agents may do the task (level
    >= requirement; a count of 2 or more makes the task infeasible).  Rectangular
    matrices are fine.  Any capacity above 1 raises a ``ValueError`` pointing to
    the other methods.  Exact.
``"lp"``
    The LP relaxation of the model above (``scipy.optimize.linprog``, HiGHS dual
    simplex, so the solution is a vertex).  ``lp_bound`` is the relaxation's optimum
    (>= the true optimum) and ``lp_integral`` says whether that solution was already
    0/1 -- then it is the result, and optimal (always so without requirements: the
    constraint matrix is then totally unimodular).  Otherwise it is rounded: the
    pairs at 1 are kept and three completions are tried -- the greedy from there;
    the greedy run on the LP values over the LP's support, then on the utilities;
    and the plain greedy -- each followed by a local search (best single-agent move
    or two-agent swap while one improves the value); the best is returned.  So
    ``lp`` is always feasible and never below ``greedy``; ``optimal`` is set when
    it reaches ``lp_bound``.  A time limit hit falls back to the greedy.
``"milp"``
    The model above with ``scipy.optimize.milp`` (HiGHS branch and cut, relative gap
    1e-9): the optimum.  If ``time_limit`` stops it, the better of its incumbent and
    the greedy is returned with ``optimal=False``.

``time_limit`` (seconds) applies to the ``lp`` and ``milp`` solves.  Every solver is
deterministic: the same input gives the same assignment (ties go to lower agent and
task indices in the heuristics).  Mean times on random instances, 2-core CPU
(``benchmarks/allocation.py``, table in ``docs/allocation.md``): ``hungarian``
0.2-0.5 ms up to 64 x 64; ``greedy`` 0.4-1 ms at 4 x 4, 3-20 ms at 64 x 64; ``lp``
3-7 ms at 4 x 4, 20-100 ms at 64 x 64; ``milp`` 8-15 ms at 4 x 4, 0.1-0.6 s at
64 x 64 (up to 1.5 s with level requirements).  A scripted policy that re-allocates
often should use ``greedy`` or ``hungarian``; ``milp`` is the exact one.
"""

from __future__ import annotations

import difflib
import heapq
import time
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from scipy import optimize, sparse

__all__ = ["METHODS", "Allocation", "allocation_value", "solve"]

METHODS = ("greedy", "hungarian", "lp", "milp")

_INT_TOL = 1e-6  # an LP/MILP variable within this of 0 or 1 is integral
_MIP_GAP = 1e-9


@dataclass(frozen=True, eq=False)
class Allocation:
    """The result of :func:`solve`.

    ``assignment`` is a read-only ``(A, T)`` int8 0/1 matrix with at most one 1 per
    row.  ``value`` is :func:`allocation_value` of it.  ``optimal`` is True when the
    solver proved the assignment optimal (``hungarian``; ``milp`` unless stopped by
    its time limit; ``lp`` when the rounded value reaches ``lp_bound``), never for
    ``greedy``.  ``infeasible`` and ``uncovered`` are sorted task indices (see the
    module docstring); ``lp_bound`` and ``lp_integral`` are set by ``lp`` only.
    """

    assignment: np.ndarray
    value: float
    method: str
    solve_time_s: float
    optimal: bool
    infeasible: tuple[int, ...] = ()
    uncovered: tuple[int, ...] = ()
    lp_bound: float | None = None
    lp_integral: bool | None = None

    @property
    def agent_task(self) -> np.ndarray:
        """``(A,)`` int64: the task of each agent, -1 for an idle agent."""
        return _agent_task(self.assignment)


@dataclass(frozen=True, eq=False)
class _Problem:
    utility: np.ndarray  # (A, T) float64
    capacity: np.ndarray  # (T,) int64
    need: np.ndarray  # (A,) float64: 1 per agent, or its level
    target: np.ndarray  # (T,) float64: the requirement, 0 = none
    eligible: np.ndarray  # (A, T) bool: allowed, task not closed/infeasible, single-agent fit
    gated: np.ndarray  # (T,) bool: a requirement that some nonempty groups miss (needs y_t)
    infeasible: np.ndarray  # (T,) bool
    best_reach: np.ndarray  # (T,) float64: most need the best `capacity` allowed agents reach
    by_level: bool  # requirement is a summed level (levels= given), else a count


# --------------------------------------------------------------------------- public API


def solve(
    utility: Any,
    method: str = "greedy",
    *,
    capacity: Any = 1,
    requirement: Any = None,
    levels: Any = None,
    allowed: Any = None,
    strict: bool = False,
    time_limit: float | None = None,
) -> Allocation:
    """Allocate agents to tasks; see the module docstring for the model and solvers.

    Args:
        utility: ``(A, T)`` finite float matrix.
        method: ``"greedy"``, ``"hungarian"``, ``"lp"`` or ``"milp"``.
        capacity: int or ``(T,)`` ints >= 0, the most agents per task.
        requirement: ``None``, or int / ``(T,)`` array: agents needed (a count), or with
            ``levels`` the summed level needed.
        levels: ``(A,)`` non-negative agent levels; makes ``requirement`` a level threshold.
        allowed: ``(A, T)`` bool mask of the pairs that may be assigned.
        strict: raise ``ValueError`` for infeasible tasks instead of reporting them.
        time_limit: seconds, for ``lp`` and ``milp``.

    Raises:
        ValueError: bad input, unknown method, ``hungarian`` with a capacity above 1, or
            (with ``strict``) a task whose requirement no assignment can meet.
    """
    start = time.perf_counter()
    method = _check_method(method)
    if not isinstance(strict, bool | np.bool_):
        raise ValueError(f"strict must be a bool, got {strict!r}")
    if time_limit is not None and not (
        isinstance(time_limit, int | float | np.integer | np.floating)
        and not isinstance(time_limit, bool)
        and 0 < time_limit < np.inf
    ):
        raise ValueError(f"time_limit must be a positive number of seconds, got {time_limit!r}")
    p = _problem(utility, capacity, requirement, levels, allowed)
    if strict and p.infeasible.any():
        raise ValueError(_infeasible_message(p))

    lp_bound: float | None = None
    lp_integral: bool | None = None
    if method == "greedy":
        at, optimal = _greedy(p), False
    elif method == "hungarian":
        at, optimal = _hungarian(p), True
    elif method == "lp":
        at, optimal, lp_bound, lp_integral = _lp(p, time_limit)
    else:
        at, optimal = _milp(p, time_limit)
    at = _prune(p, at)
    value, active = _evaluate(p, at)

    assignment = _matrix(at, p.utility.shape[1])
    assignment.setflags(write=False)
    return Allocation(
        assignment=assignment,
        value=value,
        method=method,
        solve_time_s=time.perf_counter() - start,
        optimal=bool(optimal),
        infeasible=tuple(int(t) for t in np.flatnonzero(p.infeasible)),
        uncovered=tuple(int(t) for t in np.flatnonzero(~active)),
        lp_bound=lp_bound,
        lp_integral=lp_integral,
    )


def allocation_value(
    utility: Any,
    assignment: Any,
    *,
    requirement: Any = None,
    levels: Any = None,
    capacity: Any = None,
    allowed: Any = None,
) -> float:
    """The value of an ``(A, T)`` 0/1 ``assignment``: utilities summed over active tasks.

    A task is active when it has an agent and meets its ``requirement`` (a count, or
    with ``levels`` a summed level).  Raises ``ValueError`` if an agent has more than
    one task, or, when given, a task exceeds ``capacity`` or a pair is not ``allowed``.
    """
    u = _utility(utility)
    cap = u.shape[0] if capacity is None else capacity
    p = _problem(u, cap, requirement, levels, allowed)
    x = np.asarray(assignment)
    if x.shape != u.shape:
        raise ValueError(f"assignment must have the utility's shape {u.shape}, got {x.shape}")
    if x.dtype.kind not in "biuf" or not np.isin(x, (0, 1)).all():
        raise ValueError("assignment must be a 0/1 (or bool) array")
    x = x.astype(bool)
    many = np.flatnonzero(x.sum(axis=1) > 1)
    if many.size:
        raise ValueError(f"agent {int(many[0])} is assigned to more than one task")
    if capacity is not None:
        over = np.flatnonzero(x.sum(axis=0) > p.capacity)
        if over.size:
            t = int(over[0])
            raise ValueError(
                f"task {t} has {int(x[:, t].sum())} agents, above its capacity {p.capacity[t]}"
            )
    if allowed is not None:
        bad = np.argwhere(x & ~np.asarray(allowed))
        if bad.size:
            raise ValueError(f"pair (agent {bad[0, 0]}, task {bad[0, 1]}) is not allowed")
    return _evaluate(p, _agent_task(x))[0]


# --------------------------------------------------------------------------- validation


def _check_method(method: Any) -> str:
    if isinstance(method, str) and method in METHODS:
        return method
    hint = ""
    if isinstance(method, str):
        close = difflib.get_close_matches(method.lower(), METHODS, n=1, cutoff=0.5)
        hint = f"; did you mean {close[0]!r}?" if close else ""
    raise ValueError(f"unknown method {method!r}{hint} (choose from {', '.join(METHODS)})")


def _utility(utility: Any) -> np.ndarray:
    u = np.asarray(utility)
    if u.dtype.kind not in "biuf":
        raise ValueError(f"utility must be a real numeric array, got dtype {u.dtype}")
    if u.ndim != 2:
        raise ValueError(f"utility must be a 2-D (agents, tasks) array, got shape {u.shape}")
    u = u.astype(np.float64)
    bad = np.argwhere(~np.isfinite(u))
    if bad.size:
        a, t = bad[0]
        raise ValueError(
            f"utility must be finite, but utility[{a}, {t}] = {u[a, t]}; "
            "forbid pairs with allowed= instead"
        )
    return u


def _vector(x: Any, name: str, length: int, integer: bool, per: str) -> np.ndarray:
    """A number or a ``(length,)`` array (one per ``per``) of finite values >= 0, as float64."""
    v = np.asarray(x)
    if v.dtype.kind not in "iuf":
        raise ValueError(f"{name} must be numeric, got {x!r}")
    if v.ndim == 0:
        v = np.full(length, v)
    if v.shape != (length,):
        raise ValueError(
            f"{name} must be a number or a ({length},) array, one per {per}; got shape {v.shape}"
        )
    v = v.astype(np.float64)
    bad = np.flatnonzero(~np.isfinite(v) | (v < 0))
    if bad.size:
        raise ValueError(f"{name} must be finite and >= 0, got {name}[{bad[0]}] = {v[bad[0]]:g}")
    if integer and (v != np.round(v)).any():
        i = int(np.flatnonzero(v != np.round(v))[0])
        raise ValueError(f"{name} must be integers, got {name}[{i}] = {v[i]:g}")
    return v


def _problem(utility: Any, capacity: Any, requirement: Any, levels: Any, allowed: Any) -> _Problem:
    u = _utility(utility)
    n_agents, n_tasks = u.shape
    cap = _vector(capacity, "capacity", n_tasks, True, "task").astype(np.int64)
    if levels is not None and requirement is None:
        raise ValueError("levels= only has an effect with requirement=")
    if levels is None:
        need = np.ones(n_agents)
    else:
        need = _vector(levels, "levels", n_agents, False, "agent")
    if requirement is None:
        target = np.zeros(n_tasks)
    else:
        target = _vector(requirement, "requirement", n_tasks, False, "task")
        if levels is None and (target != np.round(target)).any():
            raise ValueError(
                "requirement counts agents and must be integers; "
                "pass levels= for a summed-level requirement"
            )
    if allowed is None:
        ok = np.ones((n_agents, n_tasks), bool)
    else:
        ok = np.asarray(allowed)
        if ok.dtype != bool or ok.shape != u.shape:
            raise ValueError(
                f"allowed must be a bool array of the utility's shape {u.shape}, "
                f"got {ok.dtype} {ok.shape}"
            )

    # the most need `capacity` allowed agents can bring to each task
    ranked = -np.sort(-np.where(ok, need[:, None], 0.0), axis=0)
    reach = np.vstack([np.zeros((1, n_tasks)), np.cumsum(ranked, axis=0)])
    best_reach = reach[np.minimum(cap, n_agents), np.arange(n_tasks)]
    has_req = target > 0
    infeasible = has_req & ~_met(best_reach, target)

    single_ok = _met(need[:, None], target[None, :])  # one agent alone meets the requirement
    eligible = ok & (cap > 0)[None, :] & ~infeasible[None, :]
    eligible &= single_ok | (cap > 1)[None, :]
    gated = has_req & (cap > 1) & ~(single_ok | ~eligible).all(axis=0)
    return _Problem(
        u, cap, need, target, eligible, gated, infeasible, best_reach, levels is not None
    )


def _infeasible_message(p: _Problem) -> str:
    parts = []
    for t in np.flatnonzero(p.infeasible):
        cap, want, got = int(p.capacity[t]), p.target[t], p.best_reach[t]
        if not p.by_level:
            parts.append(
                f"task {t} needs {int(want)} agent{'' if want == 1 else 's'} "
                f"but at most {int(got)} can serve it (capacity {cap})"
            )
        else:
            parts.append(
                f"task {t} needs summed level {want:g} but its best {cap} allowed agents "
                f"reach {got:g}"
            )
    return "infeasible requirement: " + "; ".join(parts)


# --------------------------------------------------------------------------- shared helpers


def _met(level: Any, target: Any) -> np.ndarray:
    target = np.asarray(target, np.float64)
    return np.asarray(level) >= target - 1e-9 * np.maximum(1.0, target)


def _agent_task(assignment: np.ndarray) -> np.ndarray:
    at = np.full(assignment.shape[0], -1, np.int64)
    rows, cols = np.nonzero(assignment)
    at[rows] = cols
    return at


def _matrix(at: np.ndarray, n_tasks: int) -> np.ndarray:
    x = np.zeros((at.size, n_tasks), np.int8)
    busy = np.flatnonzero(at >= 0)
    x[busy, at[busy]] = 1
    return x


def _evaluate(p: _Problem, at: np.ndarray) -> tuple[float, np.ndarray]:
    """(value, active tasks) of an agent->task vector; the one value function."""
    n_tasks = p.utility.shape[1]
    busy = np.flatnonzero(at >= 0)
    tasks = at[busy]
    count = np.bincount(tasks, minlength=n_tasks)
    level = np.bincount(tasks, weights=p.need[busy], minlength=n_tasks)
    active = (count > 0) & _met(level, p.target)
    gains = p.utility[busy, tasks]
    return float(gains[active[tasks]].sum()), active


def _prune(p: _Problem, at: np.ndarray) -> np.ndarray:
    """Drop agents that add no value (see the module docstring); never lowers the value."""
    at = at.copy()
    busy = np.flatnonzero(at >= 0)
    plain = ~p.gated[at[busy]]  # on tasks without (a binding) requirement
    at[busy[plain & (p.utility[busy, at[busy]] <= 0)]] = -1
    for t in np.unique(at[busy[~plain]]):
        members = np.flatnonzero(at == t)
        gains = p.utility[members, t]
        level = p.need[members].sum()
        if not _met(level, p.target[t]):
            at[members] = -1
            continue
        keep = np.ones(members.size, bool)
        for i in np.lexsort((p.need[members], gains)):  # lowest utility, then need, first
            if gains[i] > 0:
                break
            if _met(level - p.need[members[i]], p.target[t]):
                keep[i] = False
                level -= p.need[members[i]]
        at[members[~keep]] = -1
        if gains[keep].sum() <= 0:
            at[members] = -1
    return at


# --------------------------------------------------------------------------- greedy


def _complete(p: _Problem, t: int, free: np.ndarray, level: float, room: int) -> np.ndarray | None:
    """Free agents that bring task ``t`` from ``level`` to its requirement (None: impossible)."""
    cand = np.flatnonzero(free & p.eligible[:, t])
    need, gain = p.need[cand], p.utility[cand, t]
    short = p.target[t] - level
    tol = 1e-9 * max(1.0, p.target[t])
    # fewest agents: the largest needs first (ties: higher utility, lower index)
    by_need = np.lexsort((cand, -gain, -need))
    k = int(np.searchsorted(np.cumsum(need[by_need]), short - tol)) + 1
    if k > min(room, cand.size):
        return None
    if (need == need[0]).all():  # equal needs (a count): the k best utilities
        return cand[np.lexsort((cand, -gain))[:k]]
    # by utility, while the requirement stays reachable with the room left
    chosen: list[int] = []
    left = np.ones(cand.size, bool)
    while short > tol:
        order = by_need[left[by_need]]  # the agents left, largest need first
        tops = np.concatenate([[0.0], np.cumsum(need[order])])
        slots = room - len(chosen) - 1  # after taking the next one
        top_in = np.arange(order.size) < slots  # it is among the `slots` largest
        rest = np.where(  # the most the other agents can still bring
            top_in,
            tops[min(slots + 1, order.size)] - need[order],
            tops[min(slots, order.size)],
        )
        fits = order[short - need[order] <= rest + tol]
        pick = int(fits[np.lexsort((fits, -need[fits], -gain[fits]))[0]])
        chosen.append(pick)
        left[pick] = False
        short -= need[pick]
    fewest, by_gain = by_need[:k], np.array(chosen, np.int64)
    return cand[by_gain if gain[by_gain].sum() > gain[fewest].sum() else fewest]


def _greedy(p: _Problem, start: np.ndarray | None = None) -> np.ndarray:
    """Best-utility-per-agent moves (see the module docstring), from an optional start.

    Agents of ``start`` on a task whose requirement the moves cannot complete are
    released at the end, and the moves go on with them (that task stays closed).
    """
    at = np.full(p.utility.shape[0], -1, np.int64) if start is None else start.copy()
    closed = np.zeros(p.utility.shape[1], bool)
    while True:
        opened = _greedy_moves(p, at, closed)
        busy = np.flatnonzero(at >= 0)
        stale = busy[~opened[at[busy]]]
        if not stale.size:
            return at
        closed[at[stale]] = True
        at[stale] = -1


def _greedy_moves(p: _Problem, at: np.ndarray, closed: np.ndarray) -> np.ndarray:
    """Make greedy moves on ``at`` in place; return which tasks are open (active).

    Group moves are kept in a heap and recomputed lazily: when one of their agents
    has been taken and they reach the top.
    """
    u, cap = p.utility, p.capacity
    n_tasks = u.shape[1]
    busy = np.flatnonzero(at >= 0)
    count = np.bincount(at[busy], minlength=n_tasks)
    level = np.bincount(at[busy], weights=p.need[busy], minlength=n_tasks)
    total = np.bincount(at[busy], weights=u[busy, at[busy]], minlength=n_tasks)
    opened = ~p.gated | _met(level, p.target)
    positive = p.eligible & (u > 0)
    free = at < 0
    tasks = np.arange(n_tasks)
    groups: dict[int, np.ndarray] = {}
    heap: list[tuple[float, int]] = []  # (-score, task) of the group moves

    def push(t: int) -> None:
        group = _complete(p, t, free, level[t], int(cap[t] - count[t]))
        if group is None:
            return
        gain = total[t] + u[group, t].sum()
        if gain > 0:
            groups[t] = group
            heapq.heappush(heap, (-gain / (count[t] + group.size), t))

    for t in np.flatnonzero(~opened & ~closed & (count < cap)):
        push(int(t))
    while n_tasks and free.any():
        # the best single-agent move onto an open task with room
        room = opened & ~closed & (count < cap)
        masked = np.where(positive & free[:, None] & room[None, :], u, -np.inf)
        best_agent = np.argmax(masked, axis=0)  # lowest agent index on ties
        single = masked[best_agent, tasks]
        best_t = int(np.argmax(single))
        best_score, best_group = single[best_t], best_agent[best_t : best_t + 1]
        # the best group move that completes a requirement
        while heap:
            t = heap[0][1]
            if free[groups[t]].all():
                score = -heap[0][0]
                if score > best_score or (score == best_score and t < best_t):
                    best_t, best_score, best_group = t, score, groups[t]
                break
            heapq.heappop(heap)
            push(t)
        if not best_score > 0:
            break
        if not opened[best_t]:
            heapq.heappop(heap)
            opened[best_t] = True
        at[best_group] = best_t
        free[best_group] = False
        count[best_t] += best_group.size
        level[best_t] += p.need[best_group].sum()
        total[best_t] += u[best_group, best_t].sum()
    return opened


def _improve(p: _Problem, at: np.ndarray) -> np.ndarray:
    """Local search: apply the best improving move or swap until none is left.

    A move sends one agent to another task with room or to idle; a swap exchanges
    the tasks of two agents (one may be idle).  The value change of each is exact
    (tasks that become active or inactive included), so the value only grows.
    """
    u, need = p.utility, p.need
    n_agents, n_tasks = u.shape
    idle = n_tasks  # an extra column: "no task", never active, no capacity limit
    u_x = np.hstack([u, np.zeros((n_agents, 1))])
    ok_x = np.hstack([p.eligible, np.ones((n_agents, 1), bool)])
    target = np.append(p.target, 0.0)
    cap = np.append(p.capacity, n_agents + 1)
    at = np.where(at >= 0, at, idle)
    rows = np.arange(n_agents)
    tol = 1e-12 * max(1.0, float(np.abs(u).max(initial=0.0)))

    def contrib(task: np.ndarray, count: Any, level: Any, total: Any) -> np.ndarray:
        active = (count > 0) & _met(level, target[task]) & (task != idle)
        return np.where(active, total, 0.0)

    for _ in range(4 * n_agents + n_tasks):  # a bound; it stops long before
        count = np.bincount(at, minlength=idle + 1)
        level = np.bincount(at, weights=need, minlength=idle + 1)
        total = np.bincount(at, weights=u_x[rows, at], minlength=idle + 1)
        tasks = np.arange(idle + 1)
        now = contrib(tasks, count, level, total)
        s, gain_s = at, u_x[rows, at]
        # move agent a from s to t
        leave = contrib(s, count[s] - 1, level[s] - need, total[s] - gain_s) - now[s]
        join = contrib(tasks[None, :], count + 1, level + need[:, None], total + u_x) - now
        move = leave[:, None] + join
        move[~ok_x | (count >= cap)[None, :]] = -np.inf
        move[rows, s] = -np.inf
        # swap agents a (on s) and b (on t)
        t = s[None, :]
        gain_sb = u_x[:, s].T  # [a, b] = utility of b on a's task
        to_s = contrib(
            s[:, None],
            count[s][:, None],
            (level[s] - need)[:, None] + need[None, :],
            (total[s] - gain_s)[:, None] + gain_sb,
        )
        to_t = contrib(
            t,
            count[t],
            (level[s] - need)[None, :] + need[:, None],
            (total[s] - gain_s)[None, :] + u_x[:, s],
        )
        swap = to_s - now[s][:, None] + to_t - now[t]
        swap[~ok_x[:, s].T | ~ok_x[:, s] | (s[:, None] == t)] = -np.inf
        i_move, i_swap = int(np.argmax(move)), int(np.argmax(swap))
        if max(move.flat[i_move], swap.flat[i_swap]) <= tol:
            break
        if move.flat[i_move] >= swap.flat[i_swap]:
            a, dest = divmod(i_move, idle + 1)
            at[a] = dest
        else:
            a, b = divmod(i_swap, n_agents)
            at[a], at[b] = at[b], at[a]
    return np.where(at == idle, -1, at)


# --------------------------------------------------------------------------- hungarian


def _hungarian(p: _Problem) -> np.ndarray:
    wide = np.flatnonzero(p.capacity > 1)
    if wide.size:
        raise ValueError(
            f"method='hungarian' solves the one-agent-per-task case (every capacity <= 1), "
            f"but task {int(wide[0])} has capacity {int(p.capacity[wide[0]])}; "
            "use method='milp' (exact), 'lp' or 'greedy'"
        )
    at = np.full(p.utility.shape[0], -1, np.int64)
    weight = np.where(p.eligible & (p.utility > 0), p.utility, 0.0)
    if weight.size == 0:
        return at
    rows, cols = optimize.linear_sum_assignment(weight, maximize=True)
    keep = weight[rows, cols] > 0
    at[rows[keep]] = cols[keep]
    return at


# --------------------------------------------------------------------------- LP / MILP


@dataclass(frozen=True)
class _Model:
    c: np.ndarray  # minimise c @ z, z = [x over pairs, y over gated tasks]
    a_ub: sparse.csr_array
    b_ub: np.ndarray
    agent: np.ndarray  # (pairs,) agent of each x
    task: np.ndarray  # (pairs,) task of each x


def _model(p: _Problem) -> _Model:
    """The constraints of the module docstring's model, as ``a_ub @ z <= b_ub``."""
    u = p.utility
    n_tasks = u.shape[1]
    # a non-positive pair only ever helps to meet a requirement
    agent, task = np.nonzero(p.eligible & (p.gated[None, :] | (u > 0)))
    n = agent.size
    ytasks = np.flatnonzero(p.gated & (np.bincount(task, minlength=n_tasks) > 0))
    ycol = np.full(n_tasks, -1, np.int64)
    ycol[ytasks] = n + np.arange(ytasks.size)
    pair = np.arange(n)
    gated = pair[p.gated[task]]
    entries: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # (row, column, value)
    rhs: list[np.ndarray] = []
    # one task per agent: sum_t x <= 1
    agents, a_row = np.unique(agent, return_inverse=True)
    entries.append((a_row, pair, np.ones(n)))
    rhs.append(np.ones(agents.size))
    # capacity: sum_a x <= cap, or sum_a x - cap y <= 0 for gated tasks
    base = agents.size
    tasks, t_row = np.unique(task, return_inverse=True)
    entries.append((base + t_row, pair, np.ones(n)))
    g = np.flatnonzero(p.gated[tasks])
    entries.append((base + g, ycol[tasks[g]], -p.capacity[tasks[g]].astype(np.float64)))
    rhs.append(np.where(p.gated[tasks], 0.0, p.capacity[tasks]))
    # requirement: L y - sum_a need x <= 0
    base += tasks.size
    y_row = np.full(n_tasks, -1, np.int64)
    y_row[ytasks] = base + np.arange(ytasks.size)
    entries.append((y_row[task[gated]], gated, -p.need[agent[gated]]))
    entries.append((y_row[ytasks], ycol[ytasks], p.target[ytasks]))
    rhs.append(np.zeros(ytasks.size))
    # linking: x - y <= 0
    base += ytasks.size
    k = base + np.arange(gated.size)
    entries.append((k, gated, np.ones(gated.size)))
    entries.append((k, ycol[task[gated]], -np.ones(gated.size)))
    rhs.append(np.zeros(gated.size))

    r, c, v = (np.concatenate(part) for part in zip(*entries, strict=True))
    a_ub = sparse.csr_array((v, (r, c)), shape=(base + gated.size, n + ytasks.size))
    cost = np.concatenate([-u[agent, task], np.zeros(ytasks.size)])
    return _Model(cost, a_ub, np.concatenate(rhs), agent, task)


def _decode(m: _Model, z: np.ndarray, n_agents: int, threshold: float) -> np.ndarray:
    at = np.full(n_agents, -1, np.int64)
    on = z[: m.agent.size] > threshold
    at[m.agent[on]] = m.task[on]
    return at


def _options(time_limit: float | None) -> dict[str, Any]:
    return {} if time_limit is None else {"time_limit": float(time_limit)}


def _lp(p: _Problem, time_limit: float | None) -> tuple[np.ndarray, bool, float | None, bool]:
    """(agent -> task, proven optimal, LP bound, LP solution integral)."""
    m = _model(p)
    n_agents = p.utility.shape[0]
    if m.c.size == 0:
        return np.full(n_agents, -1, np.int64), True, 0.0, True
    res = optimize.linprog(
        m.c,
        A_ub=m.a_ub,
        b_ub=m.b_ub,
        bounds=(0, 1),
        method="highs-ds",
        options=_options(time_limit),
    )
    if res.status != 0:  # time limit: no bound, fall back to the greedy
        return _greedy(p), False, None, False
    z = res.x
    bound = float(-res.fun)
    rounded = _prune(p, _decode(m, z, n_agents, 1 - _INT_TOL))
    if (np.minimum(z, 1 - z) <= _INT_TOL).all():
        return rounded, True, bound, True
    # LP-guided: the same greedy on the LP values, over the LP's support
    x = np.zeros(p.utility.shape)
    x[m.agent, m.task] = z[: m.agent.size]
    guide = replace(p, utility=x + 1e-3 * p.utility, eligible=p.eligible & (x > _INT_TOL))
    starts = (_greedy(p, rounded), _greedy(p, _prune(p, _greedy(guide, rounded))), _greedy(p))
    candidates = [_prune(p, _improve(p, _prune(p, c))) for c in starts]
    values = [_evaluate(p, c)[0] for c in candidates]
    best = int(np.argmax(values))  # the first on ties
    optimal = values[best] >= bound - 1e-9 * max(1.0, abs(bound))
    return candidates[best], optimal, bound, False


def _milp(p: _Problem, time_limit: float | None) -> tuple[np.ndarray, bool]:
    """(agent -> task, proven optimal)."""
    m = _model(p)
    n_agents = p.utility.shape[0]
    if m.c.size == 0:
        return np.full(n_agents, -1, np.int64), True
    res = optimize.milp(
        m.c,
        integrality=np.ones(m.c.size),
        bounds=optimize.Bounds(0, 1),
        constraints=optimize.LinearConstraint(m.a_ub, -np.inf, m.b_ub),
        options={"mip_rel_gap": _MIP_GAP, **_options(time_limit)},
    )
    found = None if res.x is None else _prune(p, _decode(m, res.x, n_agents, 0.5))
    if res.status == 0 and found is not None:
        return found, True
    # stopped by the time limit: the better of its incumbent (if any) and the greedy
    greedy = _greedy(p)
    if found is None or _evaluate(p, greedy)[0] > _evaluate(p, found)[0]:
        return greedy, False
    return found, False

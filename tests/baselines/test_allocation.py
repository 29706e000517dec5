"""Task allocation: feasibility of every solver, exactness of milp/hungarian, bounds, errors."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mjmarl.baselines.allocation import METHODS, Allocation, allocation_value, solve

# --------------------------------------------------------------------------- helpers


def random_instance(rng: np.random.Generator, n_agents: int, n_tasks: int, family: str) -> dict:
    """Keyword arguments of ``solve`` (utility included) for one random instance."""
    kw: dict = {"utility": np.round(rng.normal(0.4, 0.8, (n_agents, n_tasks)), 2)}
    if family == "one-to-one":
        return kw
    kw["capacity"] = rng.integers(0, 4, n_tasks)
    if family == "count":
        kw["requirement"] = rng.integers(0, 4, n_tasks)
    elif family == "level":
        kw["levels"] = rng.integers(0, 4, n_agents).astype(float)
        kw["requirement"] = rng.integers(0, 7, n_tasks)
    if rng.random() < 0.3:
        kw["allowed"] = rng.random((n_agents, n_tasks)) < 0.8
    return kw


def parts(kw: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(utility, capacity, requirement, need per agent, allowed) with defaults filled in."""
    u = np.asarray(kw["utility"], float)
    n_agents, n_tasks = u.shape
    cap = np.broadcast_to(np.asarray(kw.get("capacity", 1)), (n_tasks,))
    req = kw.get("requirement")
    req = np.zeros(n_tasks) if req is None else np.broadcast_to(np.asarray(req, float), (n_tasks,))
    levels = kw.get("levels")
    need = np.ones(n_agents) if levels is None else np.asarray(levels, float)
    allowed = kw.get("allowed")
    allowed = np.ones(u.shape, bool) if allowed is None else allowed
    return u, cap, req, need, allowed


def brute_force(kw: dict) -> float:
    """The optimum by enumerating every agent -> task-or-idle vector."""
    u, cap, req, need, allowed = parts(kw)
    n_agents, n_tasks = u.shape
    combos = np.array(list(itertools.product(range(-1, n_tasks), repeat=n_agents)))
    onehot = combos[:, :, None] == np.arange(n_tasks)[None, None, :]  # (N, A, T)
    count = onehot.sum(axis=1)
    level = (onehot * need[None, :, None]).sum(axis=1)
    ok = (count <= cap).all(axis=1) & ~(onehot & ~allowed[None]).any(axis=(1, 2))
    active = (count > 0) & (level >= req - 1e-9)
    value = (onehot * u[None] * active[:, None, :]).sum(axis=(1, 2))
    return float(value[ok].max())


def check_feasible(alloc: Allocation, kw: dict) -> None:
    """The solver's output obeys the model, and its reported fields agree with it."""
    u, cap, req, need, allowed = parts(kw)
    x = alloc.assignment
    assert x.shape == u.shape and x.dtype == np.int8
    assert set(np.unique(x)) <= {0, 1}
    assert (x.sum(axis=1) <= 1).all(), "an agent has two tasks"
    assert (x.sum(axis=0) <= cap).all(), "capacity exceeded"
    assert not (x.astype(bool) & ~allowed).any(), "forbidden pair assigned"
    count = x.sum(axis=0)
    level = need @ x
    served = count > 0
    assert (level[served] >= req[served] - 1e-9).all(), "an assigned task misses its requirement"
    # no worthless agents: a pair with utility <= 0 only where a requirement may need it
    no_req = (req == 0) | ((req <= 1) & (kw.get("levels") is None))
    assert not ((x == 1) & (u <= 0) & no_req[None, :]).any()
    assert alloc.value == pytest.approx(float((u * x).sum()), abs=1e-9)
    assert alloc.value == pytest.approx(allocation_value(**kw, assignment=x), abs=1e-12)
    assert alloc.uncovered == tuple(np.flatnonzero(~served))
    assert set(alloc.infeasible) <= set(alloc.uncovered)
    expect = [int(np.flatnonzero(row)[0]) if row.any() else -1 for row in x]
    np.testing.assert_array_equal(alloc.agent_task, np.array(expect, np.int64))
    assert alloc.solve_time_s >= 0


def solve_all(kw: dict) -> dict[str, Allocation]:
    out = {}
    for method in METHODS:
        if method == "hungarian" and (np.asarray(kw.get("capacity", 1)) > 1).any():
            continue
        out[method] = solve(**kw, method=method)
    return out


# --------------------------------------------------------------------------- exactness and bounds


@pytest.mark.parametrize("family", ["one-to-one", "capacity", "count", "level"])
def test_milp_matches_brute_force(family):
    rng = np.random.default_rng(101)
    for _ in range(40):
        kw = random_instance(rng, int(rng.integers(1, 5)), int(rng.integers(1, 4)), family)
        best = brute_force(kw)
        results = solve_all(kw)
        assert results["milp"].value == pytest.approx(best, abs=1e-9), kw
        assert results["milp"].optimal
        assert results["greedy"].value <= best + 1e-9
        assert results["greedy"].value <= results["lp"].value + 1e-9
        assert results["lp"].value <= best + 1e-9
        assert results["lp"].lp_bound >= best - 1e-9
        if "hungarian" in results:
            assert results["hungarian"].value == pytest.approx(best, abs=1e-9)
        for alloc in results.values():
            check_feasible(alloc, kw)


@pytest.mark.parametrize("shape", [(3, 5), (5, 3), (8, 8), (12, 4), (4, 12), (1, 1)])
def test_hungarian_equals_milp_one_to_one(shape):
    rng = np.random.default_rng(shape[0] * 100 + shape[1])
    for i in range(15):
        kw = {"utility": rng.normal(0.2, 1.0, shape)}
        if i % 3 == 1:
            kw["allowed"] = rng.random(shape) < 0.7
        if i % 3 == 2:  # a level threshold on capacity-1 tasks: which agents may do them
            kw["levels"] = rng.integers(1, 4, shape[0]).astype(float)
            kw["requirement"] = rng.integers(0, 4, shape[1])
        h, m = solve(**kw, method="hungarian"), solve(**kw, method="milp")
        assert h.value == pytest.approx(m.value, abs=1e-9)
        assert h.optimal and m.optimal
        check_feasible(h, kw)


def test_lp_on_one_to_one_and_transport_is_integral():
    rng = np.random.default_rng(7)
    for i in range(10):
        kw = {"utility": rng.uniform(0, 1, (9, 7)), "capacity": rng.integers(1, 3, 7) if i else 1}
        lp, milp = solve(**kw, method="lp"), solve(**kw, method="milp")
        assert lp.lp_integral and lp.optimal
        assert lp.value == pytest.approx(milp.value, abs=1e-9)
        assert lp.lp_bound == pytest.approx(milp.value, abs=1e-7)


@pytest.mark.parametrize("family", ["capacity", "count", "level"])
def test_solvers_feasible_on_larger_instances(family):
    rng = np.random.default_rng(202)
    for _ in range(12):
        n_agents, n_tasks = int(rng.integers(5, 25)), int(rng.integers(3, 20))
        kw = random_instance(rng, n_agents, n_tasks, family)
        results = solve_all(kw)
        opt = results["milp"].value
        for alloc in results.values():
            check_feasible(alloc, kw)
            assert alloc.value <= opt + 1e-9
        assert results["lp"].lp_bound >= opt - 1e-9
        assert results["greedy"].value <= results["lp"].value + 1e-9
        assert not results["greedy"].optimal and results["greedy"].lp_bound is None


def test_greedy_is_exact_enough_on_easy_one_to_one():
    # distinct best tasks per agent: the best-pair-first greedy finds the optimum
    u = np.array([[5.0, 1, 0], [1, 4, 0], [0, 1, 3]])
    g = solve(u)
    np.testing.assert_array_equal(g.agent_task, [0, 1, 2])
    assert g.value == 12.0 and g.method == "greedy"


# --------------------------------------------------------------------------- model semantics


def test_requirement_counts_only_when_met():
    # two agents: together on task 0 (needs 2) earn 1.2; agent 0 alone on task 1 earns 1.0
    u = np.array([[0.6, 1.0], [0.6, 0.0]])
    for method in ("milp", "lp"):
        a = solve(u, method, capacity=2, requirement=[2, 0])
        np.testing.assert_array_equal(a.agent_task, [0, 0])
        assert a.value == pytest.approx(1.2)
        assert a.uncovered == (1,)
    # the greedy takes the best utility per agent first (1.0 > 0.6): a known miss
    g = solve(u, "greedy", capacity=2, requirement=[2, 0])
    np.testing.assert_array_equal(g.agent_task, [1, -1])
    assert g.value == 1.0 and g.uncovered == (0,)
    # an assignment that misses the requirement earns nothing from that task
    wasted = np.array([[1, 0], [0, 0]])
    assert allocation_value(u, wasted, requirement=[2, 0]) == 0.0
    assert allocation_value(u, [[0, 1], [1, 0]], requirement=[2, 0]) == 1.0


def test_negative_utility_agent_joins_only_when_needed():
    u = np.array([[5.0], [-1.0], [-3.0]])
    for method in ("milp", "lp", "greedy"):
        a = solve(u, method, capacity=3, requirement=2)
        np.testing.assert_array_equal(a.agent_task, [0, 0, -1])
        assert a.value == 4.0
        b = solve(u - [[4.5], [0], [0]], method, capacity=3, requirement=2)  # 0.5 - 1 < 0
        np.testing.assert_array_equal(b.agent_task, [-1, -1, -1])
        assert b.value == 0.0 and b.uncovered == (0,) and b.infeasible == ()


def test_nonpositive_pairs_never_assigned_without_requirement():
    u = np.array([[-1.0, 0.0, 2.0], [0.0, -0.5, -2.0]])
    for method in METHODS:
        a = solve(u, method)
        np.testing.assert_array_equal(a.agent_task, [2, -1])
        assert a.value == 2.0 and a.uncovered == (0, 1)


def test_level_requirement_and_levels_pick_strong_agents():
    u = np.ones((4, 1))
    levels = [1.0, 1.0, 1.0, 3.0]
    for method in ("milp", "lp", "greedy"):
        a = solve(u, method, capacity=2, requirement=4, levels=levels)
        assert a.agent_task[3] == 0 and a.assignment.sum() == 2 and a.value == 2.0
    # capacity 1: the requirement just says which single agents qualify
    h = solve(np.array([[9.0], [1.0]]), "hungarian", requirement=2, levels=[1.0, 2.0])
    np.testing.assert_array_equal(h.agent_task, [-1, 0])


def test_allowed_mask_forbids_pairs():
    u = np.array([[9.0, 1.0], [8.0, 1.0]])
    allowed = np.array([[False, True], [True, True]])
    for method in METHODS:
        a = solve(u, method, allowed=allowed)
        np.testing.assert_array_equal(a.agent_task, [1, 0])
        assert a.value == 9.0


def test_capacity_zero_closes_a_task():
    a = solve(np.ones((2, 2)), "milp", capacity=[0, 2])
    np.testing.assert_array_equal(a.agent_task, [1, 1])
    assert a.uncovered == (0,) and a.infeasible == ()


# --------------------------------------------------------------------------- infeasible tasks


def test_infeasible_tasks_reported_and_left_unassigned():
    u = np.ones((3, 4))
    kw = {"capacity": [2, 5, 3, 1], "requirement": [2, 4, 3, 2]}
    # task 1 needs 4 agents of 3, task 3 needs 2 but takes 1
    for method in ("greedy", "lp", "milp"):
        a = solve(u, method, **kw)
        assert a.infeasible == (1, 3)
        assert {1, 3} <= set(a.uncovered)
        assert a.assignment[:, [1, 3]].sum() == 0
        check_feasible(a, {"utility": u, **kw})
    with pytest.raises(ValueError, match=r"task 1 needs 4 agents.*task 3 needs 2 agents"):
        solve(u, "milp", strict=True, **kw)
    # tasks 0 and 1 are each feasible but not both at once: uncovered, not infeasible
    a = solve(np.ones((3, 2)), "milp", capacity=3, requirement=[2, 3], strict=True)
    assert a.infeasible == () and a.uncovered == (0,) and a.value == 3.0


def test_infeasible_level_and_allowed():
    u = np.ones((3, 2))
    levels = [1.0, 2.0, 4.0]
    allowed = np.array([[True, True], [True, True], [False, True]])
    a = solve(u, "milp", capacity=2, requirement=[5, 5], levels=levels, allowed=allowed)
    assert a.infeasible == (0,)  # without agent 2, the best pair reaches 3 < 5
    np.testing.assert_array_equal(a.assignment[:, 0], 0)
    assert a.value == 2.0
    with pytest.raises(ValueError, match=r"task 0 needs summed level 5 .* reach 3"):
        solve(
            u, "greedy", capacity=2, requirement=[5, 5], levels=levels, allowed=allowed, strict=True
        )
    assert solve(u, "greedy", capacity=2, requirement=[5, 5], levels=levels, strict=True).value


# --------------------------------------------------------------------------- result object


def test_allocation_is_frozen_readonly_and_deterministic():
    rng = np.random.default_rng(3)
    kw = random_instance(rng, 10, 6, "level")
    for method in ("greedy", "lp", "milp"):
        a, b = solve(**kw, method=method), solve(**kw, method=method)
        np.testing.assert_array_equal(a.assignment, b.assignment)
        assert a.value == b.value and a.method == method
        with pytest.raises(dataclasses.FrozenInstanceError):
            a.value = 0.0
        with pytest.raises(ValueError):
            a.assignment[0, 0] = 1
        assert a.agent_task.shape == (10,) and a.agent_task.dtype == np.int64
    lp = solve(**kw, method="lp")
    assert isinstance(lp.lp_bound, float) and isinstance(lp.lp_integral, bool)
    assert solve(**kw, method="milp").lp_bound is None


def test_accepts_lists_and_int_utilities():
    a = solve([[1, 2], [3, 1]], "hungarian")
    np.testing.assert_array_equal(a.agent_task, [1, 0])
    assert a.value == 5.0 and isinstance(a.value, float)


def test_time_limit_still_feasible():
    rng = np.random.default_rng(11)
    kw = random_instance(rng, 40, 30, "level")
    kw.pop("allowed", None)
    for method in ("lp", "milp"):
        a = solve(**kw, method=method, time_limit=1e-4)
        check_feasible(a, kw)


# --------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"utility": [[1.0, np.nan]]}, r"finite.*utility\[0, 1\] = nan.*allowed="),
        ({"utility": [[1.0], [-np.inf]]}, r"utility\[1, 0\] = -inf"),
        ({"utility": [1.0, 2.0]}, r"2-D \(agents, tasks\)"),
        ({"utility": [["a"]]}, "real numeric"),
        ({"utility": [[1j]]}, "real numeric"),
        ({"capacity": -1}, r"capacity must be finite and >= 0, got capacity\[0\] = -1"),
        ({"capacity": [1, 2]}, r"\(3,\) array, one per task; got shape \(2,\)"),
        ({"capacity": 1.5}, "capacity must be integers"),
        ({"capacity": True}, "capacity must be numeric"),
        ({"requirement": [1.5, 0, 0]}, "requirement counts agents.*integers.*levels="),
        ({"requirement": [0, -1, 0]}, r"requirement\[1\] = -1"),
        ({"levels": [1, 2]}, "only has an effect with requirement="),
        ({"requirement": 2, "levels": [1, 2, 3]}, r"\(2,\) array, one per agent"),
        ({"requirement": 2, "levels": [1, -2]}, r"levels\[1\] = -2"),
        ({"allowed": np.ones((2, 3), int)}, "bool array"),
        ({"allowed": np.ones((3, 2), bool)}, "bool array of the utility's shape"),
        ({"method": "hungarain"}, "did you mean 'hungarian'"),
        ({"method": "MILP"}, "did you mean 'milp'"),
        ({"method": "simplex"}, r"unknown method 'simplex' \(choose from greedy"),
        ({"method": "hungarian", "capacity": [1, 1, 2]}, "task 2 has capacity 2.*'milp'"),
        ({"time_limit": 0}, "time_limit"),
        ({"strict": "yes"}, "strict"),
    ],
)
def test_bad_input_raises(kwargs, match):
    kw = {"utility": np.ones((2, 3)), **kwargs}
    with pytest.raises(ValueError, match=match):
        solve(**kw)


def test_allocation_value_checks_assignment():
    u = np.ones((2, 2))
    with pytest.raises(ValueError, match="agent 0 is assigned to more than one task"):
        allocation_value(u, [[1, 1], [0, 0]])
    with pytest.raises(ValueError, match="task 0 has 2 agents, above its capacity 1"):
        allocation_value(u, [[1, 0], [1, 0]], capacity=1)
    with pytest.raises(ValueError, match="not allowed"):
        allocation_value(u, [[1, 0], [0, 0]], allowed=np.array([[False, True], [True, True]]))
    with pytest.raises(ValueError, match="shape"):
        allocation_value(u, [[1, 0]])
    with pytest.raises(ValueError, match="0/1"):
        allocation_value(u, [[2, 0], [0, 0]])
    assert allocation_value(u, [[1, 0], [1, 0]]) == 2.0  # capacity unchecked unless given


# --------------------------------------------------------------------------- property test


@st.composite
def instances(draw) -> dict:
    n_agents = draw(st.integers(0, 6))
    n_tasks = draw(st.integers(0, 5))
    values = st.integers(-20, 20).map(lambda v: v / 10)
    u = np.array(draw(st.lists(values, min_size=n_agents * n_tasks, max_size=n_agents * n_tasks)))
    kw: dict = {"utility": u.reshape(n_agents, n_tasks)}
    caps = draw(st.lists(st.integers(0, 3), min_size=n_tasks, max_size=n_tasks))
    kw["capacity"] = np.array(caps, np.int64)
    kind = draw(st.sampled_from(["none", "count", "level"]))
    if kind != "none":
        top = 3 if kind == "count" else 6
        req = draw(st.lists(st.integers(0, top), min_size=n_tasks, max_size=n_tasks))
        kw["requirement"] = np.array(req)
    if kind == "level":
        lv = draw(st.lists(st.integers(0, 3), min_size=n_agents, max_size=n_agents))
        kw["levels"] = np.array(lv, float)
    if draw(st.booleans()):
        mask = draw(
            st.lists(st.booleans(), min_size=n_agents * n_tasks, max_size=n_agents * n_tasks)
        )
        kw["allowed"] = np.array(mask, bool).reshape(n_agents, n_tasks)
    return kw


@settings(
    max_examples=150,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(instances())
def test_property_every_solver_feasible(kw):
    results = solve_all(kw)
    opt = results["milp"].value
    for alloc in results.values():
        check_feasible(alloc, kw)
        assert alloc.value <= opt + 1e-9
    assert results["lp"].lp_bound >= opt - 1e-9
    if "hungarian" in results:
        assert results["hungarian"].value == pytest.approx(opt, abs=1e-9)
    if kw["utility"].shape[0] <= 4 and kw["utility"].shape[1] <= 3:
        assert opt == pytest.approx(brute_force(kw), abs=1e-9)

"""``mjmarl eval`` and :func:`mjmarl.evaluate.evaluate`: keys, policies, allocators, errors."""

import json

import numpy as np
import pytest

from mjmarl.baselines.allocation import METHODS
from mjmarl.evaluate import SUMMARY_KEYS, evaluate
from mjmarl.policies import make_policy
from mjmarl.tools import cli

from ..conftest import cached_batch

PRESET = "picking-2ag-easy"


def _eval_json(capsys, *argv):
    assert cli.main(["eval", PRESET, "--json", *argv]) == 0
    out = capsys.readouterr().out
    return json.loads(out)


def test_cli_json_keys_and_scripted_beats_random(capsys):
    scripted = _eval_json(capsys, "--policy", "scripted", "--allocator", "lp", "--episodes", "4")
    random = _eval_json(capsys, "--policy", "random", "--episodes", "4")
    for row in (scripted, random):
        assert set(SUMMARY_KEYS) <= set(row)
        assert row["preset"] == PRESET and row["episodes"] == 4
    assert scripted["policy"] == "scripted" and scripted["allocator"] == "lp"
    assert random["allocator"] is None and random["solve_time_s"] == 0.0
    assert scripted["solve_time_s"] > 0
    # a full clear is a team return of 1.0; the scripted team gets (nearly) all of it
    assert scripted["mean_return"] >= 0.9
    assert scripted["completion_rate"] >= 0.75
    assert scripted["mean_return"] > random["mean_return"] + 0.4
    steps = scripted["mean_steps_to_complete"]
    assert steps is not None and 0 < steps <= 100


def test_cli_table_output(capsys):
    assert cli.main(["eval", PRESET, "--episodes", "2", "--set", "max_steps=20"]) == 0
    out = capsys.readouterr().out
    assert PRESET in out and "mean_return" in out and "completion_rate" in out


@pytest.mark.parametrize("allocator", METHODS)
def test_every_allocator_runs_the_scripted_policy(allocator):
    env = cached_batch(PRESET, 2)
    policy = make_policy("scripted", env, seed=1, allocator=allocator)
    res = evaluate(env, policy, episodes=3, seed=1, name="scripted")
    assert res.episodes == 3 and res.num_envs == 2  # env 0 plays two episodes
    assert res.allocator == allocator and res.n_solves >= 3
    assert res.mean_return >= 0.9, res.returns
    assert np.array_equal(res.completed, np.isfinite(res.steps_to_complete))
    assert np.all(res.episode_steps[res.completed] == res.steps_to_complete[res.completed])


def test_results_are_reproducible_and_callable_policies_work():
    env = cached_batch(PRESET, 2)
    a = evaluate(env, "random", episodes=2, seed=5)
    b = evaluate(env, "random", episodes=2, seed=5)
    np.testing.assert_array_equal(a.returns, b.returns)
    zeros = evaluate(env, lambda state, obs: np.zeros(env.action_shape, np.float32), episodes=2)
    assert zeros.mean_return == 0.0 and zeros.completion_rate == 0.0
    assert zeros.mean_steps_to_complete is None
    assert np.all(zeros.episode_steps == env.task.max_steps)
    assert zeros.max_return == 1.0 and zeros.return_fraction == 0.0


def test_bad_allocator_and_policy_are_clear_errors(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["eval", PRESET, "--allocator", "simplex"])
    assert e.value.code == 2
    assert "invalid choice: 'simplex'" in capsys.readouterr().err
    assert cli.main(["eval", PRESET, "--policy", "no/such/checkpoint.pt"]) == 2
    assert "unknown policy 'no/such/checkpoint.pt'" in capsys.readouterr().err
    assert cli.main(["eval", PRESET, "--episodes", "0"]) == 2
    assert "episodes must be a positive int" in capsys.readouterr().err
    with pytest.raises(ValueError, match="unknown allocator 'simplex'"):
        make_policy("scripted", cached_batch(PRESET, 1), allocator="simplex")
    # evaluate() takes callables; names other than 'random' are resolved above it
    with pytest.raises(ValueError, match="mjmarl.policies.make_policy resolves"):
        evaluate(PRESET, "scripted", episodes=1)
    # hungarian is one agent per task: refused where targets need two drones
    argv = ["eval", "coverage-8ag-k2", "--policy", "scripted", "--allocator", "hungarian"]
    assert cli.main(argv) == 2
    assert "agents_per_target=2" in capsys.readouterr().err

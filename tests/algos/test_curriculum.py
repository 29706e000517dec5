"""Curricula (``--curriculum``): promotion rules, file errors, the shipped files, and a run
that changes stage, resumes in its stage and is evaluated on the target preset."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mjmarl.algos.common import eval_seed
from mjmarl.algos.mappo import Args
from mjmarl.algos.ppo import checkpoint as ckpt
from mjmarl.algos.ppo import curriculum as cu
from mjmarl.algos.ppo.curriculum import Curriculum, Progress, Stage, advance
from mjmarl.engine import make_batch
from mjmarl.evaluate import evaluate
from mjmarl.tools import runs

from ..helpers import assert_trees_equal

PRESET = "picking-2ag-easy"


def _cur(*stages):
    return Curriculum("mem.toml", tuple(stages))


def test_promotion_by_window_return_and_by_step_budget():
    cur = _cur(Stage("a", {}, promote_return=1.0, window=3), Stage("b", {}, max_steps=100))
    p = Progress()
    p = advance(cur, p, 10, 2.0)
    p = advance(cur, p, 20, None)  # no episode ended: the window does not move
    p = advance(cur, p, 30, 0.5)
    assert p.stage == 0 and p.returns == (2.0, 0.5)  # mean 1.25 but only 2 of 3 returns
    p = advance(cur, p, 40, 0.4)  # window (2.0, 0.5, 0.4): mean 0.97 < 1.0
    assert p.stage == 0
    p = advance(cur, p, 50, 1.2)  # (0.5, 0.4, 1.2): 0.7
    p = advance(cur, p, 60, 1.5)  # (0.4, 1.2, 1.5): 1.03 >= 1.0
    assert p == Progress(1, 60, (), (60,))
    p = advance(cur, p, 150, 9.0)  # the budget of b counts from its start (60)
    assert p.stage == 1 and p.returns == (9.0,)  # b has no return rule
    p = advance(cur, p, 160, 0.0)
    assert p == Progress(2, 160, (), (60, 160)) and cur.name(p.stage) == "target"
    assert advance(cur, p, 1000, 5.0) == p  # the target is the last stage
    assert Progress.from_dict(json.loads(json.dumps(p.as_dict()))) == p
    # with both rules, whichever comes first
    both = _cur(Stage("c", {}, promote_return=10.0, window=1, max_steps=20))
    assert advance(both, Progress(), 20, 0.0).stage == 1
    assert advance(both, Progress(), 10, 10.0).stage == 1
    assert advance(both, Progress(), 10, 9.0).stage == 0


def _write(tmp_path, text, name="c.toml"):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


def test_curriculum_file_errors_name_the_file_stage_and_key(tmp_path):
    ok = '[[stage]]\nname = "s"\nset = { max_steps = 5 }\nmax_steps = 100\n'
    cur = cu.load(_write(tmp_path, ok))
    assert cur.stages == (Stage("s", {"max_steps": 5}, None, 10, 100),)
    assert cur.overrides(0, {"n_items": 1}) == {"n_items": 1, "max_steps": 5}
    assert cur.overrides(1, {"n_items": 1}) == {"n_items": 1}  # the target: the run's --set
    cases = [
        ("stages = 1\n" + ok, r"unknown key 'stages'.*Did you mean 'stage'"),
        (
            '[[stage]]\nname = "s"\nmax_step = 100\n',
            r"stage 1: unknown key 'max_step'.*'max_steps'",
        ),
        ('[[stage]]\nname = "s"\nset = { max_steps = 5 }\n', "needs promote_return or max_steps"),
        ('description = "none"\n', r"no \[\[stage\]\] tables"),
        (ok + ok, "the name 's' is taken"),
        ('[[stage]]\nname = "target"\nmax_steps = 1\n', "reserved"),
        ("[[stage]]\nmax_steps = 0\n", "max_steps must be a positive int"),
        ("[[stage\n", "not valid TOML"),
    ]
    for text, match in cases:
        with pytest.raises(ValueError, match=match):
            cu.load(_write(tmp_path, text))
    with pytest.raises(ValueError, match="neither a .toml file nor a shipped curriculum"):
        cu.load("delivery-tiny")
    with pytest.raises(ValueError, match="no such file"):
        cu.load(str(tmp_path / "missing.toml"))
    # stages must build and keep the target's spaces
    bad = cu.load(
        _write(tmp_path, '[[stage]]\nname = "more"\nset = { n_items = 3 }\nmax_steps = 9\n')
    )
    with pytest.raises(ValueError, match="stage 'more' changes the global state size"):
        cu.check(bad, PRESET, {}, centralised=True)
    cu.check(bad, PRESET, {}, centralised=False)  # ippo: the observation size is kept
    agents = cu.load(
        _write(tmp_path, '[[stage]]\nname = "x"\nset = { n_agents = 3 }\nmax_steps = 9\n')
    )
    with pytest.raises(ValueError, match="stage 'x' changes the n_agents"):
        cu.check(agents, PRESET, {}, centralised=False)
    typo = cu.load(_write(tmp_path, '[[stage]]\nname = "t"\nset = { n_item = 3 }\nmax_steps = 9\n'))
    with pytest.raises(ValueError, match="stage 't': .*n_item"):
        cu.check(typo, PRESET, {}, centralised=True)
    other = cu.load(_write(tmp_path, 'preset = "coverage-4ag"\n' + ok))
    with pytest.raises(ValueError, match="is for preset 'coverage-4ag'"):
        cu.check(other, PRESET, {}, centralised=True)


@pytest.mark.parametrize("preset", ["delivery-tiny-2ag", "delivery-small-4ag", "picking-4ag-coop"])
def test_shipped_curricula_keep_the_spaces_of_their_presets(preset):
    cur = cu.load(preset)  # found by name in tasks/curricula/
    assert cur.preset == preset and len(cur.stages) >= 2
    cu.check(cur, preset, {}, centralised=True)
    assert all(s.max_steps for s in cur.stages)  # every stage ends within a budget


TINY = dict(
    total_timesteps=3 * 4 * 8, num_envs=4, num_steps=8, num_minibatches=2, update_epochs=1,
    eval_episodes=4, video=False, progress=False, set=("max_steps=12",),
)  # fmt: skip


@pytest.mark.slow
def test_a_curriculum_run_changes_stage_resumes_in_it_and_evaluates_on_the_target(tmp_path):
    """Stage "short" (6-step episodes) for one update's 32 env steps, then the target
    (12-step episodes).  A run stopped after its first update resumes in the target
    stage and ends exactly as the uninterrupted run; the final evaluation is that of
    the target preset."""
    path = _write(tmp_path, '[[stage]]\nname = "short"\nset = { max_steps = 6 }\nmax_steps = 32\n')
    whole = runs.train("mappo", PRESET, Args(out_dir=str(tmp_path / "a"), curriculum=path, **TINY))
    lines = [json.loads(x) for x in (tmp_path / "a" / "metrics.jsonl").read_text().splitlines()]
    assert [x.get("curriculum/stage") for x in lines[:3]] == [0.0, 1.0, 1.0]
    # 4 envs x 8 steps of 6-step episodes end 4 episodes; of 12-step ones, 0 then 4
    assert [x["charts/episodes"] for x in lines[:3]] == [4.0, 0.0, 4.0]
    s = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert s["curriculum"] == {
        "file": path, "stages": ["short", "target"], "stage_reached": "target",
        "promotion_steps": [32],
    }  # fmt: skip
    env = make_batch(PRESET, 4, max_steps=12)  # the target preset
    want = evaluate(env, ckpt.load_policy(tmp_path / "a", env), 4, seed=eval_seed(0)).returns
    np.testing.assert_array_equal(whole.eval_returns[0], want)
    # stopped in stage 0 after its only update: the checkpoint says the target is next
    part = runs.train(
        "mappo", PRESET, Args(out_dir=str(tmp_path / "b"), curriculum=path, stop_after=1, **TINY)
    )
    meta = ckpt.read_meta(part.checkpoint)
    assert meta["curriculum"]["progress"]["stage"] == 1
    resumed = runs.train("mappo", PRESET, Args(resume=str(tmp_path / "b"), curriculum=path, **TINY),
                         given={"resume", "stop_after"})  # fmt: skip
    assert resumed.finished
    assert_trees_equal(resumed.result.train_state, whole.result.train_state)
    np.testing.assert_array_equal(resumed.eval_returns, whole.eval_returns)
    # a changed curriculum file cannot be resumed
    _write(tmp_path, '[[stage]]\nname = "short"\nset = { max_steps = 7 }\nmax_steps = 32\n')
    with pytest.raises(ValueError, match="differ from those the checkpoint was trained with"):
        runs.train("mappo", PRESET, Args(resume=str(tmp_path / "b"), curriculum=path, **TINY),
                   given={"resume"})  # fmt: skip

"""Replaying a recording's actions reproduces its rewards.

``mjmarl.viz.record.record(..., rerun=path)`` logs every step's actions
(``agents/<agent>/action/<k>``) and rewards (``agents/<agent>/reward``) on the ``step``
timeline.  Read back with :func:`mjmarl.viz.rrd.read_rrd` (over Rerun's own reader), the actions
fed to a fresh env reset with the recording's seed must give the same rewards, step
for step, across the auto-reset between episodes, and the same episode returns as
``record`` reported.  The recording must also say which mujoco and mjmarl made it
(its static ``meta`` document).
"""

from __future__ import annotations

import re

import jax
import mujoco
import numpy as np
import pytest

import mjmarl
from mjmarl.viz.record import record
from mjmarl.viz.rrd import read_rrd, rows

CASES = {
    # a wide pick radius and a small step penalty: random robots do collect items, and
    # every step has a non-zero reward to compare
    "picking-2ag-easy": dict(max_steps=40, pick_radius=0.9, step_penalty=0.001),
    # discrete actions (logged as action/discrete); random drones cover targets
    "coverage-4ag": dict(max_steps=30, action_mode="discrete", step_penalty=0.001),
}
EPISODES = 2
SEED = 7


def scalars(rec: dict, entity: str) -> dict[int, float]:
    """``step`` -> value of the ``Scalars`` logged at ``entity``."""
    assert entity in rec, f"{entity} is not in the recording (entities: {sorted(rec)[:20]}...)"
    table = rec[entity]
    if "Scalars:scalars" not in table.column_names:
        return {}
    assert "step" in table.column_names, f"{entity}: scalars logged without a step index"
    out: dict[int, float] = {}
    for s, v in zip(*rows(table, "Scalars:scalars"), strict=True):
        assert s is not None, f"{entity}: scalars logged without a step index"
        assert s not in out, f"{entity}: two values at step {s}"
        out[s] = v[0]
    return out


def texts(rec: dict, entity: str, component: str) -> list[str]:
    """Every string logged as ``component`` at ``entity``."""
    vals = rows(rec.get(entity), component)[1]
    return [v[0] if isinstance(v, list) else v for v in vals]


@pytest.fixture(scope="module", params=sorted(CASES))
def recording(request, tmp_path_factory):
    preset = request.param
    path = tmp_path_factory.mktemp("replay") / f"{preset}.rrd"
    res = record(preset, "random", EPISODES, rerun=path, seed=SEED, progress=False, **CASES[preset])
    return preset, res, read_rrd(path)


def test_replaying_the_recorded_actions_reproduces_the_rewards(recording):
    preset, res, rec = recording
    env = mjmarl.make_batch(preset, 1, threads=1, **CASES[preset])
    agents = [f"{env.task.agent_prefix}_{i}" for i in range(env.n_agents)]
    rewards = np.array(
        [list(scalars(rec, f"/agents/{a}/reward").items()) for a in agents]
    )  # (N, T, 2): step, value
    steps = rewards[0, :, 0].astype(int)
    assert len(steps) == res.steps, f"{len(steps)} reward rows for {res.steps} recorded steps"
    assert list(steps) == list(range(1, res.steps + 1)), "reward rows are not steps 1..T"
    recorded = rewards[:, :, 1].T.astype(np.float32)  # (T, N)
    channels = ["discrete"] if env.discrete else list(range(env.task.act_dim))
    acts = np.zeros((res.steps, env.n_agents, len(channels)), np.float64)
    for i, a in enumerate(agents):
        for c, name in enumerate(channels):
            col = scalars(rec, f"/agents/{a}/action/{name}")
            assert sorted(col) == list(steps), f"{a} action {name} not logged at every step"
            acts[:, i, c] = [col[s] for s in steps]
    if env.discrete:
        assert np.all(acts == np.round(acts)), "discrete actions logged as non-integers"
        acts = acts[..., 0].astype(np.int32)
        assert np.all((acts >= 0) & (acts < env.action_space.n))
    else:
        acts = acts.astype(np.float32)
        assert np.all(acts >= env.action_space.low) and np.all(acts <= env.action_space.high)

    state, _ = env.reset(jax.random.PRNGKey(SEED))
    replayed, returns, ends = [], [], []
    for t in range(res.steps):
        state, _, reward, _, _, info = env.step(state, acts[t][None])
        replayed.append(np.asarray(reward)[0])
        if bool(info["done"][0]):
            returns.append(np.asarray(info["episode_return"])[0])
            ends.append(int(steps[t]))
    replayed = np.array(replayed, np.float32)
    assert np.any(recorded > 0), "no positive reward: the comparison would be trivial"
    bad = np.argwhere(replayed != recorded)
    assert bad.size == 0, (
        f"replayed rewards differ from the recording at (step index, agent) {bad[:5].tolist()}: "
        f"recorded {recorded[tuple(bad[0])]}, replayed {replayed[tuple(bad[0])]}"
    )
    assert len(returns) == EPISODES, f"replay ended {len(returns)} episodes, not {EPISODES}"
    np.testing.assert_allclose(
        np.array(returns),
        res.episode_returns,
        rtol=0,
        atol=1e-6,
        err_msg="replayed episode returns differ from record()'s",
    )
    assert ends[-1] == res.steps, "the recording does not end with an episode"
    # the recorded returns agree too (the return logged at an episode's last step)
    for i, a in enumerate(agents):
        ret = scalars(rec, f"/agents/{a}/return")
        for e, r in zip(ends, res.episode_returns[:, i], strict=True):
            assert ret[e] == pytest.approx(float(r), abs=1e-6), f"{a}: return at step {e}"


def test_recording_stores_the_versions(recording):
    preset, _, rec = recording
    docs = texts(rec, "/meta", "TextDocument:text")
    assert len(docs) == 1, f"expected one meta document, got {len(docs)}"
    doc = docs[0]
    for name, version in (("mujoco", mujoco.__version__), ("mjmarl", mjmarl.__version__)):
        m = re.search(rf'\*\*{re.escape(name)}\*\*: "([^"]*)"', doc)
        assert m, f"the meta document names no {name} version:\n{doc[:500]}"
        assert m.group(1) == version, f"meta says {name} {m.group(1)}, running {version}"
    steps = CASES[preset]["max_steps"]
    assert f'"max_steps": {steps}' in doc, "the meta document lacks the task's config"

"""The agent-specific critic state (``--critic-input agent-specific``, the MAPPO paper's
"agent-specific global state" with its duplicated features pruned).

MAPPO's default critic input is the global state with the agent's one-hot id;
it holds no agent-relative features (what agent ``i`` sees of the items,
shelves, teammates in its own frame).  The agent-specific input is::

    [global state (S), agent i's observation without the duplicated columns, one-hot id (N)]

Which observation columns are **dropped** is found from the task's own arrays,
not from a table per task (the same rule serves a user's task):

- a column that equals one global-state column for every agent on every live
  sample of a probe rollout, and varies there (the agent's own x, y, heading,
  yaw rate, level / carrying flags that the global state lists per robot);
- the observation's one-hot agent id (``agent_id_obs``): a column that is
  constant per agent and 1 for exactly one agent (the critic appends its own id).

What is kept: every agent-relative feature (offsets in the robot frame, masks
of sight slots, forward speed, known-coverage fractions, ...) and any column
the probe never saw vary (kept rather than risk dropping information).  The
probe is :data:`PROBE_STEPS` steps of uniformly random actions in
:data:`PROBE_ENVS` CPU envs of the same task, seeded, so that every run of a
task, and its resume, find the same columns (the checkpoint stores them too).
"""

from __future__ import annotations

import numpy as np

PROBE_ENVS = 16
PROBE_STEPS = 48
ATOL = 1e-5


def probe(task, seed: int = 0):
    """``(obs (M, N, D), global state (M, S), alive (M, N))`` of a random-action rollout
    of ``PROBE_STEPS`` steps in PROBE_ENVS CPU envs of ``task`` (whatever the backend
    and number of envs of a run, so that every run of a task finds the same columns)."""
    from mjmarl.engine import BatchEnv, seed_key

    env = BatchEnv(task, PROBE_ENVS, "cpu", threads=1)
    rng = np.random.default_rng(seed)
    state, obs = env.reset(seed_key(seed))
    dead = np.zeros((env.num_envs, env.n_agents), bool)
    obs_l, gs_l, alive_l = [np.asarray(obs)], [np.asarray(state.global_state)], [~dead]
    for _ in range(PROBE_STEPS):
        if env.discrete:
            a = rng.integers(0, env.action_space.n, env.action_shape).astype(np.int32)
        else:
            low, high = env.action_space.low, env.action_space.high
            a = rng.uniform(low, high, env.action_shape).astype(np.float32)
        state, obs, _, term, _, info = env.step(state, a)
        dead = np.asarray(term) & ~np.asarray(info["done"])[:, None]
        obs_l.append(np.asarray(obs))
        gs_l.append(np.asarray(state.global_state))
        alive_l.append(~dead)
    n, d = env.n_agents, obs_l[0].shape[-1]
    obs_a = np.stack(obs_l).reshape(-1, n, d)
    return obs_a, np.stack(gs_l).reshape(len(obs_a), -1), np.stack(alive_l).reshape(-1, n)


def duplicated_columns(obs, gs, alive, atol: float = ATOL) -> dict[int, str]:
    """The observation columns the agent-specific input drops, with why: ``{column:
    "state[s0, s1, ...]" (the state column of each agent) | "agent id"}``.

    ``obs`` (M, N, D), ``gs`` (M, S), ``alive`` (M, N): samples of live agents count."""
    obs, gs, alive = np.asarray(obs, np.float64), np.asarray(gs, np.float64), np.asarray(alive)
    m, n, d = obs.shape
    dropped: dict[int, str] = {}
    for c in range(d):
        per_agent = []
        for i in range(n):
            x = obs[alive[:, i], i, c]
            per_agent.append(x)
        if not all(len(x) for x in per_agent):
            continue
        consts = [x[0] if np.all(np.abs(x - x[0]) <= atol) else None for x in per_agent]
        if all(v is not None for v in consts):
            v = np.array(consts)
            if np.sum(np.abs(v - 1.0) <= atol) == 1 and np.sum(np.abs(v) <= atol) == n - 1:
                dropped[c] = "agent id"
            continue  # constant per agent but not an id: kept (the probe did not see it vary)
        match = []
        for i, x in enumerate(per_agent):
            g = gs[alive[:, i]]
            cand = np.flatnonzero(np.abs(g[0] - x[0]) <= atol)  # filter on one sample
            ok = [s for s in cand if np.all(np.abs(g[:, s] - x) <= atol)]
            if not ok or np.all(np.abs(x - x[0]) <= atol):
                break
            match.append(int(ok[0]))
        if len(match) == n:
            dropped[c] = f"state[{', '.join(map(str, match))}]"
    return dropped


def kept_columns(task) -> tuple[int, ...]:
    """The observation columns of ``task`` that the agent-specific critic input keeps."""
    obs, gs, alive = probe(task)
    drop = duplicated_columns(obs, gs, alive)
    return tuple(c for c in range(obs.shape[-1]) if c not in drop)

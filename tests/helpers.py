"""Scene surgery for rule tests: place robots and items, set levels."""

import numpy as np


def place(env, state, robots=None, items=None, item_level=None, agent_level=None, env_i=0):
    """Copy of ``state`` with env ``env_i``'s robots at ``robots`` [(x, y, yaw)], etc."""
    task = env.task
    if robots is not None:
        q = np.array(env.qpos(state)[env_i])
        for i, pose in enumerate(robots):
            q[task.robots.qpos[i]] = pose
        state = env.replace_phys(state, env_i, qpos=q, qvel=np.zeros(task.model.nv))
    ts = state.task
    fields = {}
    if items is not None:
        xy = np.array(ts.item_xy)
        xy[env_i, : len(items)] = items
        fields["item_xy"] = xy
    if item_level is not None:
        lv = np.array(ts.item_level)
        lv[env_i, : len(item_level)] = item_level
        fields["item_level"] = lv
        tot = np.array(ts.total_level)
        tot[env_i] = lv[env_i].sum()
        fields["total_level"] = tot
    if agent_level is not None:
        al = np.array(ts.agent_level)
        al[env_i, : len(agent_level)] = agent_level
        fields["agent_level"] = al
    if fields:
        state = state._replace(task=ts._replace(**fields))
    if items is not None:
        # move the item mocap bodies too, so physics sees them where the task does
        mocap = np.asarray(env.task._mocap(_one(state.task, env_i)))
        phys = np.array(state.phys)
        phys[env_i, env.physics.sl_mocap] = mocap.reshape(-1)
        state = state._replace(phys=phys)
    return state


def _one(ts, i):
    return type(ts)(*(np.asarray(x)[i] for x in ts))


def robot_xy(env, state):
    q = env.qpos(state)
    return q[:, env.task.robots.qpos[:, :2]]


def robot_yaw(env, state):
    return env.qpos(state)[:, env.task.robots.qpos[:, 2]]


def run_python(code: str, xla_flags: str, timeout: float, **env: str) -> str:
    """Run Python ``code`` in a child whose ``XLA_FLAGS`` are ``xla_flags`` (they
    must be set before JAX starts), with further environment variables ``env``;
    assert that it succeeded and return its stdout."""
    import os
    import subprocess
    import sys

    env = {**os.environ, "XLA_FLAGS": xla_flags, **env}
    proc = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=timeout
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    return proc.stdout


def run_optimised(code: str, timeout=900) -> None:
    """Run Python ``code`` in a child whose XLA flags are a user's (optimised code):
    the test processes compile unoptimised code (tests/conftest.py), which is right
    for tests that compile more than they run but not for a learning run."""
    import os

    run_python(code, os.environ["MJMARL_TEST_OPTIMISED_XLA_FLAGS"], timeout)


def load_benchmark(name: str):
    """The script ``benchmarks/NAME.py`` as a module, registered under ``NAME`` in
    ``sys.modules`` (the scripts import each other by name, as ``python
    benchmarks/NAME.py`` lets them: its folder is first on the path)."""
    import importlib.util
    import sys
    from pathlib import Path

    if name in sys.modules:
        return sys.modules[name]
    path = Path(__file__).resolve().parents[1] / "benchmarks" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def assert_trees_equal(a, b) -> None:
    """Two pytrees (train states, carries) of the same structure, leaf by leaf bitwise
    equal (e.g. a resumed run against the uninterrupted one)."""
    import jax

    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def train_bandit(setup, make_obs, updates: int = 12, seed: int = 0):
    """PPO's learn step on a contextual bandit of one-step episodes, for the encoder tests.

    ``make_obs(key, lead) -> (obs, right)``: observations of leading shape ``lead``
    and where the discrete action 1 pays (else action 0 pays); every sample is a
    live agent's whole episode.  Returns ``(accuracy before, accuracy after, train
    state)``: the greedy policy's share of paying actions on 256 x 2 held-out
    samples, before and after ``updates`` jitted updates."""

    import jax
    import jax.numpy as jnp

    from mjmarl.algos.ppo.learn import learn
    from mjmarl.algos.ppo.state import Transition, act, greedy_actions, init_train_state

    def update(ts, key):
        t, b, n = setup.args.num_steps, setup.args.num_envs, setup.n_agents
        obs, right = make_obs(key, (t, b, n))
        ts, raw, actions = act(setup, ts, obs)  # one draw for the (T, B, N) samples
        reward = (actions == right.astype(jnp.int32)).astype(jnp.float32)
        ones, zeros = jnp.ones((t, b, n), bool), jnp.zeros((t, b, 4))
        traj = Transition(
            obs, zeros, raw, reward, ones, jnp.ones((t, b), bool), obs, zeros, ones,
            reward, reward,
        )  # fmt: skip
        return learn(setup, ts, traj)

    test_obs, test_right = make_obs(jax.random.key(99), (256, 2))

    def accuracy(ts):
        a = greedy_actions(setup, ts.params["actor"], ts.obs_stats, test_obs)
        return float(jnp.mean(a == test_right.astype(jnp.int32)))

    ts = init_train_state(setup, jax.random.key(seed))
    before = accuracy(ts)
    step = jax.jit(update)
    key = jax.random.key(seed + 1)
    for _ in range(updates):
        key, sub = jax.random.split(key)
        ts, _ = step(ts, sub)
    return before, accuracy(ts), ts

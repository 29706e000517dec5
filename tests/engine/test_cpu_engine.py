"""The CPU engine's own choices: how its task logic is compiled, its fast paths."""

from __future__ import annotations

import os
import subprocess
import sys
from functools import partial

import jax
import numpy as np
import pytest

import mjmarl
from mjmarl import engine
from mjmarl.backends import cpu as cpu_backend

from ..conftest import key, preset_params


def _jit_options(monkeypatch, **env):
    """The ``compiler_options`` of every jax.jit that building a CPU env makes."""
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    seen = []
    real = jax.jit

    def spy(fn, **kw):
        seen.append(kw.get("compiler_options"))
        return real(fn, **kw)

    monkeypatch.setattr(cpu_backend.jax, "jit", spy)
    mjmarl.make_batch("picking-2ag-easy", 1).warmup()  # compiles with the options
    return seen


@pytest.mark.slow
def test_task_logic_compiles_with_the_memory_optimised_schedule(monkeypatch):
    seen = _jit_options(monkeypatch)
    # reset, post-physics, auto-reset and divergence masking (act runs on the host)
    assert seen.count(cpu_backend.CPU_COMPILER_OPTIONS) == 4


@pytest.mark.slow
def test_a_scheduler_in_xla_flags_wins(monkeypatch):
    flags = "--xla_cpu_scheduler_type=CPU_SCHEDULER_TYPE_DEFAULT"
    seen = _jit_options(monkeypatch, XLA_FLAGS=flags)
    assert cpu_backend.CPU_COMPILER_OPTIONS not in seen


def _settings_after(code: str, **env) -> tuple[bool, str]:
    """(jax_cpu_enable_async_dispatch, XLA_FLAGS) in a fresh interpreter after
    ``code``, with no XLA_FLAGS of the test run's (conftest sets its own)."""
    code += "; import os; print(jax.config.values['jax_cpu_enable_async_dispatch'])"
    code += "; print(os.environ.get('XLA_FLAGS', ''))"
    environ = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"} | env
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, env=environ
    )
    dispatch, flags = (out.stdout.splitlines() + [""])[:2]
    return {"True": True, "False": False}[dispatch], flags


EIGEN_OFF = "--xla_cpu_multi_thread_eigen=false"


@pytest.mark.slow
def test_importing_mjmarl_before_jax_starts_sets_its_cpu_defaults():
    # before or after importing jax: importing it does not start it
    for code in ("import mjmarl, jax", "import jax, mjmarl"):
        assert _settings_after(code) == (False, EIGEN_OFF), code
    # JAX started by the user first (it has read its settings): they are left alone
    assert _settings_after("import jax; jax.devices(); import mjmarl") == (True, "")
    # a user's own choices win
    assert _settings_after("import jax, mjmarl", JAX_CPU_ENABLE_ASYNC_DISPATCH="1")[0] is True
    flags = "--xla_cpu_multi_thread_eigen=true"
    assert _settings_after("import mjmarl, jax", XLA_FLAGS=flags)[1] == flags
    # and async dispatch can be turned back on after importing mjmarl, before JAX's first use
    code = "import mjmarl, jax; jax.config.update('jax_cpu_enable_async_dispatch', True)"
    assert _settings_after(code)[0] is True


def test_pettingzoo_actions_after_a_death_reach_the_right_agents():
    """The wrapper writes all-alive actions through a slice and fewer by index:
    after coverage drones die, each survivor's action still drives that drone."""
    env = mjmarl.parallel_env("coverage-4ag", n_hazards=0)
    env.reset(seed=0)
    env._alive_idx = np.array([0, 2, 3])  # as after robot_1 died
    env.agents = [env.possible_agents[i] for i in (0, 2, 3)]
    acts = {a: np.full(2, 0.1 * (i + 1), np.float32) for i, a in enumerate(env.agents)}
    arr = env._action_array(acts)
    np.testing.assert_allclose(arr[0, [0, 2, 3]], [[0.1, 0.1], [0.2, 0.2], [0.3, 0.3]])
    full = {a: np.full(2, -0.5, np.float32) for a in env.possible_agents}
    env.reset(seed=1)  # all alive again
    np.testing.assert_allclose(env._action_array(full)[0], -0.5)


def test_unstable_flag_matches_the_numpy_check():
    """The post-physics jit's divergence flag equals the NumPy test it replaced."""
    env = mjmarl.make_batch("picking-2ag-easy", 4)
    state, _ = env.reset(key(0))
    zeros = np.zeros(env.action_shape, env.action_dtype)
    inputs = env.backend.inputs(state.phys, zeros)
    nq, nv = env.task.model.nq, env.task.model.nv
    qv = inputs[:, : nq + nv].view(np.float32)
    qpos, qvel = qv[:, :nq], qv[:, nq:]  # views: the edits below reach inputs
    bound = env.task.cfg.divergence_qvel
    qpos[1, 0] = np.nan
    qvel[2, 1] = np.float32(bound) * 2
    qvel[3, 0] = -np.inf
    backend = env.backend
    out = backend.packer.unpack(backend.post(backend.state_blobs(state), inputs))
    expect = ~np.isfinite(qpos).all(1) | ~(np.abs(qvel) <= bound).all(1)
    np.testing.assert_array_equal(out["unstable"], expect)
    np.testing.assert_array_equal(expect, [False, True, True, True])


_ACT_CASES = [pytest.param(p.values[0], {}, marks=p.marks) for p in preset_params()] + [
    ("picking-2ag-easy", {"action_mode": "wheels"}),
    ("picking-2ag-easy", {"action_mode": "discrete"}),
    ("delivery-tiny-2ag", {"robot": "wheeled"}),
    ("delivery-tiny-2ag", {"robot": "wheeled", "action_mode": "wheels"}),
    ("delivery-tiny-2ag", {"action_mode": "discrete"}),
    ("coverage-4ag", {"action_mode": "discrete"}),
]


@pytest.mark.parametrize(("preset", "overrides"), _ACT_CASES, ids=lambda c: str(c))
def test_host_act_equals_the_jitted_act(preset, overrides):
    """The CPU engine runs ``task.act`` under NumPy on the whole batch; the MJX
    backend traces it per env.  Both give the same controls, for actions inside
    and far outside the action box and task states with shelves carried and
    drones dead: bit for bit, except the wheeled robot's wheel speeds, where
    XLA:CPU fuses a multiply-add into an FMA (NumPy does not)."""
    env = mjmarl.make_batch(preset, 5, **overrides)
    state, _ = env.reset(key(1))
    jitted = jax.jit(jax.vmap(partial(engine.task_controls, env.task)))
    rng = np.random.default_rng(0)
    ts = state.task
    n = env.n_agents
    for trial in range(6):
        if hasattr(ts, "carried"):  # delivery: some robots carry a shelf
            ts = ts._replace(carried=rng.integers(-1, 3, (5, n)).astype(np.int32))
        if hasattr(ts, "alive"):  # coverage: some drones dead
            ts = ts._replace(alive=rng.random((5, n)) < 0.6)
        if env.discrete:
            acts = rng.integers(0, env.action_space.n, env.action_shape).astype(np.int32)
        else:
            lo = np.broadcast_to(env.action_space.low, env.action_shape)
            hi = np.broadcast_to(env.action_space.high, env.action_shape)
            acts = (rng.uniform(lo, hi) * (1 + 2 * (trial % 2))).astype(np.float32)
        host = env.controls(state._replace(task=ts), acts)
        assert host.dtype == np.float32 and host.shape == (5, env.task.model.nu)
        if overrides.get("robot") == "wheeled":
            # rad/s up to ~60: an ulp of the products, wherever the sum cancels
            np.testing.assert_allclose(host, np.asarray(jitted(ts, acts)), rtol=0, atol=1e-5)
        else:
            np.testing.assert_array_equal(host, np.asarray(jitted(ts, acts)))


def _copy_state(state):
    """The same values in new arrays: the engine cannot recognise it as its own."""
    return jax.tree.map(np.array, state)


def _trajectory(env, state, acts, before_step):
    hits, out = 0, []
    for a in acts:
        state = before_step(state)
        hits += env.backend.owns(state)
        state, obs, rew, *_ = env.step(state, a)
        out.append([np.asarray(x) for x in (obs, rew, *jax.tree.leaves(state))])
    return hits, out


@pytest.mark.parametrize("own_blob_elements", [cpu_backend.OWN_BLOB_ELEMENTS, 1])
@pytest.mark.slow
def test_state_blobs_fast_path_equals_the_packed_state(monkeypatch, own_blob_elements):
    """A state the last step returned (auto-reset or not) reuses that step's
    output blobs; a copy of it (or any other state) is packed on the host.  Both
    give the same steps, over episode ends and with another env's steps
    interleaved, and the task logic stays compiled once; also with every output
    in a blob of its own (``OWN_BLOB_ELEMENTS = 1``, as big outputs are at large B)."""
    monkeypatch.setattr(cpu_backend, "OWN_BLOB_ELEMENTS", own_blob_elements)
    env = mjmarl.make_batch("delivery-tiny-2ag", 3, max_steps=40).warmup()
    n_leaves = len(env.backend.packer.slots)
    # bool, float32, int32 and the uint32 PRNG key of the task state share the
    # word blob
    assert len(env.backend.packer.dtypes) == (n_leaves if own_blob_elements == 1 else 1)
    rng = np.random.default_rng(0)
    acts = [rng.uniform(-1, 1, env.action_shape).astype(np.float32) for _ in range(100)]
    start = env.reset(key(3))[0]
    other = [env.reset(key(4))[0]]

    def interleave(state):
        other[0] = env.step(other[0], acts[0])[0]
        return state

    hits, fast = _trajectory(env, start, acts, lambda s: s)
    assert hits == len(acts) - 1  # all but the first step after reset()
    for before in (_copy_state, interleave):
        hits, slow = _trajectory(env, start, acts, before)
        assert hits == 0
        for f, s in zip(fast, slow, strict=True):
            for x, y in zip(f, s, strict=True):
                np.testing.assert_array_equal(x, y)
    assert env.compile_counts()["post"] == 1
    assert env.compile_counts()["autoreset"] == 1


@pytest.mark.parametrize("own_blob", [None, 4])
def test_packer_round_trips_every_leaf_shape_and_dtype(own_blob):
    """pack (in jit, per env) and pack_host give the same blobs, and unpack /
    unpack_one give back every leaf bit for bit: scalars, vectors, matrices of
    float32 (NaN, inf and -0.0 included), int32, uint32, bool (sharing the
    uint32 word blob) and int8 / float16 (a shared blob per dtype), or
    (``own_blob``) big leaves in blobs of their own."""
    from mjmarl.backends.packing import Packer

    rng = np.random.default_rng(0)
    b = 3
    m = rng.normal(size=(b, 2, 3)).astype(np.float32)
    m[0, 0, :] = [np.nan, -np.inf, -0.0]
    tree = {
        "s": rng.normal(size=(b,)).astype(np.float32),
        "v": rng.integers(-(2**31), 2**31 - 1, (b, 4)).astype(np.int32),
        "m": m,
        "key": rng.integers(0, 2**32 - 1, (b, 2), dtype=np.uint32),
        "flags": {
            "one": rng.random((b,)) < 0.5,
            "many": rng.random((b, 5)) < 0.5,
            "grid": rng.random((b, 2, 2)) < 0.5,
        },
        "small": {
            "i8": rng.integers(-100, 100, (b, 3)).astype(np.int8),
            "f16": rng.normal(size=(b,)).astype(np.float16),
        },
    }
    shapes = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape[1:], x.dtype), tree)
    packer = Packer(shapes, own_blob=own_blob)
    # own_blob=4: "flags/many", "flags/grid", "m" and "v" (5, 4, 6 and 4
    # elements) alone; "s", "key" and "flags/one" in the word blob, "i8"
    # (3 elements) and "f16" in a blob each of their dtype
    assert len(packer.dtypes) == (3 if own_blob is None else 7)
    assert packer.dtypes[0] == np.uint32
    blobs = jax.jit(jax.vmap(packer.pack))(tree)
    assert [x.shape for x in blobs] == [(b, n) for n in packer.sizes]
    for x, y in zip(blobs, packer.pack_host(tree), strict=True):
        assert x.dtype == y.dtype
        np.testing.assert_array_equal(x, y)
    again = jax.jit(jax.vmap(packer.unpack_one))(blobs)
    for back in (packer.unpack(blobs), again):
        assert jax.tree.structure(back) == jax.tree.structure(tree)
        for x, y in zip(jax.tree.leaves(back), jax.tree.leaves(tree), strict=True):
            assert x.shape == y.shape and x.dtype == y.dtype
            x, y = np.ascontiguousarray(x), np.ascontiguousarray(y)
            np.testing.assert_array_equal(x.view(np.uint8), y.view(np.uint8))


@pytest.mark.slow
def test_blob_layout_changes_no_step(monkeypatch):
    """Shared blobs and a blob per output give the same trajectories bit for bit
    (coverage-8ag-k2, whose episodes end early when all targets are covered)."""
    runs = []
    for own in (10**9, 1):
        monkeypatch.setattr(cpu_backend, "OWN_BLOB_ELEMENTS", own)
        env = mjmarl.make_batch("coverage-8ag-k2", 2, max_steps=30)
        rng = np.random.default_rng(1)
        acts = [rng.uniform(-1, 1, env.action_shape).astype(np.float32) for _ in range(70)]
        runs.append(_trajectory(env, env.reset(key(5))[0], acts, lambda s: s)[1])
    for f, s in zip(*runs, strict=True):
        for x, y in zip(f, s, strict=True):
            np.testing.assert_array_equal(x, y)


def test_seed_key_is_jax_prngkey_and_never_wraps():
    """Below 2**32 the key is ``jax.random.PRNGKey(seed)``; above, it is x64 JAX's
    ``[hi, lo]`` (32-bit JAX's ``PRNGKey`` keeps the low bits, so ``2**32 + 3`` and
    ``3`` gave the same episodes); bad seeds are refused by name."""
    for seed in [0, 1, 12345, 2**31 - 1, 2**31, 2**32 - 1]:
        got = engine.seed_key(seed)
        assert got.dtype == np.uint32 and got.shape == (2,)
        np.testing.assert_array_equal(got, np.asarray(jax.random.PRNGKey(seed)))
    for seed, want in [(2**32, [1, 0]), (2**40 + 3, [256, 3]), (2**64 - 1, [2**32 - 1] * 2)]:
        np.testing.assert_array_equal(engine.seed_key(seed), np.array(want, np.uint32))
    assert engine.seed_key(np.int64(7)).tolist() == [0, 7]
    for bad, msg in [(-1, "0..2"), (2**64, "0..2"), (1.5, "an int"), (True, "an int")]:
        with pytest.raises(ValueError, match=msg):
            engine.seed_key(bad)


def test_pettingzoo_seeds_that_differ_past_32_bits_give_different_episodes():
    env = mjmarl.parallel_env("picking-2ag-easy")
    a, _ = env.reset(seed=2**32 + 3)
    b, _ = env.reset(seed=3)
    assert any(not np.array_equal(a[k], b[k]) for k in a)
    c, _ = env.reset(seed=2**32 + 3)
    assert all(np.array_equal(a[k], c[k]) for k in a)
    with pytest.raises(ValueError, match="seed must lie in"):
        env.reset(seed=-1)


def test_reset_compiles_once_for_every_kind_of_key():
    env = mjmarl.make_batch("picking-2ag-easy", 2)
    a = env.reset(jax.random.PRNGKey(3))  # one JAX key: split into 2
    b = env.reset(np.asarray(jax.random.split(jax.random.PRNGKey(3), 2)))  # NumPy keys
    c = env.reset(jax.random.split(jax.random.PRNGKey(3), 2))  # JAX keys
    assert env.compile_counts()["reset"] == 1
    for x, y in [(a, b), (a, c)]:
        jax.tree.map(np.testing.assert_array_equal, x, y)
    # the state is host arrays, as the step's are (no second compile of the step)
    assert all(isinstance(leaf, np.ndarray) for leaf in jax.tree.leaves(a[0]))
    state, *_ = env.step(a[0], np.zeros(env.action_shape, np.float32))
    env.step(state, np.zeros(env.action_shape, np.float32))
    assert env.compile_counts()["post"] == 1


def test_autoreset_and_reuse_outputs_options():
    """``autoreset=False`` leaves an ended env at its final state (the returned state
    is ``info["final_state"]``); ``reuse_outputs=True`` gives the same values as
    fresh outputs.  Both are refused by name on a backend without them."""
    kw = dict(max_steps=5)
    plain = mjmarl.make_batch("picking-2ag-easy", 2, **kw)
    held = mjmarl.make_batch("picking-2ag-easy", 2, autoreset=False, reuse_outputs=True, **kw)
    assert held.autoreset is False and held.reuse_outputs is True
    rng = np.random.default_rng(0)
    s1, _ = plain.reset(key(0))
    s2, _ = held.reset(key(0))
    for t in range(5):
        a = rng.uniform(-1, 1, plain.action_shape).astype(np.float32)
        s1, o1, r1, *_, i1 = plain.step(s1, a)
        s2, o2, r2, *_, i2 = held.step(s2, a)
        np.testing.assert_array_equal(r1, r2)
        np.testing.assert_array_equal(i1["final_obs"], i2["final_obs"])
        if t < 4:
            np.testing.assert_array_equal(o1, o2)
    assert i2["done"].all() and i2["final_state"] is s2
    np.testing.assert_array_equal(s2.t, [5, 5])  # not reset
    jax.tree.map(np.testing.assert_array_equal, i1["final_state"].task, s2.task)
    assert s1.t.tolist() == [0, 0]  # the plain env started new episodes


def test_a_backend_is_a_registry_entry(monkeypatch):
    """A backend class registered by name runs through make_batch with no other
    change, and an option it lacks is refused naming the backends that have it."""
    from mjmarl import backends

    class Plain(cpu_backend.CpuBackend):
        name = "plain"
        capabilities = frozenset()

    monkeypatch.setitem(backends.BACKENDS, "plain", Plain)
    env = mjmarl.make_batch("picking-2ag-easy", 2, backend="plain")
    ref = mjmarl.make_batch("picking-2ag-easy", 2)
    assert isinstance(env.backend, Plain) and env.backend_name == "plain"
    a = np.zeros(env.action_shape, np.float32)
    out = env.step(env.reset(key(1))[0], a)
    want = ref.step(ref.reset(key(1))[0], a)
    np.testing.assert_array_equal(out[1], want[1])
    with pytest.raises(
        engine.UnsupportedError, match="autoreset=False needs backend='cpu'.*'plain'"
    ):
        mjmarl.make_batch("picking-2ag-easy", 2, backend="plain", autoreset=False)
    with pytest.raises(ValueError, match="unknown backend 'nope'"):
        mjmarl.make_batch("picking-2ag-easy", 2, backend="nope")

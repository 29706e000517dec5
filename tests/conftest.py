import os

# before JAX starts (mjmarl sets the same default; tests import jax first): XLA's
# CPU Eigen pool is off, as in mjmarl/__init__.py
if "xla_cpu_multi_thread_eigen" not in os.environ.get("XLA_FLAGS", ""):
    _flags = os.environ.get("XLA_FLAGS", "") + " --xla_cpu_multi_thread_eigen=false"
    os.environ["XLA_FLAGS"] = _flags.strip()

# XLA's LLVM backend unoptimised (-O0, no expensive passes) in the test processes
# and the children they start: the suite compiles far more than it runs
# (test_mjx + test_conformance on 2 cores, back to back: 301 s optimised, 211 s
# unoptimised; MJX's picking-4ag step compiles in 18 s instead of 25 s).  The
# results are the same: XLA's graph optimisations still run.  The MAPPO learning
# test trains in a child with a user's flags, MJMARL_TEST_OPTIMISED_XLA_FLAGS
# (tests/helpers.py: run_optimised).  MJMARL_TEST_FAST_COMPILE=off, or an
# optimisation level of your own in XLA_FLAGS, keeps the optimised backend.
os.environ.setdefault("MJMARL_TEST_OPTIMISED_XLA_FLAGS", os.environ["XLA_FLAGS"])
if (
    os.environ.get("MJMARL_TEST_FAST_COMPILE") != "off"
    and "xla_backend_optimization_level" not in os.environ["XLA_FLAGS"]
):
    os.environ["XLA_FLAGS"] += (
        " --xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true"
    )

# One persistent XLA compilation cache per test run, shared by the xdist workers
# and the subprocesses tests start (CLI, README snippets; they inherit the
# environment): the suite builds the same presets' envs in many tests and clears
# JAX's in-memory caches after each module (below), and an env's first step
# compiled for 4-6 s of a 2-core CI run against ~1 s from the cache.  The cache
# starts empty in every run, so every graph is still compiled once per run; a
# size limit turns on JAX's file lock, so two workers never read an entry half
# written.  MJMARL_TEST_JAX_CACHE=off compiles everything in every test.
_CACHE_VAR = "MJMARL_TEST_JAX_CACHE"
_OWN_CACHE = None  # the directory this process made (removed at the session's end)
if os.environ.get(_CACHE_VAR) != "off":
    if not os.environ.get(_CACHE_VAR):  # the first process of the run (xdist's controller)
        import tempfile

        _OWN_CACHE = os.environ[_CACHE_VAR] = tempfile.mkdtemp(prefix="mjmarl-test-jax-cache-")
    os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", os.environ[_CACHE_VAR])
    # (not the many tiny functions of the property tests: writing each of those
    # cost more than compiling it, 39 s instead of 30 s for two test files)
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.2")
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")
    os.environ.setdefault("JAX_COMPILATION_CACHE_MAX_SIZE", str(8 * 2**30))

import jax  # noqa: E402
import numpy as np  # noqa: E402

# mjmarl runs JAX's CPU computations inline (see mjmarl/__init__.py); JAX is
# imported first here, so set it the same way
jax.config.update("jax_cpu_enable_async_dispatch", False)
import pytest  # noqa: E402

import mjmarl  # noqa: E402


def presets():
    return mjmarl.list_tasks()


def camera_presets() -> list[str]:
    """Presets with agent cameras (dict observations with images, CPU backend only)."""
    from mjmarl.engine.registry import presets as table

    return sorted(n for n, p in table().items() if p.config.get("camera", "none") != "none")


def vector_presets() -> list[str]:
    """Presets without cameras (plain (N, D) observations)."""
    cams = set(camera_presets())
    return [p for p in presets() if p not in cams]


def state_obs(obs):
    """The "state" entry of a camera env's dict observations, else ``obs`` itself."""
    return obs["state"] if isinstance(obs, dict) else obs


def pytest_addoption(parser):
    parser.addoption(
        "--all-presets",
        action="store_true",
        help="run the per-preset MJX checks (golden trajectories) on every preset, "
        "not only on one preset per task (each compiles MJX's step, ~1 min on 2 cores)",
    )


#: the presets of the fast loop (``pytest -m "not slow"``): one per task, deaths
#: included; tests over every preset run the others as ``slow`` (CI runs all)
FAST_PRESETS = ("picking-4ag", "delivery-tiny-2ag", "coverage-16ag-hazards")


def preset_params(names=None):
    """``names`` (default: every preset) as pytest params, those outside
    :data:`FAST_PRESETS` marked slow."""
    return [
        pytest.param(n, marks=() if n in FAST_PRESETS else pytest.mark.slow)
        for n in (presets() if names is None else names)
    ]


@pytest.fixture(params=preset_params())
def preset(request):
    return request.param


def random_actions(env, rng, n=None):
    """Uniform random actions in the batched env's action box (B, N, A)."""
    lo = np.broadcast_to(env.action_space.low, env.action_shape)
    hi = np.broadcast_to(env.action_space.high, env.action_shape)
    return rng.uniform(lo, hi).astype(np.float32)


def key(seed=0):
    return jax.random.PRNGKey(seed)


_ENVS = {}


def cached_batch(preset, num_envs=1, **overrides):
    """A BatchEnv shared between tests (it is stateless: every step is a pure function)."""
    k = (preset, num_envs, tuple(sorted(overrides.items())))
    if k not in _ENVS:
        _ENVS[k] = mjmarl.make_batch(preset, num_envs, **overrides)
    return _ENVS[k]


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_code():
    """After each test module, drop its cached envs and JAX's compiled code.

    One process compiles hundreds of jitted functions over the suite (every
    preset, both backends); keeping them all alive grew the process by GBs and
    once crashed XLA's CPU compiler late in a full run.
    """
    yield
    _ENVS.clear()
    jax.clear_caches()


def pytest_sessionfinish(session, exitstatus):
    if _OWN_CACHE is not None:
        import shutil

        shutil.rmtree(_OWN_CACHE, ignore_errors=True)

import os

# before JAX starts (mjmarl sets the same default; tests import jax first): XLA's
# CPU Eigen pool is off, as in mjmarl/__init__.py
if "xla_cpu_multi_thread_eigen" not in os.environ.get("XLA_FLAGS", ""):
    _flags = os.environ.get("XLA_FLAGS", "") + " --xla_cpu_multi_thread_eigen=false"
    os.environ["XLA_FLAGS"] = _flags.strip()

import jax  # noqa: E402
import numpy as np  # noqa: E402

# mjmarl runs JAX's CPU computations inline (see mjmarl/__init__.py); JAX is
# imported first here, so set it the same way
jax.config.update("jax_cpu_enable_async_dispatch", False)
import pytest  # noqa: E402

import mjmarl  # noqa: E402


def presets():
    return mjmarl.list_tasks()


@pytest.fixture(params=presets())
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

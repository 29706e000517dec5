"""A clear error instead of a hang: envs built in a process forked after JAX started.

JAX runs thread pools; a process forked from one that started JAX inherits its
locks but not its threads, and its first JAX computation can wait forever.
``multiprocessing``'s default start method on Linux before Python 3.14 is
``fork``, so a vector env that sends copies of an env to worker processes
(SuperSuit's ``concat_vec_envs_v1(..., num_cpus=2)``) would hang in each worker.
:func:`check_not_forked` (called when an env is built) raises instead, naming the
fix: the ``forkserver`` or ``spawn`` start method, whose workers start fresh.
"""

from __future__ import annotations

import os
import sys

_forked_after_jax = False


def jax_started() -> bool:
    """Whether this process has started JAX's backends (importing JAX alone does not)."""
    if "jax" not in sys.modules:
        return False
    try:
        from jax._src.xla_bridge import backends_are_initialized
    except ImportError:  # a JAX without it: assume it started
        return True
    return backends_are_initialized()


def _after_fork_in_child() -> None:
    global _forked_after_jax
    _forked_after_jax = _forked_after_jax or jax_started()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_after_fork_in_child)


def check_not_forked(what: str = "an mjmarl env") -> None:
    """RuntimeError if this process was forked from one that had started JAX."""
    if _forked_after_jax:
        raise RuntimeError(
            f"{what} cannot be built in a process forked after JAX started (JAX is "
            "multithreaded; the fork's first JAX call would hang).  Start worker processes "
            "with 'forkserver' or 'spawn': multiprocessing.set_start_method('forkserver') "
            "at the top of your script's `if __name__ == '__main__':` block (SuperSuit's "
            "num_cpus > 0 uses the default method; SB3's SubprocVecEnv uses forkserver)."
        )

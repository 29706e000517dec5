"""What every trainer shares: the evaluation seed and the versions a run records."""

from __future__ import annotations

import importlib
import platform

#: the evaluation episodes of a run with seed ``s`` are those of ``reset(seed_key(s + 10_000))``,
#: apart from every training seed's episodes
EVAL_SEED_OFFSET = 10_000


def eval_seed(seed: int) -> int:
    """The env seed of a run's evaluations (periodic and final)."""
    return seed + EVAL_SEED_OFFSET


def versions(*packages: str) -> dict[str, str]:
    """Versions of mjmarl, MuJoCo and JAX, and of ``packages`` (``"python"``: the interpreter).

    Written into checkpoints and ``summary.json`` so that a run says what made it."""
    import jax
    import mujoco

    from mjmarl import __version__

    out = {"mjmarl": __version__, "mujoco": mujoco.__version__, "jax": jax.__version__}
    for name in packages:
        if name == "python":
            out[name] = platform.python_version()
        else:
            out[name] = importlib.import_module(name).__version__
    return out

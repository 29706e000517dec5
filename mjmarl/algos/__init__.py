"""Training algorithms behind ``mjmarl train PRESET --algo ALGO``.

- ``sb3-ppo``: shared-parameter PPO with Stable-Baselines3 (:mod:`.sb3_ppo`, torch);
- ``mappo`` / ``ippo``: JAX PPO with a shared actor and a centralised
  (MAPPO) or local (IPPO) critic (:mod:`.mappo`; pieces in :mod:`.networks`,
  :mod:`.gae`, :mod:`.losses`, :mod:`.normalize`, :mod:`.checkpoint`).

Each algorithm module is imported only when it is used, so torch and SB3 stay
optional for the JAX trainers and vice versa.
"""

from __future__ import annotations

ALGOS = ("sb3-ppo", "mappo", "ippo")


def _algo_from_argv(algo: str, argv: list[str]) -> tuple[str, list[str]]:
    """``--algo X`` / ``--algo=X`` inside ``argv`` (after the preset) wins over ``algo``.

    The CLI's parser leaves everything after the preset to the algorithm, so
    ``mjmarl train P --algo ippo`` arrives here with ``--algo ippo`` in ``argv``.
    """
    rest, i = [], 0
    while i < len(argv):
        a = argv[i]
        if a == "--algo" and i + 1 < len(argv):
            algo = argv[i + 1]
            i += 2
            continue
        if a.startswith("--algo="):
            algo = a.split("=", 1)[1]
        else:
            rest.append(a)
        i += 1
    return algo, rest


def train_main(algo: str, preset: str, argv: list[str]) -> int:
    """Run ``mjmarl train PRESET --algo ALGO [argv...]``; returns the exit code.

    Unknown algorithms and options raise ValueError (the CLI prints it).
    """
    algo, argv = _algo_from_argv(algo, list(argv))
    if algo == "sb3-ppo":
        from .sb3_ppo import main

        return main(preset, argv)
    if algo in ("mappo", "ippo"):
        from .mappo import main

        return main(preset, argv, algo=algo)
    from ..config import suggest

    raise ValueError(f"unknown algorithm {algo!r}; choose one of {ALGOS}.{suggest(algo, ALGOS)}")

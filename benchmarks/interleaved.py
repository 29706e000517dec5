"""PettingZoo (B = 1) agent-steps/s of presets and of LBF / RWARE, measured in turns.

``python benchmarks/peers.py`` measures every preset first and the peer rows last, minutes
apart; on a machine whose speed drifts (the 2-core CI machines change by up to 2x
between minutes) its "x LBF" ratios then compare different machine phases.  This
script measures each preset and each peer for ``--seconds`` in turn, ``--rounds``
times, with ``mjmarl bench``'s own loops (``bench.pettingzoo_stepper``,
``peers.gym_peer_stepper``), and
reports each round's ratios and their median::

    python benchmarks/interleaved.py delivery-tiny-2ag picking-2ag-easy \\
        --peer Foraging-15x15-4p-4f-v3 --peer rware-small-2ag-v2 --out results.json

Needs the ``bench`` extra (lbforaging, rware).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from peers import gym_peer_stepper  # benchmarks/peers.py, beside this script

import mjmarl
from mjmarl.tools.bench import finish_doc, pettingzoo_stepper, run_meta, timed_turns


def _rate(step, seconds: float) -> float:
    """Agent-steps/s of ``step()`` (which returns the agent-steps it took) over
    one turn of ``seconds`` (``mjmarl bench``'s timing loop)."""
    return timed_turns({"loop": step}, 1, seconds, turn_seconds=seconds)["loop"]


class OursLoop:
    """The PettingZoo env of ``preset``, stepped by ``mjmarl bench``'s loop."""

    def __init__(self, preset: str):
        self.env = mjmarl.parallel_env(preset)
        self.env.core.warmup()
        self.env.reset(seed=0)
        self.step = pettingzoo_stepper(self.env)
        self.run(0.2)

    def run(self, seconds: float) -> float:
        return _rate(self.step, seconds)


class GymPeerLoop:
    """A gymnasium peer (LBF, RWARE), stepped by ``benchmarks/peers.py``'s loop."""

    def __init__(self, env_id: str):
        import importlib

        # importing the peer's package registers its ids
        importlib.import_module("lbforaging" if env_id.startswith("Foraging") else "rware")
        self.step = gym_peer_stepper(env_id)
        self.run(0.2)

    def run(self, seconds: float) -> float:
        return _rate(self.step, seconds)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("presets", nargs="+")
    p.add_argument("--peer", action="append", required=True, help="gymnasium id (repeatable)")
    p.add_argument("--rounds", type=int, default=10)
    p.add_argument("--seconds", type=float, default=1.0, help="per loop and round")
    p.add_argument("--out", required=True, help="JSON file to write")
    args = p.parse_args(argv)
    if args.rounds < 1 or args.seconds <= 0:
        p.error("--rounds must be >= 1 and --seconds > 0")
    t0 = time.perf_counter()
    loops = {name: OursLoop(name) for name in args.presets}
    loops.update({name: GymPeerLoop(name) for name in args.peer})
    rates: dict[str, list[float]] = {name: [] for name in loops}
    for r in range(args.rounds):
        for name, loop in loops.items():
            rates[name].append(loop.run(args.seconds))
        print(f"# round {r + 1}: " + ", ".join(f"{k} {v[-1]:.0f}" for k, v in rates.items()))
    ratios = {
        f"{ours} / {peer}": [a / b for a, b in zip(rates[ours], rates[peer], strict=True)]
        for ours in args.presets
        for peer in args.peer
    }
    for k, v in ratios.items():
        print(f"{k}: median {np.median(v):.3f} (rounds {min(v):.3f} .. {max(v):.3f})")
    doc = {
        "meta": run_meta(),
        "command": "python benchmarks/interleaved.py "
        + " ".join(
            args.presets
            + [f"--peer {x}" for x in args.peer]
            + [f"--rounds {args.rounds}", f"--seconds {args.seconds}"]
        ),
        "agent_steps_per_s": rates,
        "median_agent_steps_per_s": {k: float(np.median(v)) for k, v in rates.items()},
        "ratios": ratios,
        "median_ratios": {k: float(np.median(v)) for k, v in ratios.items()},
        "skipped": [],
    }
    return finish_doc(doc, args.out, t0)


if __name__ == "__main__":
    raise SystemExit(main())

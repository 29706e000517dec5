"""``mjmarl bench`` of two source trees in alternating turns: did a change slow a preset?

Each round runs the benchmark once per tree, in a fresh process whose
``PYTHONPATH`` is that tree (so each imports its own ``mjmarl``), in the order A,
B, B, A, A, B, ... so that a machine whose speed drifts between minutes touches
both alike; it reports every round's ratio B / A per row (preset, path, B) and
their median::

    git worktree add /tmp/before <commit>
    python benchmarks/ab_trees.py /tmp/before . --rounds 3 --out ab.json -- \\
        picking-4ag delivery-tiny-2ag --num-envs 1024 --min-seconds 2

Everything after ``--`` is passed to the benchmark.  A tree with
``benchmarks/peers.py`` is run through it when ``--peers`` is given (its
``peer_ratios`` then compare each tree with LBF / RWARE in the same turns), a tree
without it through ``mjmarl bench --peers``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np


def bench_once(tree: Path, bench_args: list[str], peers: bool) -> list[dict]:
    """The JSON rows of one benchmark run of ``tree``."""
    if peers and (tree / "benchmarks" / "peers.py").exists():
        cmd = [sys.executable, str(tree / "benchmarks" / "peers.py"), *bench_args, "--json"]
    else:
        extra = ["--peers"] if peers else []
        # the CLI's module in that tree (mjmarl/cli.py before the redesign of issue 33)
        new_layout = (tree / "mjmarl" / "tools" / "cli.py").exists()
        cli = "mjmarl.tools.cli" if new_layout else "mjmarl.cli"
        cmd = [sys.executable, "-m", cli, "bench", *bench_args, *extra, "--json"]
    env = {**os.environ, "PYTHONPATH": str(tree)}
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True, cwd=tree)
    return json.loads(out.stdout)


def _key(row: dict) -> str:
    return f"{row['preset']} {row['backend']} {row['path']} B={row['num_envs']}"


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    own, bench_args = (
        (argv[: argv.index("--")], argv[argv.index("--") + 1 :]) if "--" in argv else (argv, [])
    )
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("tree_a", type=Path, help="the 'before' source tree")
    p.add_argument("tree_b", type=Path, help="the 'after' source tree")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--peers", action="store_true", help="with LBF / RWARE / MPE2 / VMAS")
    p.add_argument("--out", required=True, help="JSON file to write")
    args = p.parse_args(own)
    from mjmarl.tools.bench import finish_doc, run_meta

    t0 = time.perf_counter()
    runs: dict[str, list[list[dict]]] = {"a": [], "b": []}
    for r in range(args.rounds):
        order = ("a", "b") if r % 2 == 0 else ("b", "a")
        for which in order:
            tree = args.tree_a if which == "a" else args.tree_b
            runs[which].append(bench_once(tree.resolve(), bench_args, args.peers))
            print(
                f"# round {r + 1} tree {which} done ({time.perf_counter() - t0:.0f} s)", flush=True
            )
    ratios: dict[str, list[float]] = {}
    # ours / peer in the same turns, per tree and round: {row: {peer: {"a": [...], "b": [...]}}}
    peer_ratios: dict[str, dict[str, dict[str, list[float]]]] = {}
    for which in ("a", "b"):
        for rows in runs[which]:
            for row in rows:
                for peer, v in (row.get("peer_ratios") or {}).items():
                    per = peer_ratios.setdefault(_key(row), {}).setdefault(peer, {"a": [], "b": []})
                    per[which].append(v)
    for ra, rb in zip(runs["a"], runs["b"], strict=True):
        by_a = {_key(x): x for x in ra}
        for row in rb:
            k = _key(row)
            if k in by_a and by_a[k]["agent_steps_per_s"]:
                a = by_a[k]["agent_steps_per_s"]
                ratios.setdefault(k, []).append(row["agent_steps_per_s"] / a)
    summary = {k: float(np.median(v)) for k, v in ratios.items()}
    for k, v in ratios.items():
        print(f"{k:<48} B/A median {np.median(v):.3f} (rounds {min(v):.3f} .. {max(v):.3f})")
    doc = {
        "meta": run_meta(),
        "command": "python benchmarks/ab_trees.py " + " ".join(argv),
        "tree_a": str(args.tree_a),
        "tree_b": str(args.tree_b),
        "runs": runs,
        "ratios_b_over_a": ratios,
        "peer_ratios": peer_ratios,
        "median_ratio_b_over_a": summary,
        "skipped": [],
    }
    return finish_doc(doc, args.out, t0)


if __name__ == "__main__":
    raise SystemExit(main())

"""Allocation solvers on random instances: value / optimum and solve time.

Run ``python benchmarks/allocation.py`` (about 1.5 minutes on a 2-core CPU).  For every
instance family, size and solver it reports value / optimum (the optimum is
``milp``'s), the fraction of LP relaxations that were already integral and the
solve time, and writes ``benchmarks/results/allocation.json`` and
``benchmarks/results/allocation.md`` (each written to a temporary file, then
renamed into place).

Families (A agents x T tasks, seeded per family, size and instance):

* ``one-to-one``: capacity 1, no requirement, utility ~ U(0, 1).
* ``capacity``: capacity 1-3, no requirement; utility = task value ~ U(0, 1) plus
  noise ~ U(0, 0.5), so agents compete for the good tasks.
* ``count``: capacity 1-4, a task needs 0..capacity agents, utility ~ U(-0.5, 1).
* ``level``: agent levels 1-3, a task needs summed level 1-6 with capacity 2-4,
  utility ~ U(-0.25, 1).
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import platform
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import scipy

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mjmarl.baselines.allocation import METHODS, solve  # noqa: E402
from mjmarl.util.atomic import write_json, write_text  # noqa: E402

FAMILIES = ("one-to-one", "capacity", "count", "level")
DEFAULT_SIZES = ("4x4", "8x8", "16x16", "32x32", "64x64")
RESULTS = Path(__file__).resolve().parent / "results"


def instance(family: str, n_agents: int, n_tasks: int, rng: np.random.Generator) -> dict:
    """Keyword arguments of ``solve`` for one random instance."""
    if family == "one-to-one":
        return {"utility": rng.uniform(0, 1, (n_agents, n_tasks))}
    if family == "capacity":
        value = rng.uniform(0, 1, n_tasks)
        utility = value[None, :] + rng.uniform(0, 0.5, (n_agents, n_tasks))
        return {"utility": utility, "capacity": rng.integers(1, 4, n_tasks)}
    if family == "count":
        cap = rng.integers(1, 5, n_tasks)
        return {
            "utility": rng.uniform(-0.5, 1, (n_agents, n_tasks)),
            "capacity": cap,
            "requirement": rng.integers(0, cap + 1),
        }
    if family == "level":
        return {
            "utility": rng.uniform(-0.25, 1, (n_agents, n_tasks)),
            "capacity": rng.integers(2, 5, n_tasks),
            "levels": rng.integers(1, 4, n_agents).astype(float),
            "requirement": rng.integers(1, 7, n_tasks),
        }
    raise ValueError(f"unknown family {family!r}")


def applicable(method: str, family: str) -> bool:
    return method != "hungarian" or family == "one-to-one"


def stats(ratio: list[float], times: list[float], integral: list[float]) -> dict[str, Any]:
    r, t = np.array(ratio), np.array(times)
    return {
        "instances": int(r.size),
        "ratio_mean": float(r.mean()),
        "ratio_min": float(r.min()),
        "ratio_p5": float(np.percentile(r, 5)),
        "lp_integral_frac": float(np.mean(integral)) if integral else None,
        "time_mean_ms": float(t.mean() * 1e3),
        "time_max_ms": float(t.max() * 1e3),
    }


def run(instances: int, sizes: list[tuple[int, int]], seed: int) -> dict[str, Any]:
    """Per (family, size, method) rows, per (family, method) summaries over all sizes."""
    for method in METHODS:  # warm-up: scipy's first calls import and set up more
        solve(np.eye(3), method=method)
    samples: dict[tuple[str, str, str], dict[str, list[float]]] = {}
    rows, not_optimal = [], 0
    for f_index, family in enumerate(FAMILIES):
        for n_agents, n_tasks in sizes:
            size = f"{n_agents}x{n_tasks}"
            for i in range(instances):
                rng = np.random.default_rng([seed, f_index, n_agents, n_tasks, i])
                kwargs = instance(family, n_agents, n_tasks, rng)
                best = solve(**kwargs, method="milp")
                not_optimal += not best.optimal
                for method in METHODS:
                    if not applicable(method, family):
                        continue
                    alloc = best if method == "milp" else solve(**kwargs, method=method)
                    if best.value > 0:
                        ratio = alloc.value / best.value
                    else:
                        ratio = 1.0 if alloc.value >= best.value else 0.0
                    s = samples.setdefault((family, size, method), defaultdict(list))
                    s["ratio"].append(ratio)
                    s["time"].append(alloc.solve_time_s)
                    if method == "lp":
                        s["integral"].append(float(alloc.lp_integral))
            for method in METHODS:
                s = samples.get((family, size, method))
                if s is None:
                    continue
                row = {"family": family, "size": size, "method": method}
                row |= stats(s["ratio"], s["time"], s["integral"])
                rows.append(row)
                print(
                    f"{family:>10} {size:>5} {method:>9}  ratio mean {row['ratio_mean']:.4f} "
                    f"min {row['ratio_min']:.4f}  time mean {row['time_mean_ms']:7.2f} ms "
                    f"max {row['time_max_ms']:7.2f} ms",
                    flush=True,
                )
    summary = []
    for family in FAMILIES:
        for method in METHODS:
            keys = [k for k in samples if k[0] == family and k[2] == method]
            if not keys:
                continue
            pooled = {f: sum((samples[k][f] for k in keys), []) for f in ("ratio", "time")}
            integral = sum((samples[k]["integral"] for k in keys), [])
            row = {"family": family, "method": method}
            row |= stats(pooled["ratio"], pooled["time"], integral)
            by_size = {k[1]: float(np.mean(samples[k]["time"]) * 1e3) for k in keys}
            row["time_mean_ms_by_size"] = by_size
            summary.append(row)
    return {"rows": rows, "summary": summary, "milp_not_optimal": not_optimal}


def markdown(meta: dict[str, Any], result: dict[str, Any]) -> str:
    sizes = meta["sizes"]
    lines = [
        "# Allocation solvers: value / optimum and solve time",
        "",
        f"Produced by `python benchmarks/allocation.py --instances {meta['instances']}` on "
        f"{meta['date']}, {meta['machine']} (load average {meta['load_average']} before the "
        f"run: the machine was shared, so times are indicative).  {meta['instances']} random "
        f"instances per family and size; the optimum is `milp`'s "
        f"({result['milp_not_optimal']} of its solves stopped before proving optimality).  "
        "Value / optimum: mean, worst case and 5th percentile; `LP integral`: the fraction "
        "of LP relaxations already 0/1; times are wall-clock per `solve` call, validation "
        "included.  `hungarian` only applies to the one-to-one family.",
        "",
        "## Summary over all sizes",
        "",
        "| family | method | value/opt mean | worst | p5 | LP integral | "
        + " | ".join(f"ms {s}" for s in sizes)
        + " |",
        "| --- | --- | ---: | ---: | ---: | ---: | " + " | ".join("---:" for _ in sizes) + " |",
    ]
    for r in result["summary"]:
        times = " | ".join(f"{r['time_mean_ms_by_size'][s]:.2f}" for s in sizes)
        lines.append(
            f"| {r['family']} | {r['method']} | {r['ratio_mean']:.4f} | {r['ratio_min']:.4f} "
            f"| {r['ratio_p5']:.4f} | {fmt(r['lp_integral_frac'])} | {times} |"
        )
    lines += [
        "",
        "## Per size",
        "",
        "| family | A x T | method | value/opt mean | worst | p5 | LP integral "
        "| time mean (ms) | time max (ms) |",
        "| --- | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in result["rows"]:
        lines.append(
            f"| {r['family']} | {r['size']} | {r['method']} "
            f"| {r['ratio_mean']:.4f} | {r['ratio_min']:.4f} | {r['ratio_p5']:.4f} "
            f"| {fmt(r['lp_integral_frac'])} | {r['time_mean_ms']:.2f} | {r['time_max_ms']:.2f} |"
        )
    return "\n".join(lines) + "\n"


def fmt(value: float | None) -> str:
    return "" if value is None else f"{value:.2f}"


def parse_size(text: str) -> tuple[int, int]:
    try:
        a, t = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must look like 16x16, got {text!r}") from None
    if a < 1 or t < 1:
        raise argparse.ArgumentTypeError(f"size must be positive, got {text!r}")
    return a, t


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--instances", type=int, default=50, help="instances per family and size")
    parser.add_argument(
        "--sizes",
        nargs="+",
        type=parse_size,
        default=[parse_size(s) for s in DEFAULT_SIZES],
        help=f"AxT sizes (default: {' '.join(DEFAULT_SIZES)})",
    )
    parser.add_argument("--seed", type=int, default=0, help="base seed of the instances")
    parser.add_argument(
        "--out", type=Path, default=RESULTS / "allocation.json", help="JSON path (.md beside it)"
    )
    args = parser.parse_args(argv)
    if args.instances < 1:
        parser.error("--instances must be >= 1")

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    result = run(args.instances, args.sizes, args.seed)
    meta = {
        "date": dt.date.today().isoformat(),
        "machine": f"{platform.machine()} CPU, {os.cpu_count()} cores, no GPU",
        "load_average": round(load, 2),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "instances": args.instances,
        "sizes": [f"{a}x{t}" for a, t in args.sizes],
        "seed": args.seed,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_json(args.out, {"meta": meta, **result}, indent=2)
    write_text(args.out.with_suffix(".md"), markdown(meta, result))
    print(f"wrote {args.out} and {args.out.with_suffix('.md')}")


if __name__ == "__main__":
    main()

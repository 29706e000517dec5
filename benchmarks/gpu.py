"""GPU benchmark: mjmarl on MJX and on MuJoCo Warp vs their raw physics, and VMAS on
the same card, in one run.

    python benchmarks/gpu.py --out results.json --budget-s 500 --backends warp,mjx \
        --native --plan picking-4ag:1024,4096,16384,65536 coverage-64ag:1024,4096 \
        --vmas 1024,4096

Each plan item is ``PRESET:B1,B2,...``, measured on each of ``--backends`` in
turn (same preset and B one after the other).  Rows are
:class:`mjmarl.tools.bench.Row` dicts (``mjmarl bench --backend mjx|warp``
semantics: a ``lax.scan`` rollout of ``--steps`` control steps per call, random
actions on the device, vs the same scene's raw ``vmap(step)`` rollout of that
backend's physics; ``--native`` adds, on warp rows, MuJoCo Warp's own CUDA-graph
loop of the scene without JAX, ``raw_native_agent_steps_per_s``).  Results are
written after every row, atomically, so a run stopped at its time limit keeps
what it measured; the file records the card, the date and the package versions.
Work that would start after ``--budget-s`` seconds is skipped and listed as such.

    python benchmarks/gpu.py --table benchmarks/results/gpu-*.json

prints the rows of result files as one Markdown table (for the README).  The
peak memory of a row is the process's peak so far (JAX cannot reset it): a row
that did not raise it is printed as ``<= N``, an upper bound.
"""

from __future__ import annotations

import argparse
import json
import sys
import time


def table(paths) -> str:
    """Markdown table of the rows of result files: ours vs raw MJX, then VMAS."""
    head = (
        "| scene | backend | B | agent-steps/s | raw physics agent-steps/s | ours / raw | "
        "native Warp agent-steps/s | ours / native | first compile s | peak GPU MiB | card |\n"
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |\n"
    )

    def num(r, key, fmt):
        v = r.get(key)
        return "-" if v is None else format(v, fmt)

    lines = []
    for path in paths:
        doc = json.loads(open(path).read())
        if any("backend" not in r for r in doc["rows"]):  # gpu_profile.py's variants
            print(f"{path}: not a gpu.py result (no backend per row), left out", file=sys.stderr)
            continue
        high = 0.0  # the process's peak so far: a row that did not raise it is bounded by it
        # a run with --set KEY=VALUE is not the scene as shipped: say so in its rows
        sets = " ".join(f"`{k}={v}`" for k, v in (doc.get("overrides") or {}).items())
        for r in doc["rows"]:
            name = r["preset"] if r["backend"] != "vmas" else f"VMAS {r['preset']}"
            if sets and r["backend"] != "vmas":
                name += f" ({sets})"
            peak = r.get("peak_gpu_mem_mb")
            mem = num(r, "peak_gpu_mem_mb", ",.0f")
            if peak is not None:
                mem = f"<= {peak:,.0f}" if peak <= high else mem
                high = max(high, peak)
            native = r.get("raw_native_agent_steps_per_s")
            lines.append(
                f"| {name} | {r['backend']} | {r['num_envs']:,} | {r['agent_steps_per_s']:,.0f} "
                f"| {num(r, 'raw_agent_steps_per_s', ',.0f')} | {num(r, 'ratio', '.2f')} "
                f"| {num(r, 'raw_native_agent_steps_per_s', ',.0f')} "
                f"| {'-' if not native else format(r['agent_steps_per_s'] / native, '.2f')} "
                f"| {num(r, 'compile_s', '.1f')} | {mem} | {r.get('device') or '-'} |"
            )
    return head + "\n".join(lines) + "\n"


def device_used() -> dict:
    """``{"device_used_mb": N}``: the card's memory in use now, as nvidia-smi counts it
    (XLA's pool and Warp's own buffers, e.g. its staged graphs, which JAX's peak
    does not see; with XLA_PYTHON_CLIENT_PREALLOCATE=false XLA's pool is what it
    grew to), or ``{}`` without a CUDA device."""
    try:
        import warp

        dev = warp.get_device("cuda:0")
    except Exception:
        return {}
    return {"device_used_mb": (dev.total_memory - dev.free_memory) / 2**20}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--table", nargs="+", metavar="JSON", help="print these results as Markdown")
    p.add_argument("--plan", nargs="+", help="PRESET:B1,B2,... items (with --out)")
    p.add_argument("--backends", default="mjx", help="comma separated: mjx, warp")
    p.add_argument("--native", action="store_true", help="warp rows: also MuJoCo Warp's own loop")
    p.add_argument("--vmas", default="", help="B values for VMAS (comma separated); empty: none")
    p.add_argument("--steps", type=int, default=50, help="control steps per rollout call")
    p.add_argument("--min-seconds", type=float, default=1.0, help="timing window per row")
    p.add_argument("--budget-s", type=float, default=480.0, help="start no work after this")
    p.add_argument("--out", help="JSON file to write")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = p.parse_args(argv)
    if args.table:
        print(table(args.table), end="")
        return 0
    if not (args.plan or args.vmas) or not args.out:
        p.error("a benchmark run needs --plan and/or --vmas, and --out (or --table)")

    from mjmarl.config import parse_overrides
    from mjmarl.tools import bench
    from mjmarl.util.atomic import write_json

    overrides = parse_overrides(args.set)
    backends = [b for b in args.backends.split(",") if b]
    if "warp" in backends:
        import warp

        warp.config.quiet = True  # no line per kernel module loaded
    t0 = time.perf_counter()
    doc = {
        "meta": bench.run_meta(),
        "overrides": overrides,
        "rows": [],
        "skipped": [],
        "errors": [],
    }
    print(json.dumps(doc["meta"]), flush=True)
    print(bench.HEADER, flush=True)

    def over_budget(what: str) -> bool:
        if time.perf_counter() - t0 > args.budget_s:
            doc["skipped"].append(what)
            return True
        return False

    for item in args.plan or []:
        preset, _, bs = item.partition(":")
        for B in [int(b) for b in bs.split(",") if b]:
            for backend in backends:
                if over_budget(f"{preset} {backend} B={B}"):
                    continue
                native = args.native and backend == "warp"
                try:
                    row = bench.bench_device(
                        preset, B, args.steps, args.min_seconds, backend, native, **overrides
                    )
                except Exception as e:  # e.g. out of memory: record it, go on
                    msg = f"{preset} {backend} B={B}: {type(e).__name__}: {str(e)[:400]}"
                    print("#", msg, flush=True)
                    doc["errors"].append(msg)
                    continue
                doc["rows"].append({**row.as_dict(), **device_used()})
                print(bench.format_row(row), flush=True)
                if row.raw_native_agent_steps_per_s:
                    print(f"#   native MuJoCo Warp: {row.raw_native_agent_steps_per_s:,.0f}")
                write_json(args.out, doc)
    if args.vmas and not over_budget("vmas"):
        vb = [int(b) for b in args.vmas.split(",") if b]
        from peers import bench_vmas_gpu  # benchmarks/peers.py, beside this script

        for row in bench_vmas_gpu(vb, args.steps, args.min_seconds, log=print):
            doc["rows"].append(row.as_dict())
        write_json(args.out, doc)
    return bench.finish_doc(doc, args.out, t0)


if __name__ == "__main__":
    sys.exit(main())

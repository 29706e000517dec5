"""Where the time of an MJX step goes: physics ablations, XLA cost analysis, a device trace.

    python benchmarks/gpu_profile.py --out profile.json --plan picking-4ag:65536 \
        delivery-medium-8ag:16384 --trace-dir /tmp/trace

For each ``PRESET:B`` it times the scene's raw ``vmap(mjx.step)`` rollout (as
``mjmarl bench --backend mjx`` does for its ``raw`` column) in variants that each
remove or cheapen one part of the physics:

==================  ==========================================================
``default``         the preset as shipped
``1 substep``       one mjx.step per control step instead of ``substeps``
``no contacts``     ``opt.disableflags |= mjDSBL_CONTACT``: no collision, no
                    contact constraints (what contacts cost)
``no constraints``  ``mjDSBL_CONSTRAINT``: no constraint solver at all
``solver 1+1``      ``opt.iterations = opt.ls_iterations = 1``
``CG``              the conjugate-gradient solver instead of Newton
``no caps``         the preset rebuilt without the MJX contact caps
==================  ==========================================================

Every row reports agent-steps/s per *physics substep* (control-step rate x
substeps), so rows compare at equal physics work, the contact/constraint
buffer sizes and the peak GPU memory so far.  The ``default`` and ``no
contacts`` rows add XLA's cost analysis (flops and bytes accessed per env per
substep) of one un-looped ``vmap(mjx.step)``, as XLA counts a while loop's body
once.  The document also holds the memory-bandwidth and matmul ceilings measured
on the same card (METHOD.md's "two numbers").  With ``--trace-dir`` the default
variant is traced with ``jax.profiler`` and the device time is summed per MJX
named scope (``forward/solve``, ``forward/fwd_position``, ...) and source file,
read from the stack-frame tables of the compiled HLO.  Results are written
atomically after every row.
"""

from __future__ import annotations

import argparse
import copy
import glob
import json
import os
import re
import sys
import time
from collections import defaultdict


def ceilings(min_seconds: float) -> dict:
    """Measured device-memory bandwidth (GB/s, read + write) and f32 matmul rate (TFLOP/s)."""
    import jax
    import jax.numpy as jnp

    from mjmarl.tools.bench import timed_calls

    n = 1 << 28  # 1 GiB of float32
    big = {"x": jax.random.normal(jax.random.PRNGKey(0), (n,), jnp.float32)}
    scale = jax.jit(lambda v: v * 1.0001)
    bw = timed_calls(lambda: scale(big["x"]), min_seconds) * 2 * 4 * n / 1e9
    del big["x"]
    k = 8192
    a = jax.random.normal(jax.random.PRNGKey(1), (k, k), jnp.float32)
    out = {"copy_GBps": bw}
    for prec in ("default", "highest"):
        mm = jax.jit(lambda a, p=prec: jnp.matmul(a, a, precision=p))
        rate = timed_calls(lambda f=mm: f(a), min_seconds)
        out[f"matmul_{prec}_TFLOPs"] = rate * 2 * k**3 / 1e12
    return out


def _variants(task_model, substeps):
    import mujoco

    def opt(fn):
        m = copy.copy(task_model)
        fn(m.opt)
        return m

    dis = mujoco.mjtDisableBit
    yield "default", None, substeps, {}
    yield "1 substep", None, 1, {}
    yield (
        "no contacts",
        opt(lambda o: setattr(o, "disableflags", o.disableflags | dis.mjDSBL_CONTACT)),
        substeps,
        {},
    )
    yield (
        "no constraints",
        opt(lambda o: setattr(o, "disableflags", o.disableflags | dis.mjDSBL_CONSTRAINT)),
        substeps,
        {},
    )
    yield (
        "solver 1+1",
        opt(lambda o: (setattr(o, "iterations", 1), setattr(o, "ls_iterations", 1))),
        substeps,
        {},
    )
    yield "CG", opt(lambda o: setattr(o, "solver", mujoco.mjtSolver.mjSOL_CG)), substeps, {}
    yield "no caps", None, substeps, {"mjx_max_geom_pairs": -1, "mjx_max_contacts": -1}


def _cost(compiled, per: int) -> dict:
    """XLA's flops and bytes accessed of ``compiled``, divided by ``per``, as row fields."""
    try:
        c = compiled.cost_analysis()
        c = c[0] if isinstance(c, (list, tuple)) else c
        keys = ("flops", "bytes accessed")
        return {f"{k} per env-substep": float(v) / per for k, v in c.items() if k in keys}
    except Exception as e:  # cost analysis is optional in some XLA builds: keep the timing
        return {"cost_error": f"{type(e).__name__}: {e}"[:200]}


_WRAPPERS = re.compile(
    r"^(while|body|cond|vmap|closed_call|jit|pjit|scan|checkpoint|remat|_nvmap|named_scope|"
    r"jvp|transpose|custom_jvp_call|custom_vjp_call)\b"
)
_COMPUTATION = re.compile(r"^(?:ENTRY )?%?([\w.\-]+) \(.*\{\s*$")
_INSTR = re.compile(r"^\s*(?:ROOT )?%?([\w.\-]+) = (.*)$")


def _scope(op_name: str) -> str:
    """The MJX named scope of an op (``forward/solve``, ``forward/fwd_position``...)."""
    c = op_name.split("/")
    if "step" not in c:
        return "(outside mjx.step)"
    kept = [x for x in c[c.index("step") + 1 : -1] if not _WRAPPERS.match(x)]
    return "/".join(kept[:2]) or "step"


def _hlo_sources(hlo: str) -> dict[str, str]:
    """HLO instruction name -> ``scope:file`` (MJX named scope, innermost MJX source file).

    Reads the module's ``FileNames``/``FileLocations``/``StackFrames`` tables
    (``stack_frame_id`` metadata); a fusion without metadata takes its fused
    computation's root's.
    """
    files, locs, frames = {}, {}, {}
    section = None
    for line in hlo.splitlines():
        if line in ("FileNames", "FunctionNames", "FileLocations", "StackFrames"):
            section = line
            continue
        if section and (line.startswith("%") or line.startswith("HloModule") or not line):
            section = None
        if section == "FileNames":
            i, name = line.split(" ", 1)
            files[int(i)] = name.strip('"')
        elif section == "FileLocations":
            m = re.match(r"(\d+) \{file_name_id=(\d+)", line)
            if m:
                locs[int(m.group(1))] = int(m.group(2))
        elif section == "StackFrames":
            m = re.match(r"(\d+) \{file_location_id=(\d+) parent_frame_id=(\d+)", line)
            if m:
                frames[int(m.group(1))] = (int(m.group(2)), int(m.group(3)))

    helpers = ("math.py", "scan.py", "support.py")

    def frame_file(fid: int) -> str:
        """The innermost MJX file of a stack that is not a generic helper."""
        seen, fallback = set(), "-"
        while fid in frames and fid not in seen:
            seen.add(fid)
            loc, parent = frames[fid]
            f = files.get(locs.get(loc, -1), "")
            if "mjx" in f:
                base = os.path.basename(f)
                if base not in helpers:
                    return base
                fallback = fallback if fallback != "-" else base
            fid = parent
        return fallback

    def label(meta: str) -> str | None:
        op = re.search(r'op_name="([^"]+)"', meta)
        sf = re.search(r"stack_frame_id=(\d+)", meta)
        if not op and not sf:
            return None
        return f"{_scope(op.group(1)) if op else '-'}:{frame_file(int(sf.group(1))) if sf else '-'}"

    out, root_of, calls = {}, {}, {}
    comp = None
    for line in hlo.splitlines():
        head = _COMPUTATION.match(line)
        if head:
            comp = head.group(1)
            continue
        m = _INSTR.match(line)
        if not m:
            continue
        name, rest = m.groups()
        meta = re.search(r"metadata=\{([^}]*)\}", rest)
        lab = label(meta.group(1)) if meta else None
        if lab:
            out[name] = lab
        if line.lstrip().startswith("ROOT") and comp and lab:
            root_of[comp] = lab
        c = re.search(r"calls=%?([\w.\-]+)", rest)
        if c:
            calls[name] = c.group(1)
    for name, comp in calls.items():
        if name not in out and comp in root_of:
            out[name] = root_of[comp]
    return out


def _sum_by(d: dict[str, float], key) -> dict[str, float]:
    out: dict[str, float] = defaultdict(float)
    for k, v in d.items():
        out[key(k)] += v
    return dict(sorted(out.items(), key=lambda kv: -kv[1]))


def _norm(name: str) -> str:
    return re.sub(r"[.\-]", "_", name)


def _device_ops(pd) -> tuple[dict[str, float], dict[str, float], str]:
    """``(seconds per op name, seconds per trace line, the line used)`` of a trace.

    GPU: the device plane's "XLA Ops" line (HLO instruction names), else its
    busiest stream line; CPU (for testing this script): the XLA thread-pool lines.
    """
    lines: dict[str, dict[str, float]] = {}
    for plane in pd.planes:
        on_device = plane.name.startswith("/device:")
        for line in plane.lines:
            if not (on_device or line.name.startswith("tf_XLA")):
                continue
            key = f"{plane.name}:{line.name}"
            ops = lines.setdefault(key, defaultdict(float))
            for ev in line.events:
                ops[ev.name] += ev.duration_ns / 1e9
    totals = {k: sum(v.values()) for k, v in lines.items()}
    xla = [k for k in lines if k.endswith(":XLA Ops")]
    if xla:
        use = xla
    elif any(k.startswith("/device:") for k in lines):
        streams = [k for k in lines if k.startswith("/device:") and "Stream" in k]
        use = [max(streams or lines, key=lambda k: len(lines[k]))]
    else:
        use = list(lines)
    ops: dict[str, float] = defaultdict(float)
    for k in use:
        for name, sec in lines[k].items():
            ops[name] += sec
    return dict(ops), totals, ",".join(use)[:200]


def trace_breakdown(call, hlo: str, trace_dir: str, calls: int = 5) -> dict:
    """Device time of ``calls`` rollouts, summed per MJX scope and source file of the
    kernels (``hlo``: the compiled rollout's HLO text)."""
    import jax

    sources = {_norm(k): v for k, v in _hlo_sources(hlo).items()}
    jax.block_until_ready(call())
    os.makedirs(trace_dir, exist_ok=True)
    t0 = time.perf_counter()
    with jax.profiler.trace(trace_dir):
        for _ in range(calls):
            jax.block_until_ready(call())
    wall = time.perf_counter() - t0
    files = sorted(glob.glob(os.path.join(trace_dir, "**", "*.xplane.pb"), recursive=True))
    if not files:
        return {"error": "no xplane.pb written", "wall_s": wall}
    pd = jax.profiler.ProfileData.from_file(files[-1])
    rows, line_totals, kind = _device_ops(pd)
    # containers (their kernels are events of their own) and host-side bookkeeping
    skip = re.compile(r"^(while|conditional|call|ThunkExecutor|ThreadpoolListener)")
    rows = {k: v for k, v in rows.items() if not skip.match(k)}
    per_file: dict[str, float] = defaultdict(float)
    for name, sec in rows.items():
        src = sources.get(_norm(name))
        if src is None:  # kernel names may carry a suffix: match the longest HLO name prefix
            base = _norm(name)
            cands = [k for k in sources if base.startswith(k)]
            src = sources[max(cands, key=len)] if cands else "(unmatched)"
        per_file[src] += sec
    total = sum(per_file.values())
    top = sorted(rows.items(), key=lambda kv: -kv[1])[:40]
    return {
        "wall_s": wall,
        "calls": calls,
        "device_s": total,
        "line": kind,
        "line_totals_s": line_totals,
        "per_scope_and_file_s": dict(sorted(per_file.items(), key=lambda kv: -kv[1])),
        "per_scope_s": _sum_by(per_file, lambda k: k.split(":")[0]),
        "per_file_s": _sum_by(per_file, lambda k: k.split(":")[-1]),
        "top_ops_s": top,
        "n_ops": len(rows),
    }


def profile(preset, B, steps, min_seconds, trace_dir, log, only=()) -> list[dict]:
    import jax

    from mjmarl.engine import make_batch
    from mjmarl.tools.bench import peak_mb, raw_mjx_call, timed_calls

    base = make_batch(preset, B, backend="mjx")
    rows = []
    ref = None
    for name, model, k, overrides in _variants(base.task.model, base.task.substeps):
        if only and name not in only and name != "default":
            continue
        row = {"preset": preset, "num_envs": B, "variant": name, "substeps": k}
        try:
            env = make_batch(preset, B, backend="mjx", **overrides) if overrides else base
            call, run = raw_mjx_call(env, steps, model=model, substeps=k)
            t0 = time.perf_counter()
            compiled = run.lower(*call.args()).compile()
            row["compile_s"] = time.perf_counter() - t0
            call.holder["run"] = compiled
            rate = timed_calls(call, min_seconds)
            per_sub = rate * steps * k * B  # env-substeps/s
            row["agent_substeps_per_s"] = per_sub * env.n_agents
            row["control_agent_steps_per_s"] = rate * steps * B * env.n_agents
            m, d = call.args()[:2]
            if name in ("default", "no contacts"):
                # XLA counts a while loop's body once: cost one un-looped vmap(mjx.step)
                # instead (the solver's own iteration loop is still counted once)
                one = jax.jit(jax.vmap(env.physics.mjx.step, in_axes=(None, 0)))
                row.update(_cost(one.lower(m, d).compile(), B))
                del one
            d = getattr(d, "_impl", d)  # mjx >= 4.1 keeps contacts and efc there
            row["ncon"] = int(d.contact.dist.shape[-1])
            row["nefc"] = int(d.efc_J.shape[-2]) if hasattr(d, "efc_J") else None
            row["peak_gpu_mem_mb"] = peak_mb()  # the process's high-water mark so far
            ref = ref or row["agent_substeps_per_s"]
            row["vs_default"] = row["agent_substeps_per_s"] / ref
            if trace_dir and name == "default":
                hlo = compiled.as_text()
                row["trace"] = trace_breakdown(call, hlo, os.path.join(trace_dir, preset))
            del call, run, compiled, m, d
        except Exception as e:  # e.g. out of memory without caps: record, go on
            row["error"] = f"{type(e).__name__}: {str(e)[:300]}"
        log(
            f"{preset:<22} B={B:<6} {name:<15} "
            + (
                row["error"]
                if "error" in row
                else f"{row['agent_substeps_per_s']:>14,.0f} agent-substeps/s "
                f"x{row['vs_default']:.2f}  ncon={row['ncon']} nefc={row['nefc']} "
                f"bytes/env-substep={row.get('bytes accessed per env-substep', float('nan')):,.0f}"
            )
        )
        rows.append(row)
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--plan", nargs="+", required=True, help="PRESET:B items")
    p.add_argument("--out", required=True)
    p.add_argument("--steps", type=int, default=20, help="control steps per rollout call")
    p.add_argument("--min-seconds", type=float, default=1.0)
    p.add_argument("--trace-dir", default="", help="trace the default variant with jax.profiler")
    p.add_argument(
        "--variants", default="", help="comma-separated variants besides default (default: all)"
    )
    p.add_argument("--budget-s", type=float, default=480.0, help="start no preset after this")
    args = p.parse_args(argv)

    from mjmarl.tools import bench
    from mjmarl.util.atomic import write_json

    t0 = time.perf_counter()
    doc = {"meta": bench.run_meta(), "ceilings": ceilings(args.min_seconds)}
    doc |= {"rows": [], "skipped": []}
    print(json.dumps(doc["meta"]), json.dumps(doc["ceilings"]), flush=True)
    only = tuple(v.strip() for v in args.variants.split(",") if v.strip())
    for item in args.plan:
        preset, _, b = item.partition(":")
        if time.perf_counter() - t0 > args.budget_s:
            doc["skipped"].append(item)
            continue
        rows = profile(preset, int(b), args.steps, args.min_seconds, args.trace_dir, print, only)
        for row in rows:
            doc["rows"].append(row)
            write_json(args.out, doc)
    return bench.finish_doc(doc, args.out, t0)


if __name__ == "__main__":
    sys.exit(main())

"""Multi-GPU scaling: env-steps/s of MJX simulation and of MAPPO training on 1..N devices.

    python benchmarks/scaling.py --presets picking-4ag coverage-16ag-hazards \
        --devices 1,2,4,8 --per-device-envs 4096

For every preset and every device count N (those above the devices present
are skipped and listed), at a fixed number of envs *per device* (weak
scaling: N devices run ``N * per_device_envs`` envs):

- ``sim``: the sharded MJX rollout (:class:`mjmarl.engine.multidevice.ShardedBatchEnv`;
  N = 1 is the plain :class:`~mjmarl.engine.BatchEnv`), ``--steps`` control
  steps per jitted ``lax.scan`` call under uniformly random actions drawn on
  the devices, timed over at least ``--min-seconds`` after a compiling call;
- ``train``: MAPPO updates (``mjmarl train --backend mjx --devices N``:
  rollout of ``--num-steps`` steps + GAE + ``--update-epochs`` x
  ``--num-minibatches`` minibatches), ``--train-updates`` updates timed after
  the first (compiling) one.

Each row holds env-steps/s (one env step moves every agent) and the scaling
efficiency ``throughput(N) / (N * throughput(1))`` of its preset and kind.
The JSON file (default ``benchmarks/results/scaling-<card>-x<N>.json``) is
rewritten atomically after every row, with the card names, the date and the
package versions; work that would start after ``--budget-s`` seconds is
skipped and listed.  Under a multi-process launcher (SLURM ``srun``,
``mpirun``, ``JAX_COORDINATOR_ADDRESS``) ``jax.distributed`` is initialised
first and only N = all devices runs; process 0 writes the file.

On a machine without GPUs it still runs as a smoke test, e.g. with 4 CPU
devices: ``XLA_FLAGS=--xla_force_host_platform_device_count=4 JAX_PLATFORMS=cpu
python benchmarks/scaling.py --presets picking-2ag-easy --devices 1,2,4
--per-device-envs 2 --steps 4 --num-steps 4 --train-updates 1 --out /tmp/s.json``
(such numbers say nothing about GPUs: do not publish them as results).
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import time
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--presets", nargs="+", default=["picking-4ag", "coverage-16ag-hazards"])
    p.add_argument("--devices", default="1,2,4,8", help="device counts N, comma separated")
    p.add_argument("--per-device-envs", type=int, default=4096, help="envs per device")
    p.add_argument("--kinds", default="sim,train", help="what to measure: sim, train or both")
    p.add_argument("--steps", type=int, default=50, help="sim: control steps per rollout call")
    p.add_argument("--min-seconds", type=float, default=2.0, help="sim: timing window per row")
    p.add_argument("--num-steps", type=int, default=32, help="train: rollout length per update")
    p.add_argument("--num-minibatches", type=int, default=4, help="train: minibatches per epoch")
    p.add_argument("--update-epochs", type=int, default=2, help="train: epochs per update")
    p.add_argument("--train-updates", type=int, default=3, help="train: timed updates")
    p.add_argument("--budget-s", type=float, default=1e9, help="start no work after this")
    p.add_argument("--out", default=None, help="JSON file (default: results/scaling-<card>)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = p.parse_args(argv)
    args.devices = [int(x) for x in args.devices.split(",") if x]
    args.kinds = [k for k in args.kinds.split(",") if k]
    for k in args.kinds:
        if k not in ("sim", "train"):
            p.error(f"--kinds: unknown kind {k!r} (sim, train)")
    if args.per_device_envs < 1 or min(args.devices, default=0) < 1:
        p.error("--per-device-envs and every --devices count must be >= 1")
    return args


def meta() -> dict:
    """The card(s), the date and the versions of this run (with the trainer's libraries)."""
    import flax
    import optax

    from mjmarl.tools.bench import run_meta

    return run_meta(flax=flax.__version__, optax=optax.__version__)


def default_out(m: dict) -> Path:
    card = re.sub(r"[^a-z0-9]+", "-", m["device"].lower()).strip("-")
    return RESULTS / f"scaling-{card}-x{m['device_count']}.json"


def write(path: Path, doc: dict) -> None:
    from mjmarl.engine.multidevice import is_primary
    from mjmarl.util.atomic import write_json

    if is_primary():
        write_json(path, doc)


# ------------------------------------------------------------------ measurements


def bench_sim(preset: str, n: int, per_device: int, steps: int, min_s: float, overrides) -> dict:
    """Env-steps/s of the sharded MJX rollout of ``n * per_device`` envs on ``n`` devices."""

    from mjmarl.engine import make_batch
    from mjmarl.engine import multidevice as md
    from mjmarl.tools.bench import jax_random_policy, timed_rollouts

    env = make_batch(preset, n * per_device, backend="mjx", **overrides)
    sim = env if n == 1 else md.ShardedBatchEnv(env, md.make_mesh(n))
    rate, compile_s = timed_rollouts(sim, jax_random_policy(env), steps, min_s)
    return {
        "env_steps_per_s": rate * steps * env.num_envs,
        "agent_steps_per_s": rate * steps * env.num_envs * env.n_agents,
        "compile_s": compile_s,
        "n_agents": env.n_agents,
    }


def bench_train(preset: str, n: int, per_device: int, a: argparse.Namespace, overrides) -> dict:
    """Env-steps/s of MAPPO updates (backend mjx) of ``n * per_device`` envs on ``n`` devices."""
    import jax

    from mjmarl.algos.mappo import Args, Runner

    b = n * per_device
    args = Args(
        backend="mjx",
        devices=n,
        num_envs=b,
        num_steps=a.num_steps,
        num_minibatches=a.num_minibatches,
        update_epochs=a.update_epochs,
        total_timesteps=b * a.num_steps * (a.train_updates + 1),
        progress=False,
    )
    runner = Runner(preset, args, overrides)
    ts, carry = runner.init()
    t0 = time.perf_counter()
    ts, carry, m = runner.update(ts, carry)
    jax.block_until_ready(m)
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(a.train_updates):
        ts, carry, m = runner.update(ts, carry)
    jax.block_until_ready(m)
    per_update = (time.perf_counter() - t0) / a.train_updates
    return {
        "env_steps_per_s": b * a.num_steps / per_update,
        "agent_steps_per_s": b * a.num_steps * runner.env.n_agents / per_update,
        "compile_s": max(first - per_update, 0.0),
        "n_agents": runner.env.n_agents,
        "update_s": per_update,
    }


def efficiency(rows: list[dict], row: dict) -> float | None:
    """``throughput(N) / (N * throughput(1))`` of ``row`` against its preset's N = 1 row."""
    if row["devices"] == 1:
        return 1.0
    for r in rows:
        if (r["preset"], r["kind"], r["devices"]) == (row["preset"], row["kind"], 1):
            return row["env_steps_per_s"] / (row["devices"] * r["env_steps_per_s"])
    return None


def main(argv=None) -> int:
    a = parse_args(argv)
    from mjmarl.engine import multidevice as md

    md.maybe_init_distributed()  # before any other JAX call
    import jax

    from mjmarl.config import parse_overrides

    overrides = parse_overrides(tuple(a.set))
    doc = {"meta": meta(), "config": {**vars(a), "overrides": overrides}}
    doc.update(rows=[], skipped=[], errors=[])
    out = Path(a.out) if a.out else default_out(doc["meta"])
    print(json.dumps(doc["meta"]), flush=True)
    print(f"{'preset':24} {'kind':5} {'N':>3} {'envs':>7} {'env-steps/s':>12} {'eff':>5}")
    t_start = time.perf_counter()
    available = jax.device_count()
    for preset in a.presets:
        for kind in a.kinds:
            for n in a.devices:
                what = f"{preset} {kind} N={n}"
                if n > available or (jax.process_count() > 1 and n != available):
                    doc["skipped"].append(f"{what}: {available} device(s) available")
                    continue
                if time.perf_counter() - t_start > a.budget_s:
                    doc["skipped"].append(f"{what}: over --budget-s")
                    continue
                try:
                    if kind == "sim":
                        r = bench_sim(preset, n, a.per_device_envs, a.steps, a.min_seconds,
                                      overrides)  # fmt: skip
                    else:
                        r = bench_train(preset, n, a.per_device_envs, a, overrides)
                except Exception as e:  # e.g. out of memory: record it, go on
                    msg = f"{what}: {type(e).__name__}: {str(e)[:400]}"
                    print("#", msg, flush=True)
                    doc["errors"].append(msg)
                    continue
                row = {"preset": preset, "kind": kind, "devices": n,
                       "num_envs": n * a.per_device_envs, **r}  # fmt: skip
                row["efficiency"] = efficiency(doc["rows"], row)
                doc["rows"].append(row)
                eff = "" if row["efficiency"] is None else f"{row['efficiency']:.2f}"
                print(
                    f"{preset:24} {kind:5} {n:3d} {row['num_envs']:7d} "
                    f"{row['env_steps_per_s']:12.0f} {eff:>5}",
                    flush=True,
                )
                write(out, doc)
    doc["wall_s"] = time.perf_counter() - t_start
    write(out, doc)
    print(f"# wrote {out} in {doc['wall_s']:.0f} s; skipped: {doc['skipped']}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Copy the runs of a ``benchmarks/gpu_train.sh`` call into ``benchmarks/results/training``.

    python benchmarks/ingest_training.py SRC --card "NVIDIA H100 80GB HBM3" --date 2026-12-19 \\
        "coverage-16ag-hazards ippo 0.99 80 160 15000000 --ent-coef 0.01" ...

SRC is the fetched ``$OUT`` folder of the call; each ITEM is one of the strings given to
gpu_train.sh, so the run's folder name (:func:`run_name`, which the script asks for with
``--name ITEM``) and its command line are rebuilt the way the script built them.
For each run it copies ``summary.json`` and ``metrics.jsonl`` and writes ``log.txt``:
the command line, the card and date (and, for a ``PARALLEL=1`` call, that its runs
shared the card), and the tail of the run's console log. A run without a ``summary.json`` (killed
by its timeout, or skipped) is reported and left out, never half copied.
Then ``training/results.py`` rebuilds docs/results.md from the folders.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

DEST = Path(__file__).resolve().parent / "results" / "training"


def run_name(item: str) -> tuple[str, list[str]]:
    """(folder name, fields) of a gpu_train.sh item: ALGO[-as][-gru][-cur]-PRESET[-shaped]
    [-sSEED] (agent-specific critic input, --recurrent, --curriculum, --set shaping=W,
    --seed), so that variants of one algorithm and preset in a call get folders of
    their own.  gpu_train.sh names its folders with this (``--name ITEM``)."""
    fields = item.split()
    if len(fields) < 6:
        raise SystemExit(
            f"item {item!r}: expected PRESET ALGO GAMMA TIME_LIMIT_S TIMEOUT_S TOTAL [ARGS]"
        )
    preset, algo, extra = fields[0], fields[1], fields[6:]
    name = algo
    name += "-as" if any("agent-specific" in f for f in extra) else ""
    name += "-gru" if "--recurrent" in extra else ""
    name += "-cur" if "--curriculum" in extra else ""
    name += f"-{preset}"
    name += "-shaped" if any("shaping=" in f for f in extra) else ""
    seeds = [extra[i + 1] for i, f in enumerate(extra[:-1]) if f == "--seed"]
    name += f"-s{seeds[-1]}" if seeds else ""
    return name, fields


def command_line(name: str, fields: list[str]) -> str:
    preset, algo, gamma, limit, _tmo, total, *extra = fields
    cmd = (
        f"python3 training/train_mappo.py {preset} --algo {algo} --backend mjx --num-seeds 3 "
        f"--num-envs 1024 --num-steps 64 --total-timesteps {total} --time-limit {limit} "
        f"--gamma {gamma} --eval-episodes 16 --no-video --no-rerun --no-progress "
        f"--out-dir $OUT/{name}"
    )
    return " ".join([cmd, *extra])


def ingest(
    src: Path, card: str, date: str, items: list[str], dest: Path = DEST, parallel: bool = False
) -> list[str]:
    """Copy each item's run; ``parallel``: the call ran them at once (``PARALLEL=1``),
    so each run's env-steps/s is its share of the card, which log.txt says."""
    done = []
    script = "benchmarks/gpu_train.sh"
    if parallel:
        script = f"PARALLEL=1 {script}, {len(items)} runs at once on the card"
    for item in items:
        name, fields = run_name(item)
        run = src / name
        if not (run / "summary.json").is_file():
            print(f"{name}: no summary.json in {run}, left out", file=sys.stderr)
            continue
        out = dest / name
        tmp = dest / f".{name}.tmp"
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        for f in ("summary.json", "metrics.jsonl"):
            if (run / f).is_file():
                shutil.copy2(run / f, tmp / f)
        log = src / f"{name}.log"
        tail = log.read_text().splitlines()[-8:] if log.is_file() else []
        where = f"# {card} (device tool), {date}, {script}"
        head = f"$ {command_line(name, fields)}   {where}"
        (tmp / "log.txt").write_text("\n".join([head, *tail]) + "\n")
        shutil.rmtree(out, ignore_errors=True)
        tmp.rename(out)
        done.append(name)
        print(f"{name}: -> {out}")
    return done


def main(argv: list[str] | None = None) -> int:
    if argv is None:
        argv = sys.argv[1:]
    if argv[:1] == ["--name"]:  # gpu_train.sh: the folder of an item
        print(run_name(" ".join(argv[1:]))[0])
        return 0
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("src", type=Path, help="the fetched $OUT folder of a gpu_train.sh call")
    p.add_argument("items", nargs="+", help="the item strings given to gpu_train.sh")
    p.add_argument("--card", required=True, help="the card, as $OUT/card.txt names it")
    p.add_argument("--date", required=True, help="YYYY-MM-DD of the call")
    p.add_argument("--dest", type=Path, default=DEST)
    p.add_argument(
        "--parallel", action="store_true", help="the call ran the items at once (PARALLEL=1)"
    )
    a = p.parse_args(argv)
    return 0 if ingest(a.src, a.card, a.date, a.items, a.dest, a.parallel) else 1


if __name__ == "__main__":
    raise SystemExit(main())

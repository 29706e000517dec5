"""Training metrics to a JSON-lines file and a Rerun recording.

``MetricsLogger(path)`` writes every :meth:`MetricsLogger.log` call

- as one JSON line ``{"step": step, "time": seconds since start, name: value,
  ...}`` to the JSON-lines file, flushed at once, so a run that dies keeps every
  line written so far;
- as ``Scalars`` at entity ``metrics/<name>`` (a ``/`` in a name makes a
  subtree: ``loss/policy`` is ``metrics/loss/policy``; other characters outside
  ``[A-Za-z0-9_.-]`` become ``_``) to a Rerun recording on the timelines
  ``step`` (sequence) and ``wall_time`` (duration, seconds since start).

``path`` ending in ``.jsonl`` is the JSON-lines file and the recording defaults
to the same name with ``.rrd``; any other ``path`` is a prefix:
``<path>.jsonl`` and ``<path>.rrd``.  ``rrd_path`` chooses the recording's path;
``rerun=False`` writes the JSON lines only (no rerun-sdk needed).  The JSON-lines
file is created (truncated) at once; the recording is written under a temporary
name and renamed onto its path by :meth:`MetricsLogger.close` (an exception in
a ``with`` block, or ``close(ok=False)``, discards it and leaves an older file at
the path untouched; the JSON lines are kept either way).
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Mapping
from pathlib import Path

import numpy as np

_RESERVED = ("step", "time")


def _number(name: str, value) -> int | float:
    """``value`` as a finite Python int or float, or ValueError naming ``name``."""
    if isinstance(value, (bool, np.bool_)):
        raise ValueError(f"metric {name!r} must be a number, got the bool {value!r}")
    try:
        a = np.asarray(value)
    except Exception as e:
        raise ValueError(f"metric {name!r} must be a number, got {value!r}") from e
    if a.size != 1:
        raise ValueError(f"metric {name!r} must be a scalar, got an array of shape {a.shape}")
    a = a.reshape(())
    if a.dtype.kind in "iu":
        return int(a)
    if a.dtype.kind != "f":
        raise ValueError(f"metric {name!r} must be a real number, got {value!r} ({a.dtype})")
    x = float(a)
    if not math.isfinite(x):
        raise ValueError(f"metric {name!r} must be finite, got {x}")
    return x


def _step(step) -> int:
    if isinstance(step, (bool, np.bool_)):
        raise ValueError(f"step must be a non-negative int, got {step!r}")
    a = np.asarray(step)
    if a.shape != () or a.dtype.kind not in "iu" or int(a) < 0:
        raise ValueError(f"step must be a non-negative int, got {step!r}")
    return int(a)


def _check_name(name) -> str:
    if not isinstance(name, str) or not name.strip("/"):
        raise ValueError(f"metric names must be non-empty strings, got {name!r}")
    if name in _RESERVED:
        raise ValueError(f"metric name {name!r} is reserved (the JSON lines use {_RESERVED})")
    return name


def read_lines(path, upto_step: int | None = None) -> list[dict]:
    """The records of a JSON-lines file written by :class:`MetricsLogger` (``[]`` if it
    does not exist), up to ``upto_step`` if given; lines that do not parse (one cut
    by a killed run) or lack an int ``step`` are skipped."""
    path = Path(path)
    if not path.exists():
        return []
    lines = []
    for raw in path.read_text().splitlines():
        try:
            d = json.loads(raw)
        except json.JSONDecodeError:
            continue
        if isinstance(d, dict) and isinstance(d.get("step"), int):
            if upto_step is None or d["step"] <= upto_step:
                lines.append(d)
    return lines


class MetricsLogger:
    """Logs scalar training metrics (see the module docs); a context manager."""

    def __init__(
        self,
        path,
        rrd_path=None,
        *,
        app_id: str = "mjmarl-train",
        rerun: bool = True,
    ):
        p = os.fspath(path)
        if p.endswith(".jsonl"):
            self.jsonl_path = Path(p)
            default_rrd = Path(p[: -len(".jsonl")] + ".rrd")
        else:
            self.jsonl_path = Path(p + ".jsonl")
            default_rrd = Path(p + ".rrd")
        if not rerun and rrd_path is not None:
            raise ValueError("rrd_path was given but rerun=False writes no recording")
        self.rrd_path: Path | None = None
        if rerun:
            self.rrd_path = default_rrd if rrd_path is None else Path(os.fspath(rrd_path))
        self._rrd = None
        if rerun:
            from mjmarl.viz.rerun_rec import RrdFile

            self._rrd = RrdFile(self.rrd_path, app_id)  # fails first: nothing written yet
        try:
            self._file = open(self.jsonl_path, "w", encoding="utf-8")
        except OSError as e:
            if self._rrd is not None:
                self._rrd.close(ok=False)
            raise type(e)(
                e.errno, f"cannot write metrics to {self.jsonl_path}: {e.strerror}"
            ) from None
        self._start = time.monotonic()
        self._entities: dict[str, str] = {}
        self.closed = False

    def _entity(self, name: str) -> str:
        ent = self._entities.get(name)
        if ent is None:
            from mjmarl.viz.rerun_rec import entity_part

            parts = [entity_part(p, "_") for p in name.strip("/").split("/") if p]
            ent = "metrics/" + "/".join(parts)
            other = next((k for k, e in self._entities.items() if e == ent), None)
            if other is not None:
                raise ValueError(f"metric names {other!r} and {name!r} both map to entity {ent}")
            self._entities[name] = ent
        return ent

    def log(self, step, values: Mapping[str, object]) -> None:
        """Log ``values`` (name -> finite number; numpy/JAX scalars too) at ``step``.

        Every value is checked before anything is written: a non-finite or
        non-numeric value raises ValueError naming its key, and nothing of the
        call is logged.
        """
        if self.closed:
            raise RuntimeError(f"MetricsLogger for {self.jsonl_path} is closed")
        s = _step(step)
        if not isinstance(values, Mapping) or not values:
            raise ValueError(f"values must be a non-empty mapping name -> number, got {values!r}")
        clean = {_check_name(k): _number(k, v) for k, v in values.items()}
        if self._rrd is not None:
            for k in clean:
                self._entity(k)
        t = time.monotonic() - self._start
        line = json.dumps({"step": s, "time": t, **clean}, allow_nan=False)
        self._file.write(line + "\n")
        self._file.flush()
        if self._rrd is not None:
            from mjmarl.viz.rerun_rec import import_rerun

            rr = import_rerun()
            rec = self._rrd.rec
            rec.set_time("step", sequence=s)
            rec.set_time("wall_time", duration=t)
            for k, v in clean.items():
                rec.log(self._entity(k), rr.Scalars(float(v)))

    def close(self, ok: bool = True) -> None:
        """Close the JSON lines; finish the recording (``ok``) or discard it. Idempotent."""
        if self.closed:
            return
        self.closed = True
        try:
            self._file.close()
        finally:
            if self._rrd is not None:
                self._rrd.close(ok)

    def __enter__(self) -> MetricsLogger:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(ok=exc_type is None)

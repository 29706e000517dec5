"""Config dataclasses: validation of fields, overrides and TOML presets.

Every task has a frozen ``Config`` dataclass.  Its fields carry their
documentation in ``field(metadata={"doc": ...})`` and optional choices or
bounds in ``metadata``; :func:`build_config` turns a mapping of overrides into a
validated instance and raises :class:`ValueError` naming the bad field, the bad
value and what is allowed.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import types
import typing
from collections.abc import Mapping
from typing import Any

__all__ = ["build_config", "field", "config_doc", "shaping_fields", "suggest"]


def field(
    default: Any,
    doc: str,
    *,
    choices: tuple | None = None,
    ge: float | None = None,
    gt: float | None = None,
    le: float | None = None,
    shaping: bool = False,
) -> Any:
    """A documented config field with optional choices and numeric bounds.

    ``shaping=True`` marks a field that only changes the training signal (a dense
    reward term); trainers' evaluations reset it to its default
    (:func:`mjmarl.engine.registry.evaluation_overrides`).
    """
    meta = {"doc": doc, "choices": choices, "ge": ge, "gt": gt, "le": le, "shaping": shaping}
    return dataclasses.field(default=default, metadata=meta)


def shaping_fields(cls) -> tuple[str, ...]:
    """Names of the config fields of ``cls`` declared with ``field(..., shaping=True)``."""
    return tuple(f.name for f in dataclasses.fields(cls) if f.metadata.get("shaping"))


def suggest(name: str, options) -> str:
    """' Did you mean X?' for the closest option, or ''."""
    close = difflib.get_close_matches(str(name), [str(o) for o in options], n=1, cutoff=0.5)
    return f" Did you mean {close[0]!r}?" if close else ""


def _type_of(cls, f: dataclasses.Field):
    hints = typing.get_type_hints(cls)
    return hints[f.name]


def _coerce(cls_name: str, name: str, tp, value):
    """Check ``value`` against the annotated type; ints are accepted for floats."""
    origin = typing.get_origin(tp)
    if tp is bool:
        if isinstance(value, bool):
            return value
    elif tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif tp is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            value = float(value)
            if math.isfinite(value):
                return value
            raise ValueError(f"{cls_name}.{name} must be finite, got {value!r}")
    elif tp is str:
        if isinstance(value, str):
            return value
    elif origin is tuple:
        args = typing.get_args(tp)
        if isinstance(value, (list, tuple)):
            if len(args) == 2 and args[1] is Ellipsis:
                return tuple(_coerce(cls_name, name, args[0], v) for v in value)
            if len(value) == len(args):
                return tuple(
                    _coerce(cls_name, name, a, v) for a, v in zip(args, value, strict=True)
                )
    elif origin in (typing.Union, types.UnionType):
        for a in typing.get_args(tp):
            if a is type(None) and value is None:
                return None
            try:
                return _coerce(cls_name, name, a, value)
            except ValueError:
                pass
    else:  # pragma: no cover - every field type above is handled
        return value
    tname = getattr(tp, "__name__", str(tp))
    raise ValueError(
        f"{cls_name}.{name} must be of type {tname}, got {value!r} ({type(value).__name__})"
    )


def _check_meta(cls_name: str, f: dataclasses.Field, value) -> None:
    meta = f.metadata
    choices = meta.get("choices")
    if choices is not None and value not in choices:
        raise ValueError(
            f"{cls_name}.{f.name}={value!r} is not allowed; choose one of "
            f"{', '.join(map(repr, choices))}.{suggest(value, choices)}"
        )
    values = value if isinstance(value, tuple) else (value,)
    for v in values:
        if not isinstance(v, (int, float)) or isinstance(v, bool):
            continue
        for key, ok, sym in (
            ("ge", lambda a, b: a >= b, ">="),
            ("gt", lambda a, b: a > b, ">"),
            ("le", lambda a, b: a <= b, "<="),
        ):
            bound = meta.get(key)
            if bound is not None and not ok(v, bound):
                raise ValueError(
                    f"{cls_name}.{f.name}={value!r} is invalid: it must be {sym} {bound}"
                )


def build_config(cls, overrides: Mapping[str, Any] | None = None, *, source: str = "overrides"):
    """Validated ``cls`` instance from defaults plus ``overrides``.

    Unknown keys, wrong types, values outside ``choices`` or bounds raise
    ``ValueError`` naming the field; the dataclass's ``validate()`` (if any)
    then checks relations between fields.
    """
    overrides = dict(overrides or {})
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = [k for k in overrides if k not in fields]
    if unknown:
        k = unknown[0]
        raise ValueError(
            f"unknown config key {k!r} in {source} for {cls.__qualname__}.{suggest(k, fields)} "
            f"Valid keys: {', '.join(sorted(fields))}."
        )
    values = {}
    for name, f in fields.items():
        value = overrides.get(name, f.default)
        value = _coerce(cls.__qualname__, name, _type_of(cls, f), value)
        _check_meta(cls.__qualname__, f, value)
        values[name] = value
    cfg = cls(**values)
    validate = getattr(cfg, "validate", None)
    if validate is not None:
        validate()
    return cfg


def config_doc(cls) -> str:
    """A Markdown table of the fields of a config dataclass (for docs)."""
    rows = ["| field | default | meaning |", "| --- | --- | --- |"]
    for f in dataclasses.fields(cls):
        doc = f.metadata.get("doc", "")
        if f.metadata.get("choices"):
            doc += f" One of {', '.join(map(repr, f.metadata['choices']))}."
        rows.append(f"| `{f.name}` | `{f.default!r}` | {doc} |")
    return "\n".join(rows)


def parse_overrides(items) -> dict:
    """``["KEY=VALUE", ...]`` (the CLI's ``--set``) as a Config override dict.

    Values are parsed as JSON where possible (numbers, booleans, lists become
    tuples), else kept as strings; a malformed item raises ValueError.
    """
    import json

    out = {}
    for item in items:
        if "=" not in item:
            raise ValueError(f"--set expects KEY=VALUE, got {item!r}")
        k, v = item.split("=", 1)
        try:
            out[k] = json.loads(v)
        except json.JSONDecodeError:
            out[k] = v
        if isinstance(out[k], list):
            out[k] = tuple(out[k])
    return out

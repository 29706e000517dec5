"""Command-line options from a dataclass: one argument style for every trainer.

A trainer's options are a frozen dataclass whose fields carry a docstring each
(CleanRL / tyro style); :func:`build_parser` turns it into an argparse parser
(flags are the fields in kebab-case, the docstrings their help) and
:func:`parse` into an instance plus the names of the options given.  Defaults
can be replaced per preset (the preset TOML's ``[train.ALGO]`` table,
:func:`preset_defaults`); flags override them.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import textwrap
import typing
from typing import Any, Literal


def flag(name: str) -> str:
    """The flag of field ``name`` (without the leading ``--``)."""
    return name.replace("_", "-")


def field_docs(cls) -> dict[str, str]:
    """The docstring under each field of dataclass ``cls``."""
    try:
        src = textwrap.dedent(inspect.getsource(cls))
    except (OSError, TypeError):  # pragma: no cover - no source (frozen app)
        return {}
    body = ast.parse(src).body[0].body
    docs = {}
    for node, nxt in zip(body, body[1:], strict=False):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(node.target, ast.Name)
            and isinstance(nxt, ast.Expr)
            and isinstance(nxt.value, ast.Constant)
            and isinstance(nxt.value.value, str)
        ):
            docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs


def _int(text: str) -> int:
    """An int from '1000', '1_000' or '1e3' (integral values only)."""
    try:
        return int(text.replace("_", ""))
    except ValueError:
        x = float(text)
        if not x.is_integer():
            raise ValueError(f"not an integer: {text!r}") from None
        return int(x)


_int.__name__ = "int"


def _ints(text: str) -> tuple[int, ...]:
    """Layer sizes from '64', or '64,64' (one argument)."""
    return tuple(_int(x) for x in text.replace(" ", "").split(",") if x)


_ints.__name__ = "int"


def preset_defaults(cls, preset: str, table: str) -> dict[str, Any]:
    """The ``[train.<table>]`` table of ``preset``'s TOML as field values of ``cls``.

    An unknown key raises ValueError naming the preset file and the valid keys."""
    from mjmarl.config import suggest
    from mjmarl.engine.registry import get_preset

    p = get_preset(preset)
    values = dict(p.train.get(table, {}))
    hints = typing.get_type_hints(cls)
    fields = {f.name for f in dataclasses.fields(cls)}
    for k, v in values.items():
        if k not in fields:
            raise ValueError(
                f"preset file {p.path}: unknown key {k!r} in [train.{table}].{suggest(k, fields)} "
                f"Valid keys: {', '.join(sorted(fields))}."
            )
        if typing.get_origin(hints[k]) is tuple:
            values[k] = tuple(v)
    return values


def build_parser(
    cls,
    prog: str,
    description: str,
    defaults: dict | None = None,
    with_preset: bool = False,
    help_vars: dict[str, str] | None = None,
) -> argparse.ArgumentParser:
    """An argparse parser of dataclass ``cls``; ``defaults`` replace field defaults;
    ``<name>`` in a field's doc becomes ``help_vars[name]`` (e.g. ``<preset>``)."""
    p = argparse.ArgumentParser(
        prog=prog,
        description=description,
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
        exit_on_error=False,
        allow_abbrev=False,
    )
    if with_preset:
        p.add_argument("preset", help="preset name (see `mjmarl list`)")
    defaults = defaults or {}
    docs = field_docs(cls)
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        names = ["--" + flag(f.name), *f.metadata.get("aliases", ())]
        default = defaults.get(f.name, f.default)
        text = docs.get(f.name, "")
        for k, v in (help_vars or {}).items():
            text = text.replace(f"<{k}>", v)
        kw: dict[str, Any] = {"help": text, "default": default, "dest": f.name}
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if tp is bool:
            kw["action"] = argparse.BooleanOptionalAction
        elif typing.get_origin(tp) is Literal:
            kw.update(choices=list(typing.get_args(tp)), type=str)
        elif tp == tuple[str, ...]:
            kw.update(action="append", metavar="KEY=VALUE", default=None)
        elif tp == tuple[int, ...]:
            kw.update(nargs="+", type=_ints, metavar="INT")
        else:
            base = args[0] if args else tp
            kw["type"] = _int if base is int else base
            path = "DIR" if f.name.endswith("dir") else "PATH"
            kw["metavar"] = {int: "INT", float: "FLOAT"}.get(base, path)
        p.add_argument(*names, **kw)
    return p


def parse(
    cls,
    argv: list[str],
    prog: str,
    description: str = "",
    defaults: dict | None = None,
    with_preset: bool = False,
    help_vars: dict[str, str] | None = None,
):
    """``(instance of cls, names of the options given[, preset])`` from ``argv``.

    ``given`` holds the fields whose flag appears in ``argv`` or whose value
    differs from the dataclass default.  Unknown options and bad values raise
    ValueError naming them (with the closest known option); ``-h`` prints the
    help and raises ``SystemExit(0)``.
    """
    parser = build_parser(cls, prog, description, defaults, with_preset, help_vars)
    try:
        ns, unknown = parser.parse_known_args(argv)
    except argparse.ArgumentError as e:
        raise ValueError(f"{prog}: {e}") from None
    if unknown:
        from mjmarl.config import suggest

        flags = [o for a in parser._actions for o in a.option_strings]
        bad = unknown[0].split("=", 1)[0]
        raise ValueError(
            f"{prog}: unknown argument(s) {' '.join(unknown)}.{suggest(bad, flags)} "
            "See -h for the options."
        )
    values = vars(ns)
    preset = values.pop("preset", None)
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        if tp == tuple[str, ...]:
            values[f.name] = tuple(values[f.name] or ())
        elif tp == tuple[int, ...]:  # "64 64" and "64,64" alike
            v = values[f.name]
            flat = [x for item in v for x in (item if isinstance(item, tuple) else (item,))]
            values[f.name] = tuple(flat)
    given = {f.name for f in dataclasses.fields(cls) if values[f.name] != f.default}
    given |= _flags_in(argv, parser, cls)
    obj = cls(**values)
    return (obj, given, preset) if with_preset else (obj, given)


def _flags_in(argv: list[str], parser: argparse.ArgumentParser, cls) -> set[str]:
    """Names of the fields whose flag appears in ``argv`` (even at its default)."""
    names = set()
    for a in parser._actions:
        opts = set(a.option_strings)
        if any(x.split("=", 1)[0] in opts for x in argv if x.startswith("--")):
            names.add(a.dest)
    return names & {f.name for f in dataclasses.fields(cls)}


def from_dict(cls, d: dict):
    """An instance of ``cls`` from a JSON dict of its fields (unknown keys ignored)."""
    hints = typing.get_type_hints(cls)
    known = {f.name for f in dataclasses.fields(cls)}
    vals = {k: tuple(v) if typing.get_origin(hints[k]) is tuple else v
            for k, v in d.items() if k in known}  # fmt: skip
    return cls(**vals)

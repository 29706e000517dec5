"""The package's architecture (DESIGN.md section 1), checked on its source.

- no import cycle between mjmarl's modules, counting imports inside functions
  (a package's ``__init__`` and the modules it imports are nodes like any other);
- no module of mjmarl, ``benchmarks/`` or ``training/`` imports another module's
  ``_private`` name or reads one off an imported mjmarl module;
- imports point down the layers: tasks import no engine, backend or viz module;
  backends import no task; trainers import no viz, evaluation or policy module;
- no module outside ``mjmarl/tasks/`` and a task's own baseline file names a task
  (``"picking"``, ...) in code: tasks own their knowledge.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PKG = ROOT / "mjmarl"


def _modules() -> dict[str, Path]:
    out = {}
    for path in PKG.rglob("*.py"):
        parts = list(path.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


MODULES = _modules()


def _imports(name: str, path: Path):
    """(module, imported name or None, line) of every import in ``path``."""
    tree = ast.parse(path.read_text(), str(path))
    is_pkg = path.name == "__init__.py"
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, None, node.lineno
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split(".") if is_pkg else name.split(".")[:-1]
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            for a in node.names:
                sub = f"{target}.{a.name}"
                if sub in MODULES:
                    yield sub, None, node.lineno
                else:
                    yield target, a.name, node.lineno


def _owner(target: str) -> str | None:
    """The mjmarl module that ``target`` (a dotted name) lives in, or None."""
    while target and target not in MODULES:
        target = target.rpartition(".")[0]
    return target or None


def _graph() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {m: set() for m in MODULES}
    for m, path in MODULES.items():
        for target, _, _ in _imports(m, path):
            owner = _owner(target) if target.startswith("mjmarl") else None
            if owner and owner != m:
                graph[m].add(owner)
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_no_import_cycle():
    assert _cycles(_graph()) == []


def _scripts() -> list[Path]:
    return [
        *MODULES.values(),
        *sorted((ROOT / "benchmarks").glob("*.py")),
        *sorted((ROOT / "training").glob("*.py")),
    ]


@pytest.mark.parametrize("path", _scripts(), ids=lambda p: p.relative_to(ROOT).as_posix())
def test_no_private_names_across_modules(path):
    rel = path.relative_to(ROOT)
    name = ".".join(rel.with_suffix("").parts).removesuffix(".__init__")
    bad = []
    imported_modules = set()
    for target, attr, line in _imports(name, path):
        if not target.startswith("mjmarl"):
            continue
        owner = _owner(target)
        if attr is None:
            last = target.rpartition(".")[2]
            if last.startswith("_") and not last.startswith("__"):
                bad.append(f"line {line}: imports the private module {target}")
            imported_modules.add(target.rpartition(".")[2])
        elif attr.startswith("_") and not attr.startswith("__") and owner != name:
            bad.append(f"line {line}: imports {attr} from {target}")
        elif f"{target}.{attr}" in MODULES:
            imported_modules.add(attr)
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if (
            isinstance(node, ast.Attribute)
            and isinstance(node.value, ast.Name)
            and node.value.id in imported_modules
            and node.attr.startswith("_")
            and not node.attr.startswith("__")
        ):
            bad.append(f"line {node.lineno}: reads {node.value.id}.{node.attr}")
    assert not bad, "\n".join(bad)


#: (importing package prefix, imported package prefix) that must never occur
FORBIDDEN = [
    ("mjmarl.tasks", "mjmarl.engine"),
    ("mjmarl.tasks", "mjmarl.backends"),
    ("mjmarl.tasks", "mjmarl.viz"),
    ("mjmarl.tasks", "mjmarl.baselines"),
    ("mjmarl.backends", "mjmarl.tasks"),
    ("mjmarl.backends", "mjmarl.engine"),
    ("mjmarl.engine", "mjmarl.algos"),
    ("mjmarl.engine", "mjmarl.viz"),
    ("mjmarl.engine", "mjmarl.wrappers"),
    ("mjmarl.algos", "mjmarl.viz"),
    ("mjmarl.algos", "mjmarl.evaluate"),
    ("mjmarl.algos", "mjmarl.policies"),
    ("mjmarl.algos", "mjmarl.tools"),
    ("mjmarl.evaluate", "mjmarl.algos"),
    ("mjmarl.evaluate", "mjmarl.baselines"),
    ("mjmarl.evaluate", "mjmarl.viz"),
]


def _under(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def test_imports_point_down_the_layers():
    bad = [
        f"{m} imports {t}"
        for m, targets in _graph().items()
        for t in targets
        for src, dst in FORBIDDEN
        if _under(m, src) and _under(t, dst)
    ]
    assert not bad, "\n".join(sorted(bad))


TASK_NAME = re.compile(r"""["'](picking|delivery|coverage)["']""")


def test_no_task_names_outside_the_tasks():
    """Tasks own their knowledge: no branch on a task's name, no table keyed by it."""
    allowed = {PKG / "tasks"}
    bad = []
    for path in MODULES.values():
        if any(parent in allowed for parent in path.parents):
            continue
        if path.parent.name == "baselines" and path.stem in ("picking", "delivery", "coverage"):
            continue  # a task's own baseline file
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Constant) and isinstance(node.value, str):
                if TASK_NAME.fullmatch(repr(node.value)) or node.value in (
                    "picking",
                    "delivery",
                    "coverage",
                ):
                    bad.append(f"{path.relative_to(ROOT)}:{node.lineno}: {node.value!r}")
    assert not bad, "\n".join(bad)

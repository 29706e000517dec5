"""The README's and the docs pages' Python snippets and shell commands work as written."""

import re
import shlex
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"
DOCS = sorted((ROOT / "docs").glob("*.md"))
PAGES = [README, *DOCS]
#: (page, snippet) of every ```python block of the README and the docs pages
#: (```python excerpt blocks quote code that a test runs elsewhere, e.g. the plugin task)
SNIPPETS = [
    (page.relative_to(ROOT).as_posix(), code)
    for page in PAGES
    for code in re.findall(r"```python\n(.*?)```", page.read_text(), flags=re.S)
]


def test_readme_has_snippets_and_commands():
    text = README.read_text()
    assert sum(page == "README.md" for page, _ in SNIPPETS) >= 2
    assert len(text.splitlines()) <= 200, "the README is a short entry page (issue 33)"
    first = text.splitlines()[:8]
    assert any("pytest" in line for line in first)
    assert any("pip install" in line and "mjmarl" in line for line in first)


@pytest.mark.parametrize(
    "i",
    [
        # snippets on the MJX backend compile it on the CPU: slow
        pytest.param(i, marks=pytest.mark.slow) if 'backend="mjx"' in code else i
        for i, (_, code) in enumerate(SNIPPETS)
    ],
    ids=[f"{p}-{i}" for i, (p, _) in enumerate(SNIPPETS)],
)
def test_readme_snippet_runs(i, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # snippets may write files (videos, recordings)
    page, code = SNIPPETS[i]
    exec(compile(code, f"{page} snippet {i}", "exec"), {})
    assert capsys.readouterr().out  # each snippet prints its result


TRAINERS = ("training/train_mappo.py", "training/train_sb3_ppo.py")


def _shell_commands(path: Path) -> list[list[str]]:
    """The ``mjmarl ...`` and ``python training/train_*.py ...`` commands of
    ``path``'s shell blocks as ``[tool, *argv]`` (continuation lines joined,
    ``&&`` chains split, comments dropped, launchers such as ``srun`` skipped)."""
    blocks = re.findall(r"```(?:bash|sh)\n(.*?)```", path.read_text(), flags=re.S)
    commands = []
    for block in blocks:
        for line in block.replace("\\\n", " ").splitlines():
            for part in line.split("&&"):
                words = shlex.split(part, comments=True)
                for i, word in enumerate(words):
                    if word == "mjmarl" and i == 0 or word in TRAINERS:
                        commands.append(words[i:])
                        break
    return commands


def _parse(command: list[str]) -> None:
    """Parse ``command`` as the CLI or the training script would, down to the
    trainers' own options and their checks of the values (argparse exits on an
    unknown option; the MAPPO parser raises ValueError)."""
    from mjmarl.tools import cli, runs

    tool, argv = command[0], command[1:]
    if tool in TRAINERS:  # as mjmarl.tools.runs.script_main dispatches it
        default = "mappo" if tool == "training/train_mappo.py" else "sb3-ppo"
        algo, rest = runs.algo_from_argv(default, argv[1:])
        runs.parse_args(algo, argv[0], rest)
    else:
        args = cli.build_parser().parse_args(argv)
        if args.func is cli._cmd_train:  # as mjmarl.tools.runs.main dispatches it
            algo, rest = runs.algo_from_argv(args.algo, list(args.rest))
            runs.parse_args(algo, args.preset, rest)


@pytest.mark.parametrize(
    "path",
    [README, ROOT / "training" / "README.md", *DOCS],
    ids=lambda p: p.relative_to(ROOT).as_posix(),
)
def test_readme_commands_use_real_options(path):
    commands = _shell_commands(path)
    assert len(commands) >= {README: 10, ROOT / "training" / "README.md": 3}.get(path, 0)
    for command in commands:
        _parse(command)


def test_readme_training_block_evaluates_the_run_it_trains():
    """The README's eval/record commands load a directory that one of its own
    train commands writes."""
    trained, loaded = set(), set()
    for tool, *argv in _shell_commands(README):
        if tool == "mjmarl" and argv[0] == "train" and "--out-dir" in argv:
            trained.add(argv[argv.index("--out-dir") + 1])
        if tool == "mjmarl" and argv[0] in ("eval", "record") and "--policy" in argv:
            policy = argv[argv.index("--policy") + 1]
            if policy not in ("random", "scripted"):
                loaded.add(policy)
    assert loaded and loaded <= trained, (loaded, trained)

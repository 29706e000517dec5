"""The README's Python snippets run as written."""

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
SNIPPETS = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def test_readme_has_snippets_and_commands():
    text = README.read_text()
    assert len(SNIPPETS) >= 2
    first = text.splitlines()[:8]
    assert any("pytest" in line for line in first)
    assert any("pip install" in line and "mjmarl" in line for line in first)


@pytest.mark.parametrize("i", range(len(SNIPPETS)))
def test_readme_snippet_runs(i, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # snippets may write files (videos, recordings)
    exec(compile(SNIPPETS[i], f"README snippet {i}", "exec"), {})
    assert capsys.readouterr().out  # each snippet prints its result

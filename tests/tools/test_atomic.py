"""mjmarl.util.atomic: a write either replaces the file whole or leaves the old one."""

import json
import math

import pytest

from mjmarl.util.atomic import write_json, write_text


def test_write_json_replaces_the_file_and_ends_with_a_newline(tmp_path):
    out = tmp_path / "r.json"
    out.write_text("old")
    write_json(out, {"a": [1, 2], "b": math.nan})
    text = out.read_text()
    assert text.endswith("}\n") and json.loads(text)["a"] == [1, 2]
    assert [p.name for p in tmp_path.iterdir()] == ["r.json"]


def test_a_failed_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    out = tmp_path / "r.json"
    out.write_text("old")
    with pytest.raises(ValueError, match="JSON compliant"):
        write_json(out, {"loss": math.inf}, allow_nan=False)
    assert out.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["r.json"]


def test_write_text_names_a_missing_directory(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        write_text(tmp_path / "nope" / "x.md", "hi")
    write_text(tmp_path / "x.md", "héllo")
    assert (tmp_path / "x.md").read_text(encoding="utf-8") == "héllo"

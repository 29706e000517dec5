"""mjmarl.util.atomic: a write either replaces the file whole or leaves the old one."""

import errno
import json
import math
import os

import pytest

from mjmarl.util.atomic import atomic_path, temp_path, write_json, write_text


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


def test_errors_name_the_path_asked_for_never_the_temporary_file(tmp_path):
    # /proc takes no new file, even for root (whose os.access says it is writable)
    with pytest.raises(OSError) as e:
        write_text("/proc/x.json", "{}")
    assert "'/proc/x.json'" in str(e.value) and ".tmp" not in str(e.value)
    with pytest.raises(OSError) as e:
        temp_path("/proc/x.mp4")
    assert str(e.value).startswith("cannot write '/proc/x.mp4'")
    # an OSError of the write itself (e.g. a full disk) that names the temporary file
    out = tmp_path / "ckpt.bin"
    with pytest.raises(OSError) as e:
        with atomic_path(out) as tmp:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(tmp))
    assert str(e.value) == f"cannot write {str(out)!r}: {os.strerror(errno.ENOSPC)}"
    assert e.value.errno == errno.ENOSPC and list(tmp_path.iterdir()) == []
    # the final rename fails (the path became a directory meanwhile)
    with pytest.raises(IsADirectoryError) as e:
        with atomic_path(out) as tmp:
            tmp.write_text("x")
            out.mkdir()
    assert str(e.value).startswith(f"cannot write {str(out)!r}") and ".tmp" not in str(e.value)
    assert [p.name for p in tmp_path.iterdir()] == ["ckpt.bin"]  # no temporary left
    # other errors of the block pass through unchanged
    with pytest.raises(OSError, match="^unrelated$"):
        with atomic_path(tmp_path / "y.bin"):
            raise OSError("unrelated")


def test_a_checkpoint_that_cannot_be_written_names_its_path():
    from mjmarl.algos.ppo import checkpoint

    with pytest.raises(OSError) as e:
        checkpoint.write("/proc/run/checkpoint.msgpack", {"step": 0}, [], [])
    assert "'/proc/run/checkpoint.msgpack'" in str(e.value) and ".tmp" not in str(e.value)
    with pytest.raises(OSError) as e:
        checkpoint.write("/proc/checkpoint.msgpack", {"step": 0}, [], [])
    assert str(e.value).startswith("cannot write '/proc/checkpoint.msgpack'")

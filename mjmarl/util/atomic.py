"""Atomic file writes: write to a temporary name next to the target, then rename.

A reader never sees a half-written video, recording or checkpoint, and a write
that fails (or is interrupted) leaves any previous file at the path intact.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path


def check_writable(path: str | os.PathLike) -> Path:
    """``path`` as a Path, or a clear OSError if its directory cannot take a new file."""
    path = Path(path)
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise FileNotFoundError(
            f"cannot write {str(path)!r}: directory {str(parent)!r} does not exist"
        )
    if path.is_dir():
        raise IsADirectoryError(f"cannot write {str(path)!r}: it is a directory")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise PermissionError(
            f"cannot write {str(path)!r}: directory {str(parent)!r} is not writable"
        )
    return path


def temp_path(path: str | os.PathLike) -> Path:
    """A fresh temporary file name in ``path``'s directory with the same suffix."""
    path = check_writable(path)
    fd, tmp = tempfile.mkstemp(
        prefix=f".{path.name}.", suffix=f".tmp{path.suffix}", dir=path.parent
    )
    os.close(fd)
    # mkstemp makes the file private (0600); give it the permissions open() would
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    return Path(tmp)


def commit(tmp: str | os.PathLike, path: str | os.PathLike) -> None:
    """Move a finished temporary file onto ``path`` (atomic on one filesystem)."""
    os.replace(tmp, path)


def discard(tmp: str | os.PathLike) -> None:
    with contextlib.suppress(FileNotFoundError):
        os.unlink(tmp)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path to write; on success it replaces ``path``, on error it is removed."""
    tmp = temp_path(path)
    try:
        yield tmp
    except BaseException:
        discard(tmp)
        raise
    commit(tmp, path)


def write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically (a reader never sees half a file)."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def write_json(path: str | os.PathLike, doc, indent: int = 1, allow_nan: bool = True) -> None:
    """Write ``doc`` as JSON (and a final newline) to ``path`` atomically.

    ``allow_nan=False`` raises ValueError on NaN or infinite numbers instead of
    writing JSON that strict parsers reject."""
    write_text(path, json.dumps(doc, indent=indent, allow_nan=allow_nan) + "\n")

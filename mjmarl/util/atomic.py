"""Atomic file writes: write to a temporary name next to the target, then rename.

A reader never sees a half-written video, recording or checkpoint, and a write
that fails (or is interrupted) leaves any previous file at the path intact.
Errors name the path the caller asked for, never the temporary file
(:func:`user_error`): that name means nothing to the user.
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
    try:
        fd, tmp = tempfile.mkstemp(
            prefix=f".{path.name}.", suffix=f".tmp{path.suffix}", dir=path.parent
        )
    except OSError as e:  # e.g. /proc: writable to root by its mode, yet takes no file
        e.strerror = f"directory {str(path.parent)!r} takes no new file ({e.strerror or e})"
        raise user_error(e, None, path) from None
    os.close(fd)
    # mkstemp makes the file private (0600); give it the permissions open() would
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    return Path(tmp)


def user_error(e: OSError, tmp: str | os.PathLike | None, path: str | os.PathLike) -> OSError:
    """``e`` (of the same class and errno) as ``cannot write 'PATH': reason``, naming
    ``path`` where ``e`` names the temporary file ``tmp``."""
    path = os.fspath(path)
    if e.strerror:
        reason = e.strerror
    else:
        reason = str(e)
        if tmp is not None:
            reason = reason.replace(os.fspath(tmp), path)
    msg = f"cannot write {path!r}: {reason}"
    try:
        err = type(e)(msg)
    except Exception:  # a subclass with a constructor of its own
        err = OSError(msg)
    err.errno = e.errno  # (not strerror: str() would then print it instead of msg)
    return err


def commit(tmp: str | os.PathLike, path: str | os.PathLike) -> None:
    """Move a finished temporary file onto ``path`` (atomic on one filesystem)."""
    try:
        os.replace(tmp, path)
    except OSError as e:
        raise user_error(e, tmp, path) from e


def discard(tmp: str | os.PathLike) -> None:
    with contextlib.suppress(FileNotFoundError):
        os.unlink(tmp)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path to write; on success it replaces ``path``, on error it is removed.

    An ``OSError`` of the block that names the temporary file is raised as
    :func:`user_error` (naming ``path``)."""
    tmp = temp_path(path)
    try:
        yield tmp
    except OSError as e:
        discard(tmp)
        if os.fspath(tmp) in str(e):
            raise user_error(e, tmp, path) from e
        raise
    except BaseException:
        discard(tmp)
        raise
    try:
        commit(tmp, path)
    finally:
        discard(tmp)  # gone after a rename; left behind by a failed one


def write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically (a reader never sees half a file)."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def write_json(path: str | os.PathLike, doc, indent: int = 1, allow_nan: bool = True) -> None:
    """Write ``doc`` as JSON (and a final newline) to ``path`` atomically.

    ``allow_nan=False`` raises ValueError on NaN or infinite numbers instead of
    writing JSON that strict parsers reject."""
    write_text(path, json.dumps(doc, indent=indent, allow_nan=allow_nan) + "\n")

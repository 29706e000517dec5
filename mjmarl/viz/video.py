"""MP4 writing with imageio-ffmpeg (a bundled ffmpeg binary: no system ffmpeg needed).

:class:`VideoWriter` writes H.264 frames to a temporary file and renames it onto
the target only when :meth:`VideoWriter.close` succeeds, so a failed or
interrupted recording never leaves a partial video (or clobbers an old one).
Errors name the target path, never the temporary file.
"""

from __future__ import annotations

import contextlib
import os
import warnings

import numpy as np

from mjmarl.util.atomic import commit, discard, temp_path, user_error


class VideoWriter:
    """``VideoWriter(path, fps)``; ``append(frame)`` (H, W, 3) uint8; ``close()``.

    Use it as a context manager: an exception inside the block discards the
    temporary file.  Frame sizes should be even (H.264 with yuv420p); the
    renderer's sizes are.
    """

    def __init__(self, path: str | os.PathLike, fps: float = 20.0):
        try:
            import imageio.v2 as imageio
        except ImportError as e:  # pragma: no cover - depends on the install
            raise ImportError("video needs imageio-ffmpeg: pip install imageio-ffmpeg") from e
        if not np.isfinite(fps) or fps <= 0:
            raise ValueError(f"fps must be a positive number, got {fps!r}")
        self.path = os.fspath(path)
        self._tmp = temp_path(path)
        self.frames = 0
        self._shape = None
        try:
            with _quiet_fork():
                self._writer = imageio.get_writer(
                    self._tmp,
                    format="FFMPEG",
                    mode="I",
                    fps=float(fps),
                    codec="libx264",
                    quality=7,
                    pixelformat="yuv420p",
                    macro_block_size=2,
                )
        except OSError as e:
            discard(self._tmp)
            raise user_error(e, self._tmp, self.path) from e
        except BaseException:
            discard(self._tmp)
            raise

    def append(self, frame: np.ndarray) -> None:
        frame = np.asarray(frame)
        if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
            raise ValueError(f"frames must be (H, W, 3) uint8, got {frame.shape} {frame.dtype}")
        if self._shape is None:
            self._shape = frame.shape
        elif frame.shape != self._shape:
            raise ValueError(f"frame of shape {frame.shape} after frames of {self._shape}")
        try:
            with _quiet_fork():
                self._writer.append_data(frame)
        except OSError as e:  # ffmpeg could not write (disk full, ...)
            raise user_error(e, self._tmp, self.path) from e
        self.frames += 1

    def close(self, ok: bool = True) -> None:
        """Finish the file and move it onto ``path`` (``ok=False``: discard it)."""
        if self._writer is None:
            return
        writer, self._writer = self._writer, None
        try:
            with _quiet_fork():
                writer.close()
        except OSError as e:
            discard(self._tmp)
            raise user_error(e, self._tmp, self.path) from e
        except BaseException:
            discard(self._tmp)
            raise
        if ok and self.frames > 0:
            commit(self._tmp, self.path)
        else:
            discard(self._tmp)

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(ok=exc_type is None)


@contextlib.contextmanager
def _quiet_fork():
    """imageio-ffmpeg runs ffmpeg with subprocess; JAX's fork-with-threads warning
    does not apply to a fork that execs at once."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "os.fork", RuntimeWarning)
        yield

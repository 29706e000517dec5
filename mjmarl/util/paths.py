"""Where the packaged data lives: ``assets/`` (MJCF) and ``tasks/`` (presets).

An installed wheel carries them under ``mjmarl/_data/``; a source checkout (or
an editable install) has them at the repository root.
"""

from __future__ import annotations

from pathlib import Path

_PKG = Path(__file__).resolve().parents[1]  # the mjmarl package


def _find(name: str) -> Path:
    for candidate in (_PKG / "_data" / name, _PKG.parent / name):
        if candidate.is_dir():
            return candidate
    raise FileNotFoundError(
        f"mjmarl data folder {name!r} not found (looked in {_PKG / '_data'} and {_PKG.parent}); "
        "the installation is incomplete"
    )


def assets_dir() -> Path:
    """Folder of the MJCF files (``diff_drive.xml``, ``arena.xml``, ...)."""
    return _find("assets")


def presets_dir() -> Path:
    """Folder of the TOML task presets."""
    return _find("tasks")

"""Text drawn onto video frames with numpy: a built-in 5x7 bitmap font, no image library.

:func:`draw_text` writes one line of text (letters are drawn upper case;
characters the font lacks as ``?``) on a dark box, scaled by an integer
factor, and returns the box it covered, so callers (and tests) know exactly
which pixels the overlay touched.  :func:`draw_overlay` draws a caption in the
top-left corner and labels centred on given pixel positions.
"""

from __future__ import annotations

import numpy as np

# Columns of each glyph, left to right; bit k of a column is row k (top = 0).
_FONT = {
    " ": (0x00, 0x00, 0x00, 0x00, 0x00),
    "0": (0x3E, 0x51, 0x49, 0x45, 0x3E),
    "1": (0x00, 0x42, 0x7F, 0x40, 0x00),
    "2": (0x42, 0x61, 0x51, 0x49, 0x46),
    "3": (0x21, 0x41, 0x45, 0x4B, 0x31),
    "4": (0x18, 0x14, 0x12, 0x7F, 0x10),
    "5": (0x27, 0x45, 0x45, 0x45, 0x39),
    "6": (0x3C, 0x4A, 0x49, 0x49, 0x30),
    "7": (0x01, 0x71, 0x09, 0x05, 0x03),
    "8": (0x36, 0x49, 0x49, 0x49, 0x36),
    "9": (0x06, 0x49, 0x49, 0x29, 0x1E),
    "A": (0x7E, 0x11, 0x11, 0x11, 0x7E),
    "B": (0x7F, 0x49, 0x49, 0x49, 0x36),
    "C": (0x3E, 0x41, 0x41, 0x41, 0x22),
    "D": (0x7F, 0x41, 0x41, 0x22, 0x1C),
    "E": (0x7F, 0x49, 0x49, 0x49, 0x41),
    "F": (0x7F, 0x09, 0x09, 0x09, 0x01),
    "G": (0x3E, 0x41, 0x49, 0x49, 0x7A),
    "H": (0x7F, 0x08, 0x08, 0x08, 0x7F),
    "I": (0x00, 0x41, 0x7F, 0x41, 0x00),
    "J": (0x20, 0x40, 0x41, 0x3F, 0x01),
    "K": (0x7F, 0x08, 0x14, 0x22, 0x41),
    "L": (0x7F, 0x40, 0x40, 0x40, 0x40),
    "M": (0x7F, 0x02, 0x0C, 0x02, 0x7F),
    "N": (0x7F, 0x04, 0x08, 0x10, 0x7F),
    "O": (0x3E, 0x41, 0x41, 0x41, 0x3E),
    "P": (0x7F, 0x09, 0x09, 0x09, 0x06),
    "Q": (0x3E, 0x41, 0x51, 0x21, 0x5E),
    "R": (0x7F, 0x09, 0x19, 0x29, 0x46),
    "S": (0x46, 0x49, 0x49, 0x49, 0x31),
    "T": (0x01, 0x01, 0x7F, 0x01, 0x01),
    "U": (0x3F, 0x40, 0x40, 0x40, 0x3F),
    "V": (0x1F, 0x20, 0x40, 0x20, 0x1F),
    "W": (0x3F, 0x40, 0x38, 0x40, 0x3F),
    "X": (0x63, 0x14, 0x08, 0x14, 0x63),
    "Y": (0x07, 0x08, 0x70, 0x08, 0x07),
    "Z": (0x61, 0x51, 0x49, 0x45, 0x43),
    "_": (0x40, 0x40, 0x40, 0x40, 0x40),
    "-": (0x08, 0x08, 0x08, 0x08, 0x08),
    "+": (0x08, 0x08, 0x3E, 0x08, 0x08),
    "=": (0x14, 0x14, 0x14, 0x14, 0x14),
    ".": (0x00, 0x60, 0x60, 0x00, 0x00),
    ",": (0x00, 0x50, 0x30, 0x00, 0x00),
    ":": (0x00, 0x36, 0x36, 0x00, 0x00),
    "/": (0x20, 0x10, 0x08, 0x04, 0x02),
    "(": (0x00, 0x1C, 0x22, 0x41, 0x00),
    ")": (0x00, 0x41, 0x22, 0x1C, 0x00),
    "#": (0x14, 0x7F, 0x14, 0x7F, 0x14),
    "?": (0x02, 0x01, 0x51, 0x09, 0x06),
}
GLYPH_W, GLYPH_H = 5, 7
#: label colours by agent index (cycled): distinct on the arenas' grey floors
PALETTE = np.array(
    [
        (255, 214, 10),
        (0, 200, 255),
        (255, 90, 90),
        (120, 255, 120),
        (255, 140, 255),
        (255, 160, 40),
        (160, 160, 255),
        (255, 255, 255),
    ],
    np.uint8,
)
#: colours by class id (cycled) of what a lidar ray or a segmentation pixel saw:
#: 0 = nothing (grey), then the task's classes (wall, robot, item ... as it names them)
CLASS_COLOURS = np.array(
    [[150, 150, 150], [90, 90, 110], [40, 110, 230], [230, 60, 50], [40, 170, 80], [220, 160, 30]],
    np.uint8,
)


def _glyph(ch: str) -> np.ndarray:
    cols = _FONT.get(ch.upper(), _FONT["?"])
    bits = np.array(cols, np.uint8)[None, :] >> np.arange(GLYPH_H, dtype=np.uint8)[:, None]
    return (bits & 1).astype(bool)  # (7, 5)


def text_mask(text: str, scale: int = 1) -> np.ndarray:
    """(7 * scale, 6 * scale * len(text) - scale) boolean mask of ``text``'s pixels."""
    if not text:
        return np.zeros((GLYPH_H * scale, 0), bool)
    gap = np.zeros((GLYPH_H, 1), bool)
    parts = []
    for k, ch in enumerate(text):
        if k:
            parts.append(gap)
        parts.append(_glyph(ch))
    mask = np.concatenate(parts, axis=1)
    return np.repeat(np.repeat(mask, scale, axis=0), scale, axis=1)


def draw_text(
    frame: np.ndarray,
    text: str,
    row: int,
    col: int,
    rgb=(255, 255, 255),
    scale: int = 1,
    background=(0, 0, 0),
) -> tuple[int, int, int, int] | None:
    """Draw ``text`` with its box's top-left corner at (``row``, ``col``), in place.

    The box (text plus a margin of ``scale`` pixels) is filled with
    ``background`` (None: transparent) and clipped to the frame.  Returns the
    box drawn as ``(row0, row1, col0, col1)`` (half-open), or None when it lies
    outside the frame.
    """
    mask = np.pad(text_mask(text, scale), scale)
    h, w = mask.shape
    H, W = frame.shape[:2]
    r0, c0 = int(row), int(col)
    r1, c1 = min(r0 + h, H), min(c0 + w, W)
    rr0, cc0 = max(r0, 0), max(c0, 0)
    if rr0 >= r1 or cc0 >= c1:
        return None
    region = frame[rr0:r1, cc0:c1]
    m = mask[rr0 - r0 : r1 - r0, cc0 - c0 : c1 - c0]
    if background is not None:
        region[...] = np.asarray(background, np.uint8)
    region[m] = np.asarray(rgb, np.uint8)
    return rr0, r1, cc0, c1


def draw_overlay(
    frame: np.ndarray,
    caption: str | None,
    labels=(),
    scale: int | None = None,
) -> list[tuple[int, int, int, int]]:
    """Draw ``caption`` at the top left and each ``(text, (row, col), rgb)`` of
    ``labels`` centred just above pixel (row, col); returns the boxes drawn.

    ``scale`` (default: from the frame size) multiplies the 5x7 font of the
    caption; labels use half of it (at least 1).  Labels whose box would leave
    the frame are clipped; those entirely outside are skipped.
    """
    H, W = frame.shape[:2]
    if scale is None:
        scale = max(1, min(H, W) // 240)
    small = max(1, scale // 2)
    boxes = []
    for text, (r, c), rgb in labels:
        w = (GLYPH_W + 1) * small * len(text) + small
        h = GLYPH_H * small + 2 * small
        box = draw_text(frame, text, r - h - 2 * small, c - w // 2, rgb, small)
        if box is not None:
            boxes.append(box)
    if caption:
        box = draw_text(frame, caption, scale, scale, (255, 255, 255), scale)
        if box is not None:
            boxes.append(box)
    return boxes


def boxes_mask(shape, boxes) -> np.ndarray:
    """(H, W) boolean mask of the pixels inside ``boxes`` (as :func:`draw_text` returns)."""
    mask = np.zeros(shape[:2], bool)
    for r0, r1, c0, c1 in boxes:
        mask[r0:r1, c0:c1] = True
    return mask

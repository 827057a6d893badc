"""The frame number, written into the picture itself, so latency is measured on what
the viewer decoded.

A grid of large black/white cells (20 bits of frame number, 4 of checksum) in the
bottom-left corner of the left eye, outside the fisheye's image circle, so it never
covers the scene. Cells are big enough to survive any sane encoder setting; the
reader samples each cell's centre and rejects a grid whose checksum fails.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

COLS, ROWS = 6, 4
NUMBER_BITS = 20
CHECK_BITS = COLS * ROWS - NUMBER_BITS
HIGH, LOW = 235, 16  # video-range luma for a white and a black cell


@dataclass(frozen=True)
class MarkerLayout:
    """Where the frame marker's cells are in the side-by-side frame."""

    x: int  # left edge of the grid, pixels
    y: int  # top edge
    cell: int  # cell side, pixels
    cols: int = COLS
    rows: int = ROWS
    number_bits: int = NUMBER_BITS

    @classmethod
    def for_frame(cls, height: int, eye_width: int) -> MarkerLayout:
        cell = max(4, eye_width // 60)
        margin = cell // 2
        layout = cls(x=margin, y=height - margin - ROWS * cell, cell=cell)
        # The grid's inner corner must lie outside the image circle (radius = eye_width / 2).
        r = eye_width / 2.0
        inner = np.hypot(layout.x + COLS * cell - r, layout.y - height / 2.0)
        if inner <= r:
            raise ValueError(f"a {eye_width}px eye leaves no room for the frame marker")
        return layout

    def to_dict(self) -> dict:
        return asdict(self)


def checksum(number: int) -> int:
    """Sum of the number's 4-bit nibbles, plus one, mod 16 (so an all-black grid fails)."""
    n = number & ((1 << NUMBER_BITS) - 1)
    return (sum((n >> s) & 0xF for s in range(0, NUMBER_BITS, 4)) + 1) & 0xF


def _bits(number: int) -> list[int]:
    n = number & ((1 << NUMBER_BITS) - 1)
    word = (n << CHECK_BITS) | checksum(n)
    total = COLS * ROWS
    return [(word >> (total - 1 - i)) & 1 for i in range(total)]


def stamp(luma: np.ndarray, number: int, layout: MarkerLayout) -> None:
    """Write `number` (mod 2^20) into a luma plane (H x W uint8), in place."""
    c = layout.cell
    for i, bit in enumerate(_bits(number)):
        r, k = divmod(i, layout.cols)
        y, x = layout.y + r * c, layout.x + k * c
        luma[y : y + c, x : x + c] = HIGH if bit else LOW


def read(luma: np.ndarray, layout: MarkerLayout) -> int | None:
    """The frame number in a decoded luma (or one colour channel) image, or None."""
    c = layout.cell
    q = max(1, c // 4)  # sample the middle half of each cell, away from block edges
    word = 0
    for i in range(layout.cols * layout.rows):
        r, k = divmod(i, layout.cols)
        y, x = layout.y + r * c + c // 2, layout.x + k * c + c // 2
        patch = luma[y - q : y + q, x - q : x + q]
        if patch.size == 0:
            return None
        word = (word << 1) | int(patch.mean() > (HIGH + LOW) / 2)
    number, check = word >> CHECK_BITS, word & ((1 << CHECK_BITS) - 1)
    return number if checksum(number) == check else None


def unwrap(number: int, near: int) -> int:
    """The full frame number closest to `near` whose low 20 bits are `number`."""
    span = 1 << NUMBER_BITS
    base = near - (near % span) + number
    candidates = (base - span, base, base + span)
    return min(candidates, key=lambda v: abs(v - near))

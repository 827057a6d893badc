"""Occupancy grids: the local map a place stores, the global map they merge into, and
frontier detection (free space that borders the unknown), on plain numpy arrays."""

from __future__ import annotations

import base64
from dataclasses import dataclass

import numpy as np
import cv2

UNKNOWN, FREE, OCCUPIED = -1, 0, 100


@dataclass
class Grid:
    """A 2D occupancy grid in the world frame: cell (r, c) covers
    x in [x0 + c * res, x0 + (c + 1) * res), y likewise with r."""

    x0: float
    y0: float
    resolution: float
    cells: np.ndarray  # int8, rows = y, cols = x; UNKNOWN, FREE or OCCUPIED

    @classmethod
    def empty(cls, x0, y0, width_m, height_m, resolution=0.1) -> "Grid":
        shape = (int(round(height_m / resolution)), int(round(width_m / resolution)))
        return cls(float(x0), float(y0), float(resolution), np.full(shape, UNKNOWN, np.int8))

    @property
    def shape(self) -> tuple[int, int]:
        return self.cells.shape

    def index(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        c = np.floor((np.asarray(x) - self.x0) / self.resolution).astype(int)
        r = np.floor((np.asarray(y) - self.y0) / self.resolution).astype(int)
        return r, c

    def centre(self, r, c) -> tuple[np.ndarray, np.ndarray]:
        return self.x0 + (np.asarray(c) + 0.5) * self.resolution, self.y0 + (np.asarray(r) + 0.5) * self.resolution

    def inside(self, r, c) -> np.ndarray:
        h, w = self.shape
        return (r >= 0) & (r < h) & (c >= 0) & (c < w)

    def value_at(self, x, y) -> int:
        r, c = self.index(x, y)
        return int(self.cells[r, c]) if self.inside(r, c) else UNKNOWN

    def merge(self, other: "Grid") -> None:
        """Write what `other` knows into this grid (same resolution); occupied wins over free."""
        if abs(other.resolution - self.resolution) > 1e-9:
            raise ValueError("grids must share a resolution to merge")
        r, c = np.nonzero(other.cells != UNKNOWN)
        x, y = other.centre(r, c)
        rr, cc = self.index(x, y)
        ok = self.inside(rr, cc)
        rr, cc, v = rr[ok], cc[ok], other.cells[r[ok], c[ok]]
        current = self.cells[rr, cc]
        self.cells[rr, cc] = np.where((current == OCCUPIED) & (v == FREE), np.int8(OCCUPIED), v)

    def known_fraction(self, x, y, radius) -> float:
        r, c = self.index(x, y)
        k = int(np.ceil(radius / self.resolution))
        patch = self.cells[max(0, r - k):r + k + 1, max(0, c - k):c + k + 1]
        return 0.0 if patch.size == 0 else float(np.mean(patch != UNKNOWN))

    def to_dict(self) -> dict:
        return {"x0": self.x0, "y0": self.y0, "resolution": self.resolution, "shape": list(self.shape),
                "cells": base64.b64encode(np.ascontiguousarray(self.cells, np.int8).tobytes()).decode()}

    @classmethod
    def from_dict(cls, d: dict) -> "Grid":
        cells = np.frombuffer(base64.b64decode(d["cells"]), np.int8).reshape(d["shape"]).copy()
        return cls(float(d["x0"]), float(d["y0"]), float(d["resolution"]), cells)

    def __eq__(self, other) -> bool:
        return (isinstance(other, Grid) and (self.x0, self.y0, self.resolution) == (other.x0, other.y0, other.resolution)
                and np.array_equal(self.cells, other.cells))


@dataclass(frozen=True)
class Frontier:
    """A stretch of free space bordering the unknown, with room for the robot."""

    x: float  # a reachable free cell of the stretch, nearest its centroid
    y: float
    size: int  # cells in the stretch
    width: float  # metres, its extent


def frontiers(grid: Grid, clearance: float = 0.4, min_cells: int = 8) -> list[Frontier]:
    """Free cells next to unknown ones and at least `clearance` from anything occupied,
    grouped into connected stretches."""
    free = grid.cells == FREE
    unknown = grid.cells == UNKNOWN
    occupied = grid.cells == OCCUPIED
    k = max(1, int(np.ceil(clearance / grid.resolution)))
    near_obstacle = _dilate(occupied, k)
    edge = free & _dilate(unknown, 1) & ~near_obstacle
    n, labels = cv2.connectedComponents(edge.astype(np.uint8), connectivity=8)
    out = []
    for i in range(1, n):
        r, c = np.nonzero(labels == i)
        if r.size < min_cells:
            continue
        x, y = grid.centre(r, c)
        j = int(np.argmin((x - x.mean()) ** 2 + (y - y.mean()) ** 2))
        extent = float(np.hypot(x.max() - x.min(), y.max() - y.min())) + grid.resolution
        out.append(Frontier(float(x[j]), float(y[j]), int(r.size), extent))
    return out


def _dilate(mask: np.ndarray, k: int) -> np.ndarray:
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * k + 1, 2 * k + 1))
    return cv2.dilate(mask.astype(np.uint8), kernel).astype(bool)


def line_is_free(grid: Grid, a, b, clearance_cells: int = 0) -> bool:
    """True when no cell on the segment a-b (or within clearance_cells of it) is occupied."""
    n = int(np.ceil(np.hypot(b[0] - a[0], b[1] - a[1]) / (grid.resolution / 2))) + 1
    xs, ys = np.linspace(a[0], b[0], n), np.linspace(a[1], b[1], n)
    r, c = grid.index(xs, ys)
    k = clearance_cells
    for dr in range(-k, k + 1):
        for dc in range(-k, k + 1):
            rr, cc = r + dr, c + dc
            ok = grid.inside(rr, cc)
            if np.any(grid.cells[rr[ok], cc[ok]] == OCCUPIED):
                return False
    return True

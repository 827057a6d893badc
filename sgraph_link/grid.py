"""Occupancy grids: the local map a place stores, the global map they merge into, and
frontier detection (free space that borders the unknown), on plain numpy arrays."""

from __future__ import annotations

import base64
from dataclasses import dataclass

import cv2
import numpy as np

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
    def empty(cls, x0, y0, width_m, height_m, resolution=0.1) -> Grid:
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

    def merge(self, other: Grid) -> None:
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
        patch = self.cells[max(0, r - k) : r + k + 1, max(0, c - k) : c + k + 1]
        return 0.0 if patch.size == 0 else float(np.mean(patch != UNKNOWN))

    def to_dict(self) -> dict:
        return {
            "x0": self.x0,
            "y0": self.y0,
            "resolution": self.resolution,
            "shape": list(self.shape),
            "cells": base64.b64encode(np.ascontiguousarray(self.cells, np.int8).tobytes()).decode(),
        }

    @classmethod
    def from_dict(cls, d: dict) -> Grid:
        cells = np.frombuffer(base64.b64decode(d["cells"]), np.int8).reshape(d["shape"]).copy()
        return cls(float(d["x0"]), float(d["y0"]), float(d["resolution"]), cells)

    def __eq__(self, other) -> bool:
        return (
            isinstance(other, Grid)
            and (self.x0, self.y0, self.resolution) == (other.x0, other.y0, other.resolution)
            and np.array_equal(self.cells, other.cells)
        )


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


def plan_path(grid: Grid, start, goal, radius: float = 0.33, prefer: float = 0.9, unknown_ok: bool = False):
    """A shortest path on the grid for a robot of `radius`, kept away from obstacles
    (cells closer than `prefer` cost more), simplified to line-of-sight waypoints.
    None when there is no way."""
    import heapq

    res = grid.resolution
    blocked_src = grid.cells == OCCUPIED
    if not unknown_ok:
        blocked_src = blocked_src | (grid.cells == UNKNOWN)
    free_u8 = (~blocked_src).astype(np.uint8)
    clearance = cv2.distanceTransform(free_u8, cv2.DIST_L2, 5) * res  # metres to the nearest blocked cell
    passable = clearance >= radius
    h, w = grid.shape
    (sr, sc), (gr, gc) = [tuple(int(v) for v in grid.index(*p)) for p in (start, goal)]
    if not (0 <= sr < h and 0 <= sc < w and 0 <= gr < h and 0 <= gc < w):
        return None
    # Start and goal may sit a little too near something: let the robot leave and arrive.
    for r, c in ((sr, sc), (gr, gc)):
        passable[max(0, r - 3) : r + 4, max(0, c - 3) : c + 4] |= (
            clearance[max(0, r - 3) : r + 4, max(0, c - 3) : c + 4] > 0
        )
    penalty = 1.0 + 4.0 * np.clip((prefer - clearance) / prefer, 0.0, 1.0)
    moves = [
        (-1, 0, 1.0),
        (1, 0, 1.0),
        (0, -1, 1.0),
        (0, 1, 1.0),
        (-1, -1, 1.414),
        (-1, 1, 1.414),
        (1, -1, 1.414),
        (1, 1, 1.414),
    ]
    dist = np.full((h, w), np.inf)
    parent = -np.ones((h, w), np.int64)
    dist[sr, sc] = 0.0
    heap = [(0.0, sr, sc)]
    while heap:
        f, r, c = heapq.heappop(heap)
        if (r, c) == (gr, gc):
            break
        d0 = dist[r, c]
        if f - np.hypot(r - gr, c - gc) > d0 + 1e-9:
            continue
        for dr, dc, step in moves:
            rr, cc = r + dr, c + dc
            if 0 <= rr < h and 0 <= cc < w and passable[rr, cc]:
                nd = d0 + step * penalty[rr, cc]
                if nd < dist[rr, cc]:
                    dist[rr, cc] = nd
                    parent[rr, cc] = r * w + c
                    heapq.heappush(heap, (nd + np.hypot(rr - gr, cc - gc), rr, cc))
    if not np.isfinite(dist[gr, gc]):
        return None
    cells = [(gr, gc)]
    while cells[-1] != (sr, sc):
        p = int(parent[cells[-1]])
        cells.append((p // w, p % w))
    cells.reverse()
    x, y = grid.centre(np.array([c[0] for c in cells]), np.array([c[1] for c in cells]))
    pts = list(zip(x.tolist(), y.tolist()))
    # Keep a waypoint only where the straight line from the last kept one would get too close.
    keep = [pts[0]]
    i = 0
    while i < len(pts) - 1:
        j = len(pts) - 1
        while j > i + 1 and not _clear_line(clearance, grid, pts[i], pts[j], min(radius + 0.1, prefer)):
            j -= 1
        keep.append(pts[j])
        i = j
    keep[-1] = (float(goal[0]), float(goal[1]))
    return keep[1:]


def _clear_line(clearance: np.ndarray, grid: Grid, a, b, need: float) -> bool:
    n = int(np.ceil(np.hypot(b[0] - a[0], b[1] - a[1]) / (grid.resolution / 2))) + 1
    r, c = grid.index(np.linspace(a[0], b[0], n), np.linspace(a[1], b[1], n))
    ok = grid.inside(r, c)
    return bool(np.all(clearance[r[ok], c[ok]] >= need * 0.999)) and bool(np.all(ok))


def reachable(grid: Grid, start, radius: float = 0.3) -> np.ndarray:
    """Cells a robot of `radius` at `start` can reach through known free space."""
    blocked = grid.cells != FREE
    clearance = cv2.distanceTransform((~blocked).astype(np.uint8), cv2.DIST_L2, 5) * grid.resolution
    passable = clearance >= radius
    r, c = (int(v) for v in grid.index(*start))
    h, w = grid.shape
    passable[max(0, r - 3) : r + 4, max(0, c - 3) : c + 4] |= ~blocked[max(0, r - 3) : r + 4, max(0, c - 3) : c + 4]
    _, labels = cv2.connectedComponents(passable.astype(np.uint8), connectivity=8)
    if not (0 <= r < h and 0 <= c < w) or labels[r, c] == 0:
        return np.zeros_like(passable)
    return labels == labels[r, c]


def near_mask(mask: np.ndarray, grid: Grid, x: float, y: float, radius: float) -> bool:
    r, c = (int(v) for v in grid.index(x, y))
    k = int(np.ceil(radius / grid.resolution))
    return bool(mask[max(0, r - k) : r + k + 1, max(0, c - k) : c + k + 1].any())

"""The calibration walk-through's parts: the board, corner finding, the views kept
(only when the board has moved) and how much of each image circle they cover, and
where pairs come from (saved images or the live cameras)."""

from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np

DETECT_FLAGS = cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY | cv2.CALIB_CB_NORMALIZE_IMAGE
MIN_MOVE_PX = 40.0  # a new view's corners must be this far (mean) from every view kept
COVERAGE_GRID = 8  # cells per side of each eye's image for the coverage figure


def board_points(cols: int, rows: int, square: float) -> np.ndarray:
    """The inner corners of a checkerboard (cols x rows inner corners), m, z = 0."""
    g = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2).astype(np.float64) * square
    return np.column_stack([g, np.zeros(len(g))])


def find_corners(image: np.ndarray, pattern: tuple[int, int]) -> np.ndarray | None:
    """The board's inner corners (N x 2, px) in one eye's image, or None."""
    grey = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    found, corners = cv2.findChessboardCornersSB(grey, pattern, flags=DETECT_FLAGS)
    return corners.reshape(-1, 2).astype(np.float64) if found else None


class ViewCollector:
    """Views seen by both eyes, kept only when the board has moved; coverage per eye."""

    def __init__(self, pattern: tuple[int, int], image_size: tuple[int, int]):
        self.pattern, self.image_size = pattern, image_size
        self.left: list[np.ndarray] = []
        self.right: list[np.ndarray] = []
        self.cells = [np.zeros((COVERAGE_GRID, COVERAGE_GRID), bool) for _ in range(2)]

    def offer(self, left_img: np.ndarray, right_img: np.ndarray) -> str:
        """Try one pair; returns what happened ("kept", or why not)."""
        size = (left_img.shape[1], left_img.shape[0])
        if size != self.image_size or (right_img.shape[1], right_img.shape[0]) != size:
            return f"image size {size}, expected {self.image_size}"
        left, right = find_corners(left_img, self.pattern), find_corners(right_img, self.pattern)
        if left is None or right is None:
            return "the board is not seen whole by both eyes"
        if any(np.linalg.norm(left - kept, axis=1).mean() < MIN_MOVE_PX for kept in self.left):
            return "too like a view already kept: move or tilt the board"
        self.left.append(left)
        self.right.append(right)
        w, h = self.image_size
        for cells, pts in zip(self.cells, (left, right)):
            ix = np.clip((pts[:, 0] / w * COVERAGE_GRID).astype(int), 0, COVERAGE_GRID - 1)
            iy = np.clip((pts[:, 1] / h * COVERAGE_GRID).astype(int), 0, COVERAGE_GRID - 1)
            cells[iy, ix] = True
        return "kept"

    def coverage(self) -> float:
        """The share of each eye's image circle (the worse eye) that corners have visited."""
        w, h = self.image_size
        c = (np.arange(COVERAGE_GRID) + 0.5) / COVERAGE_GRID
        gx, gy = np.meshgrid(c * w, c * h)
        circle = np.hypot(gx - w / 2, gy - h / 2) < min(w, h) / 2
        return float(min(cells[circle].mean() for cells in self.cells))

    def preview(self, left_img: np.ndarray, right_img: np.ndarray) -> np.ndarray:
        """Both eyes with every kept view's corners drawn and the image circle outlined."""
        out = []
        for img, views in ((left_img, self.left), (right_img, self.right)):
            im = img.copy() if img.ndim == 3 else cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
            h, w = im.shape[:2]
            cv2.circle(im, (w // 2, h // 2), min(w, h) // 2, (0, 200, 255), 2)
            for k, pts in enumerate(views):
                colour = tuple(int(v) for v in cv2.applyColorMap(np.uint8([[37 * k % 255]]), cv2.COLORMAP_JET)[0, 0])
                for p in pts:
                    cv2.circle(im, (int(round(p[0])), int(round(p[1]))), 3, colour, -1)
            out.append(im)
        return np.hstack(out)


def image_pairs(folder: Path):
    """left_*.png with right_*.png, or side-by-side images, in name order."""
    lefts = sorted(folder.glob("left_*"))
    if lefts:
        for left in lefts:
            right = left.with_name("right_" + left.name[len("left_") :])
            if right.exists():
                yield cv2.imread(str(left)), cv2.imread(str(right))
        return
    for path in sorted(p for p in folder.iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg")):
        img = cv2.imread(str(path))
        if img is not None:
            half = img.shape[1] // 2
            yield img[:, :half], img[:, half : 2 * half]


def live_pairs(source: str, seconds: float):
    """Raw pairs from the cameras, one every 0.3 s, for `seconds`."""
    from teleop_hardware import registry

    name, _, dev = source.partition(":")
    camera = registry.create(registry.CAMERA, name, {"source": dev})
    camera.start()
    try:
        end = time.time() + seconds
        while time.time() < end:
            time.sleep(0.3)
            raw = camera.last_raw
            if raw is not None:
                yield raw
    finally:
        camera.stop()

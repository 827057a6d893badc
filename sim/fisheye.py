"""Equidistant fisheye (r = f * theta) made from perspective cube faces.

Why cube faces: MuJoCo renders pinhole cameras only, and a pinhole cannot see 180
degrees. Five faces of a cube (front, left, right, up, down) cover up to 270 degrees;
one precomputed OpenCV remap per frame turns the atlas of faces of both eyes into the
side-by-side fisheye frame, with no per-pixel Python.

Only what the lens sees is rendered: up to 180 degrees each side face is half in view,
so it is rendered as an off-axis half face, and the atlas packs two halves per block.

Conventions: eye frame x forward, y left, z up (the robot's). A face camera follows
MuJoCo: it looks along its -z, with x to the image's right and y up.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from teleop_hardware.camera import LensModel
from teleop_hardware.equirect import equirect_directions


@dataclass(frozen=True)
class CubeFace:
    """One 90-degree face of the cube the fisheye is made from, by its axes in the eye frame."""

    name: str
    rotation: np.ndarray  # columns: the face camera's x, y, z axes in the eye frame

    @property
    def forward(self) -> np.ndarray:
        return -self.rotation[:, 2]


def _face(name: str, forward, up) -> CubeFace:
    fwd = np.asarray(forward, float)
    up = np.asarray(up, float)
    right = np.cross(fwd, up)
    return CubeFace(name, np.column_stack([right, up, -fwd]))


FACES = (
    _face("front", (1, 0, 0), (0, 0, 1)),
    _face("left", (0, 1, 0), (0, 0, 1)),
    _face("right", (0, -1, 0), (0, 0, 1)),
    _face("up", (0, 0, 1), (-1, 0, 0)),
    _face("down", (0, 0, -1), (1, 0, 0)),
)


def make_lens(eye_size: int, fov_deg: float = 180.0) -> LensModel:
    """The image circle fills the square eye image."""
    return LensModel.ideal(eye_size, fov_deg)


def pixel_directions(lens: LensModel) -> tuple[np.ndarray, np.ndarray]:
    """Unit ray (eye frame) for every eye pixel, and a mask of pixels inside the image circle."""
    u, v = np.meshgrid(np.arange(lens.width, dtype=np.float64), np.arange(lens.height, dtype=np.float64))
    du, dv = u - lens.cx, v - lens.cy
    r = np.hypot(du, dv)
    theta = r / lens.focal
    phi = np.arctan2(dv, du)
    st = np.sin(theta)
    dirs = np.stack([np.cos(theta), -st * np.cos(phi), -st * np.sin(phi)], axis=-1)
    inside = theta <= np.deg2rad(lens.fov_deg / 2.0)
    return dirs, inside


def project_direction(lens: LensModel, direction) -> tuple[float, float]:
    """Where a ray (eye frame) lands on the fisheye image: pixel (u, v)."""
    d = np.asarray(direction, float)
    d = d / np.linalg.norm(d)
    theta = np.arccos(np.clip(d[0], -1.0, 1.0))
    phi = np.arctan2(-d[2], -d[1])
    r = lens.focal * theta
    return lens.cx + r * np.cos(phi), lens.cy + r * np.sin(phi)


def faces_needed(fov_deg: float) -> tuple[CubeFace, ...]:
    if fov_deg <= 90.0:
        return FACES[:1]
    if fov_deg > 270.0:
        raise ValueError("fov above 270 degrees needs the back face; not supported")
    return FACES


@dataclass(frozen=True)
class FaceWindow:
    """The part of one cube face an eye needs, and where it is rendered in the atlas.

    (x0, x1, y0, y1): the window in the face's normalised image coordinates (x right,
    y up, both in [-1, 1] for the full 90-degree face). (vx, vy, vw, vh): its viewport
    in the atlas in pixels, OpenGL style: origin at the bottom left, and the atlas array
    as read back is bottom-up too.
    """

    eye: int
    face: CubeFace
    x0: float
    x1: float
    y0: float
    y1: float
    vx: int
    vy: int
    vw: int
    vh: int


def _needed_window(face: CubeFace, fov_deg: float) -> tuple[float, float, float, float]:
    """Up to 180 degrees a side face is only half seen: the half toward the front."""
    if face.name == "front" or fov_deg > 180.0:
        return -1.0, 1.0, -1.0, 1.0
    rx, ry = face.rotation[0, 0], face.rotation[0, 1]  # how much the face's right and up point forward
    if abs(rx) > 0.5:
        return (0.0, 1.0, -1.0, 1.0) if rx > 0 else (-1.0, 0.0, -1.0, 1.0)
    return (-1.0, 1.0, 0.0, 1.0) if ry > 0 else (-1.0, 1.0, -1.0, 0.0)


def atlas_layout(fov_deg: float, face_size: int, eyes: int = 2) -> tuple[list[FaceWindow], tuple[int, int]]:
    """Every window of every eye packed into a column of face_size-wide blocks: the
    front face takes a block, two half faces share one. Returns the windows and the
    atlas shape (height, width)."""
    n = face_size
    if n % 2:
        raise ValueError("the face size must be even")
    windows, y = [], 0
    for eye in range(eyes):
        halves: list = []
        for face in faces_needed(fov_deg):
            x0, x1, y0, y1 = _needed_window(face, fov_deg)
            w, h = int(round(n * (x1 - x0) / 2)), int(round(n * (y1 - y0) / 2))
            if (w, h) == (n, n):
                windows.append(FaceWindow(eye, face, x0, x1, y0, y1, 0, y, n, n))
                y += n
                continue
            halves.append((face, x0, x1, y0, y1, w, h))
        # Pair the halves: two tall ones side by side, two wide ones stacked.
        for tall in (True, False):
            group = [hf for hf in halves if (hf[5] < n) == tall]
            for k in range(0, len(group), 2):
                for slot, (face, x0, x1, y0, y1, w, h) in enumerate(group[k : k + 2]):
                    vx, vy = (slot * (n // 2), y) if tall else (0, y + slot * (n // 2))
                    windows.append(FaceWindow(eye, face, x0, x1, y0, y1, vx, vy, w, h))
                y += n
    return windows, (y, n)


def build_remap(
    lens: LensModel, face_size: int, eyes: int = 2, projection: str = "fisheye"
) -> tuple[np.ndarray, np.ndarray, list[FaceWindow]]:
    """Float32 maps from the side-by-side frame into the face atlas (`atlas_layout`): each
    eye as the lens sees it, or ("vr180") the equirect eye of the same size, in the same
    pass. Pixels outside the lens's field map outside the atlas: black."""
    windows, (atlas_h, _) = atlas_layout(lens.fov_deg, face_size, eyes)
    if projection == "vr180":
        dirs = equirect_directions(lens.width)
        inside = np.arccos(np.clip(dirs[..., 0], -1.0, 1.0)) <= np.deg2rad(lens.fov_deg / 2.0)
    else:
        dirs, inside = pixel_directions(lens)
    faces = faces_needed(lens.fov_deg)
    forwards = np.stack([f.forward for f in faces])  # (F, 3)
    which = np.argmax(dirs @ forwards.T, axis=-1)
    maps_x, maps_y = [], []
    for eye in range(eyes):
        map_x = np.full(dirs.shape[:2], -10.0)
        map_y = np.full(dirs.shape[:2], -10.0)
        for w in (w for w in windows if w.eye == eye):
            k = faces.index(w.face)
            sel = (which == k) & inside
            dc = dirs[sel] @ w.face.rotation  # direction in the face camera's axes
            depth = -dc[:, 2]
            x, y = dc[:, 0] / depth, dc[:, 1] / depth
            u = w.vx + (x - w.x0) / (w.x1 - w.x0) * w.vw - 0.5
            v = w.vy + (y - w.y0) / (w.y1 - w.y0) * w.vh - 0.5
            # Clamped inside the window so bilinear sampling never reads its neighbour.
            map_x[sel] = np.clip(u, w.vx, w.vx + w.vw - 1.001)
            map_y[sel] = np.clip(v, w.vy, w.vy + w.vh - 1.001)
        maps_x.append(map_x)
        maps_y.append(map_y)
    mx = np.concatenate(maps_x, axis=1).astype(np.float32)
    my = np.concatenate(maps_y, axis=1).astype(np.float32)
    return mx, my, windows


class FisheyeRemapper:
    """Turns a face atlas into the side-by-side frame (fisheye, or VR180) with one cv2.remap."""

    def __init__(self, lens: LensModel, face_size: int, eyes: int = 2, projection: str = "fisheye"):
        self.lens = lens
        self.face_size = face_size
        self.projection = projection
        mx, my, self.windows = build_remap(lens, face_size, eyes, projection)
        _, self.atlas_shape = atlas_layout(lens.fov_deg, face_size, eyes)
        # Fixed-point maps make cv2.remap about twice as fast as float maps.
        self._map1, self._map2 = cv2.convertMaps(mx, my, cv2.CV_16SC2)
        self.faces = faces_needed(lens.fov_deg)

    def remap(self, atlas: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        return cv2.remap(
            atlas,
            self._map1,
            self._map2,
            interpolation=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=0,
            dst=out,
        )

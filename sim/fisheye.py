"""Equidistant fisheye (r = f * theta) made from perspective cube faces.

Why cube faces: MuJoCo renders pinhole cameras only, and a pinhole cannot see 180
degrees. Five faces of a cube (front, left, right, up, down) cover up to 270 degrees;
one precomputed OpenCV remap per frame turns the atlas of faces of both eyes into the
side-by-side fisheye frame, with no per-pixel Python.

Conventions: eye frame x forward, y left, z up (the robot's). A face camera follows
MuJoCo: it looks along its -z, with x to the image's right and y up.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from sim.interface import LensModel


@dataclass(frozen=True)
class CubeFace:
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
    c = (eye_size - 1) / 2.0
    return LensModel(fov_deg=fov_deg, width=eye_size, height=eye_size, cx=c, cy=c, radius=eye_size / 2.0)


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


def build_remap(lens: LensModel, face_size: int, eyes: int = 2) -> tuple[np.ndarray, np.ndarray, int]:
    """Float32 maps from the side-by-side fisheye frame into the face atlas.

    The atlas stacks the faces vertically (each face a contiguous block the renderer
    writes straight into): face k of eye e at rows [(e * n_faces + k) * face_size, ...).
    Returns (map_x, map_y, faces_per_eye). Pixels outside the lens circle map outside
    the atlas and come out black.
    """
    faces = faces_needed(lens.fov_deg)
    dirs, inside = pixel_directions(lens)
    forwards = np.stack([f.forward for f in faces])  # (F, 3)
    which = np.argmax(dirs @ forwards.T, axis=-1)
    map_x = np.full(dirs.shape[:2], -10.0)
    map_y = np.full(dirs.shape[:2], -10.0)
    n = face_size
    for k, face in enumerate(faces):
        sel = (which == k) & inside
        dc = dirs[sel] @ face.rotation  # direction in the face camera's axes
        depth = -dc[:, 2]
        x = dc[:, 0] / depth
        y = dc[:, 1] / depth
        # Clamped inside the face so bilinear sampling never reads the neighbouring face.
        map_x[sel] = np.clip((x + 1.0) * 0.5 * n - 0.5, 0.0, n - 1.001)
        map_y[sel] = np.clip((1.0 - y) * 0.5 * n - 0.5, 0.0, n - 1.001) + k * n
    nf = len(faces)
    eye_maps_y = [map_y + np.where(map_y >= 0, e * nf * n, 0.0) for e in range(eyes)]
    mx = np.concatenate([map_x] * eyes, axis=1).astype(np.float32)
    my = np.concatenate(eye_maps_y, axis=1).astype(np.float32)
    return mx, my, nf


class FisheyeRemapper:
    """Turns a face atlas into the side-by-side fisheye frame with one cv2.remap."""

    def __init__(self, lens: LensModel, face_size: int, eyes: int = 2):
        self.lens = lens
        self.face_size = face_size
        mx, my, self.faces_per_eye = build_remap(lens, face_size, eyes)
        # Fixed-point maps make cv2.remap about twice as fast as float maps.
        self._map1, self._map2 = cv2.convertMaps(mx, my, cv2.CV_16SC2)
        self.faces = faces_needed(lens.fov_deg)

    def remap(self, atlas: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        return cv2.remap(atlas, self._map1, self._map2, interpolation=cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=0, dst=out)

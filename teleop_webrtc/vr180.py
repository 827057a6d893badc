"""Each eye's fisheye resampled to VR180: the equirectangular projection a headset's
compositor samples itself from a stereo media layer (left-right halves, 180 x 180
degrees an eye), so head rotation between frames is the compositor's, at its refresh.

The maps are built once from each eye's `LensModel` (its calibrated distortion too)
and applied with one fixed-point `cv2.remap` on the camera's thread; what lies outside
a lens's field is black. The stream then describes each eye as an "equirect" lens, so
the domes (the fallback where the browser has no layers) and the ghost's overlay read
it as they read a fisheye.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from teleop_hardware.camera import LensModel
from teleop_hardware.equirect import equirect_directions

OFF = -30000.0  # a map's "outside": off any image even after the right eye's offset, within int16


def fisheye_maps(lens: LensModel, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Float maps: for every pixel of a `size`-square VR180 eye, where it lies in the
    fisheye eye image (outside the lens: off the image, so black)."""
    d = equirect_directions(size)
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    theta = np.arccos(np.clip(x, -1.0, 1.0))
    phi = np.arctan2(-z, -y)  # image angle from x right, y down
    r = lens.focal * lens.distorted_angle(theta)
    u = lens.cx + r * np.cos(phi)
    v = lens.cy + r * np.sin(phi)
    outside = theta > math.radians(lens.fov_deg / 2.0) + 1e-9
    u[outside], v[outside] = OFF, OFF
    return u.astype(np.float32), v.astype(np.float32)


class Vr180Resampler:
    """Side-by-side fisheye -> side-by-side VR180, one remap a frame."""

    def __init__(self, lenses: tuple[LensModel, LensModel], size: int | None = None):
        left, right = lenses
        self.size = size or left.width
        maps = []
        for eye, lens in enumerate((left, right)):
            u, v = fisheye_maps(lens, self.size)
            maps.append((u + eye * left.width, v))  # the right eye's pixels start after the left's
        mx = np.concatenate([m[0] for m in maps], axis=1)
        my = np.concatenate([m[1] for m in maps], axis=1)
        # Fixed-point maps: about twice as fast as float ones.
        self._map1, self._map2 = cv2.convertMaps(mx, my, cv2.CV_16SC2)

    def resample(self, image: np.ndarray) -> np.ndarray:
        return cv2.remap(
            image, self._map1, self._map2, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0
        )

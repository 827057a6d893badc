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

import numpy as np

from teleop_hardware.camera import LensModel

PROJECTIONS = ("fisheye", "vr180")
FIELD_DEG = 180.0  # each eye's equirect spans this much across and up and down
OFF = -30000.0  # a map's "outside": off any image even after the right eye's offset, within int16


def equirect_lens(size: int) -> dict:
    """How the stream describes a VR180 eye: `size` pixels over 180 degrees each way,
    longitude = (x - cx) / focal, latitude = (cy - y) / focal, in radians."""
    c = (size - 1) / 2.0
    return {
        "model": "equirect",
        "fov_deg": FIELD_DEG,
        "width": size,
        "height": size,
        "cx": c,
        "cy": c,
        "radius": size / 2.0,
        "focal": size / math.radians(FIELD_DEG),
        "distortion": [],
    }


def fisheye_maps(lens: LensModel, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Float maps: for every pixel of a `size`-square VR180 eye, where it lies in the
    fisheye eye image (outside the lens: off the image, so black)."""
    k = np.arange(size, dtype=np.float64)
    c, f = (size - 1) / 2.0, size / math.radians(FIELD_DEG)
    lon = (k[None, :] - c) / f  # right positive
    lat = (c - k[:, None]) / f  # up positive
    # The eye's frame: x forward, y left, z up (as the renderer's and the lens's).
    x = np.cos(lat) * np.cos(lon)
    y = -np.cos(lat) * np.sin(lon) * np.ones_like(lat)
    z = np.sin(lat) * np.ones_like(lon)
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
        import cv2  # here: the projection's name alone (the configuration) needs no OpenCV

        self._cv2 = cv2
        # Fixed-point maps: about twice as fast as float ones.
        self._map1, self._map2 = cv2.convertMaps(mx, my, cv2.CV_16SC2)

    def resample(self, image: np.ndarray) -> np.ndarray:
        cv2 = self._cv2
        return cv2.remap(
            image, self._map1, self._map2, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0
        )

    def describe(self) -> dict:
        return equirect_lens(self.size)

"""VR180, the equirectangular eye a headset's compositor samples from a stereo media
layer: 180 degrees across and from straight up to straight down, `size` pixels each way.
Its directions and its description live here, below every camera and the stream, so a
backend that resamples anyway (the sim's renderer) makes it in the same pass and the
stream resamples only a camera that does not."""

from __future__ import annotations

import math

import numpy as np

PROJECTIONS = ("fisheye", "vr180")
FIELD_DEG = 180.0  # each eye spans this much across and up and down


def equirect_lens(size: int) -> dict:
    """How the stream describes a VR180 eye: longitude = (x - cx) / focal and latitude =
    (cy - y) / focal, in radians."""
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


def equirect_directions(size: int) -> np.ndarray:
    """The unit ray (eye frame: x forward, y left, z up) of every pixel of a VR180 eye, (size, size, 3)."""
    k = np.arange(size, dtype=np.float64)
    c, f = (size - 1) / 2.0, size / math.radians(FIELD_DEG)
    lon = (k[None, :] - c) / f  # right positive
    lat = (c - k[:, None]) / f  # up positive
    x = np.cos(lat) * np.cos(lon)
    y = -np.cos(lat) * np.sin(lon)
    z = np.sin(lat) * np.ones_like(lon)
    return np.stack([x, y, z], axis=-1)

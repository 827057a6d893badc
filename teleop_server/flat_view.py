"""One eye of the fisheye pair as a flat perspective picture, for a screen.

A 180-degree fisheye image looks bent on a monitor; a supervisor wants what a normal
camera looking the same way would show. The remap is computed once per lens from the
eye's own model (equidistant or Kannala-Brandt), so a calibrated real lens gives
straight lines too.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from teleop_hardware.camera import LensModel


class FlatView:
    """A pinhole view of `hfov_deg` across, looking along the eye's axis, from one fisheye eye."""

    def __init__(self, lens: LensModel, width: int = 640, height: int = 400, hfov_deg: float = 100.0):
        if not 10.0 <= hfov_deg < 170.0:
            raise ValueError("a flat view's field of view must be between 10 and 170 degrees")
        self.lens, self.width, self.height = lens, width, height
        self.fp = fp = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
        u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
        x, y = (u - (width - 1) / 2.0) / fp, (v - (height - 1) / 2.0) / fp  # image axes: x right, y down
        theta = np.arctan(np.hypot(x, y))  # angle from the optical axis
        phi = np.arctan2(y, x)
        r = lens.focal * lens.distorted_angle(theta)
        self.map_x = (lens.cx + r * np.cos(phi)).astype(np.float32)
        self.map_y = (lens.cy + r * np.sin(phi)).astype(np.float32)

    def pixel_of(self, theta: float, phi: float) -> tuple[float, float]:
        """Where a ray `theta` off the axis, at angle `phi` in the image, lands in the flat view."""
        t = math.tan(theta)
        cx, cy = (self.width - 1) / 2.0, (self.height - 1) / 2.0
        return cx + self.fp * t * math.cos(phi), cy + self.fp * t * math.sin(phi)

    def render(self, eye: np.ndarray) -> np.ndarray:
        """The flat picture from one eye's image (any channel order; black outside the circle)."""
        return cv2.remap(eye, self.map_x, self.map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)


def left_eye(frame_image: np.ndarray, lens: LensModel) -> np.ndarray:
    """The left eye of a side-by-side stereo frame."""
    return frame_image[: lens.height, : lens.width]


def jpeg(rgb: np.ndarray, quality: int = 75) -> bytes:
    ok, data = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError("the picture could not be encoded")
    return data.tobytes()

"""A stereo camera whose picture says which way is which: in the left eye what is above
the horizon is red and below it blue; in the right eye what is to the left is green and
to the right white. A headset's picture of it shows up, down, left, right and which eye
got which half of the stream."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from teleop_cameras.test_pattern import TestPatternCamera, TestPatternConfig

RED, BLUE, GREEN, WHITE = (220, 40, 40), (40, 40, 220), (40, 220, 40), (230, 230, 230)


@dataclass(frozen=True)
class QuadrantCameraConfig(TestPatternConfig):
    """The eye size and rate."""

    eye_size: int = 240


class QuadrantCamera(TestPatternCamera):
    """The test pattern's camera, on the ideal 180-degree lens, with the two eyes' known halves."""

    Config = QuadrantCameraConfig

    def __init__(self, config: QuadrantCameraConfig):
        super().__init__(config)
        n = config.eye_size
        v, u = np.mgrid[0:n, 0:n].astype(float)
        du, dv = u - self.lens.cx, v - self.lens.cy
        inside = (np.hypot(du, dv) <= n / 2)[..., None]
        left = np.where((dv < 0)[..., None], RED, BLUE)  # up in the image is up in the world
        right = np.where((du < 0)[..., None], GREEN, WHITE)  # and left is left
        self._pair = np.concatenate([left * inside, right * inside], axis=1).astype(np.uint8)

    @classmethod
    def from_config(cls, config: QuadrantCameraConfig, robot=None) -> QuadrantCamera:
        return cls(config)

    def _image(self, number: int) -> np.ndarray:
        return self._pair.copy()

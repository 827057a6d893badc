"""A stereo camera whose picture says which way is which: in the left eye what is above
the horizon is red and below it blue; in the right eye what is to the left is green and
to the right white. A headset's picture of it shows up, down, left, right and which eye
got which half of the stream."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import numpy as np

from teleop_hardware.camera import LensModel, StereoCamera, StereoFrame

RED, BLUE, GREEN, WHITE = (220, 40, 40), (40, 40, 220), (40, 220, 40), (230, 230, 230)


@dataclass(frozen=True)
class QuadrantCameraConfig:
    """The eye size and rate."""

    eye_size: int = 240
    fps: float = 15.0


class QuadrantCamera(StereoCamera):
    """The two eyes' known halves, from its own thread, on the ideal 180-degree lens."""

    Config = QuadrantCameraConfig

    def __init__(self, config: QuadrantCameraConfig):
        super().__init__()
        self.config = config
        n = config.eye_size
        self.lens = LensModel.ideal(n)
        v, u = np.mgrid[0:n, 0:n].astype(float)
        du, dv = u - self.lens.cx, v - self.lens.cy
        inside = np.hypot(du, dv) <= n / 2
        left = np.where((dv < 0)[..., None], RED, BLUE)  # up in the image is up in the world
        right = np.where((du < 0)[..., None], GREEN, WHITE)  # and left is left
        self._pair = np.concatenate([left * inside[..., None], right * inside[..., None]], axis=1).astype(np.uint8)
        self._latest: StereoFrame | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @classmethod
    def from_config(cls, config: QuadrantCameraConfig, robot=None) -> QuadrantCamera:
        return cls(config)

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="quadrant-camera", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2)

    def latest(self) -> StereoFrame | None:
        return self._latest

    def _run(self) -> None:
        number = 0
        while not self._stop.wait(1.0 / self.config.fps):
            number += 1
            self._latest = StereoFrame(self._pair.copy(), number, time.time(), time.monotonic(), self.lens, 0.063)
            self._publish(self._latest)

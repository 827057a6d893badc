"""A stereo test pattern behind the camera contract: for a robot whose cameras are not
connected (a Spot on the bench, the Spot API simulator), so the server, the page, the
control loop and the e-stop run while the video shows a moving pattern, never a lie
about what the robot sees."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import numpy as np

from teleop_hardware.camera import LensModel, StereoCamera, StereoFrame


@dataclass(frozen=True)
class TestPatternConfig:
    """`--camera test-pattern`: the eye size and rate of the pattern."""

    eye_size: int = 480
    fps: float = 15.0
    # Grain that changes every frame, as a real scene's detail and sensor noise do: the
    # encoder then needs the bits a camera's picture needs (a plain pattern costs almost
    # none), which is what a test of bitrate adaptation must see.
    grain: int = 0  # amplitude, grey levels; 0: none


class TestPatternCamera(StereoCamera):
    """Grey eyes with a bar that sweeps round the image circle: plainly not a camera."""

    __test__ = False  # not a pytest class, whatever its name
    Config = TestPatternConfig

    def __init__(self, config: TestPatternConfig):
        super().__init__()
        self.config = config
        n = config.eye_size
        self.lens = LensModel(180.0, n, n, (n - 1) / 2, (n - 1) / 2, n / 2)
        v, u = np.mgrid[0:n, 0:n]
        # Each pixel's angle round the centre in 1/65536 turns, and the grey disc, made once:
        # the bar is then a wrapping integer sum and one comparison a frame, a millisecond
        # or so (a complex exponential per pixel took about 70 ms a frame, most of a core).
        turns = np.arctan2(v - n / 2, u - n / 2) / (2 * np.pi)
        self._angle = np.round(turns * 65536).astype(np.int64).astype(np.uint16)
        self._inside = np.hypot(v - n / 2, u - n / 2) < n / 2
        self._disc = np.where(self._inside, 70, 0).astype(np.uint8)
        self._latest: StereoFrame | None = None
        self._rng = np.random.default_rng(7)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @classmethod
    def from_config(cls, config: TestPatternConfig, robot=None) -> TestPatternCamera:
        return cls(config)

    def start(self) -> None:
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="test-pattern", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2)
            self._thread = None

    def latest(self) -> StereoFrame | None:
        return self._latest

    def _run(self) -> None:
        number = 0
        while not self._stop.wait(1.0 / self.config.fps):
            number += 1
            self._latest = StereoFrame(self._image(number), number, time.time(), time.monotonic(), self.lens, 0.063)
            self._publish(self._latest)

    def _image(self, number: int) -> np.ndarray:
        """Frame `number`'s side-by-side RGB picture."""
        eye = self._disc.copy()
        eye[self._sweep(number) & self._inside] = 200
        pair = np.concatenate([eye, eye], axis=1)
        if self.config.grain:
            grain = self._rng.integers(0, self.config.grain, pair.shape, dtype=np.uint8)
            pair = np.where(pair > 0, pair + grain, pair).astype(np.uint8)
        return np.repeat(pair[..., None], 3, axis=2)

    def _sweep(self, number: int) -> np.ndarray:
        """The bar: pixels within 0.15 rad of its angle (0.1 rad further each frame)."""
        half = round(0.15 / (2 * np.pi) * 65536)
        shift = np.uint16(round(half - number * 0.1 / (2 * np.pi) * 65536) % 65536)
        return (self._angle + shift) < 2 * half  # uint16: wraps round the turn by itself

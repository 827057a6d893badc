"""The simulated stereo fisheye pair: the `StereoCamera` backend that renders the sim
robot's state with MuJoCo on its own thread, at normal priority. At nice 5 the headset
page on the same CPU starved it into stale video, and physics kept real time worse, not
better (docs/performance.md)."""

from __future__ import annotations

import time
from dataclasses import dataclass

from teleop_core.realtime import RealTimeLoop
from teleop_hardware.camera import StereoCamera, StereoFrame
from teleop_hardware.equirect import PROJECTIONS


@dataclass(frozen=True)
class SimCameraConfig:
    """How `teleop serve --camera sim` renders the eyes."""

    eye_size: int = 960  # pixels per eye, square
    fps: float = 30.0

    def __post_init__(self):
        if not 32 <= self.eye_size <= 4096 or self.eye_size % 2:
            raise ValueError("eye_size must be an even number of pixels within 32..4096")
        if not 1 <= self.fps <= 120:
            raise ValueError("fps must be within 1..120")


class SimStereoCamera(StereoCamera):
    """Renders the sim robot's camera rig: both eyes into one side-by-side frame."""

    Config = SimCameraConfig

    def __init__(self, robot, eye_size: int = 960, fps: float = 30.0):
        super().__init__()
        self.robot = robot
        self.eye_size = eye_size
        self.fps = fps
        self._renderer = None
        self.projection = "fisheye"
        self._latest: StereoFrame | None = None
        self._loop: RealTimeLoop | None = None

    def offer_projection(self, projection: str) -> bool:
        """The renderer remaps its faces anyway: VR180 comes from the same remap (from the next render)."""
        if projection not in PROJECTIONS:
            return False
        self.projection = projection
        return True

    @classmethod
    def from_config(cls, config: SimCameraConfig, robot=None) -> SimStereoCamera:
        if robot is None or not hasattr(robot, "sim"):
            raise ValueError("the sim camera renders the simulated robot: use it with --robot sim")
        return cls(robot, eye_size=config.eye_size, fps=config.fps)

    def start(self) -> None:
        if self._loop is None:
            self._loop = RealTimeLoop(
                self._tick,
                1.0 / self.fps,
                "sim-camera",
                resync_after=1.0 / self.fps,
                on_exit=self._close_renderer,
                warn=False,
            )  # a camera slower than its rate just delivers fewer frames
            self._loop.start()

    def stop(self) -> None:
        if self._loop is not None:
            self._loop.stop()
            self._loop = None
        self._close_renderer()

    def latest(self) -> StereoFrame | None:
        return self._latest

    def capture(self) -> StereoFrame:
        """Render one stereo frame now, on the caller's thread (the camera thread's job
        when started; tests and snapshots call it directly)."""
        from sim.stereo_camera import StereoFisheyeRenderer

        if self._renderer is not None and self._renderer.projection != self.projection:
            self._close_renderer()
        if self._renderer is None:
            self._renderer = StereoFisheyeRenderer(self.robot.sim, self.eye_size, self.projection)
        capture_time = time.time()
        with self.robot.lock:
            self._renderer.load_state(self.robot.data)
        frame = self._renderer.render(capture_time)
        self._latest = frame
        return frame

    def _tick(self) -> None:
        self._publish(self.capture())

    def _close_renderer(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

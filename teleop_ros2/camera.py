"""A ROS 2 robot's cameras as a camera backend: `sensor_msgs/CompressedImage` (or `Image`)
topics over DDS, one side-by-side or one per eye, through the same pairing, resampling
and publishing as the USB cameras (teleop_cameras.usb_stereo).

`--camera ros2:TOPIC` (a side-by-side stream) or `ros2:LEFT,RIGHT`. The pair's lenses:
the calibration given (`--camera-calibration`, `teleop camera calibrate`), else, for a
pair of topics, their `camera_info` (teleop_ros2.camera_info; no frame is shown for up
to INFO_WAIT while it is awaited, as a wrong lens would put the domes' picture in the
wrong place), else each image circle taken as the ideal lens. Each eye's reader takes the
newest image; its capture time is the image's stamp where that is on this machine's
clock (within a second of it), else when it arrived.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from dataclasses import dataclass

import cv2
import numpy as np

from teleop_cameras.calibration import CalibrationError, IdealEyes, StereoCalibration
from teleop_cameras.usb_stereo import Capture, OpenCVStereoCamera
from teleop_core.ratelog import RateLimitedLog
from teleop_ros2.camera_info import info_key, info_topics, stereo_calibration

log = logging.getLogger(__name__)
rate_log = RateLimitedLog(log)

STAMP_TRUSTED = 1.0  # s: a stamp this close to this machine's clock is taken as the capture time
SILENT_AFTER = 2.0  # s without an image: the eye's fault
INFO_WAIT = 3.0  # s the first frame waits for the pair's camera_info before taking the ideal lens


@dataclass(frozen=True)
class Ros2CameraConfig:
    """`--camera ros2:TOPIC` or `ros2:LEFT,RIGHT`, with the DDS domain as camera options."""

    source: str = ""
    domain_id: int = 0
    loopback: bool = False
    raw: bool = False  # sensor_msgs/Image instead of CompressedImage
    calibration: str = ""
    camera_info: str = "auto"  # beside each image topic; `none`; or LEFT,RIGHT topics
    eye_size: int = 960
    fps: float = 30.0  # the pair's rate: eyes further apart than a frame are not paired

    def __post_init__(self):
        if not self.source:
            raise ValueError("the ROS 2 camera needs its topic: --camera ros2:TOPIC or ros2:LEFT,RIGHT")
        if not 32 <= self.eye_size <= 4096 or self.eye_size % 2:
            raise ValueError("eye_size must be an even number of pixels within 32..4096")


class _TopicReader:
    """One image topic on its own thread: the newest decoded image, its capture time."""

    def __init__(self, node, topic: str, raw: bool, on_frame):
        from teleop_dds import messages as m
        from teleop_dds.domain import SENSOR_DATA

        self.source, self.on_frame, self.raw = topic, on_frame, raw
        self.kind = m.Image if raw else m.CompressedImage
        from cyclonedds.core import InstanceState, ReadCondition, SampleState, ViewState, WaitSet

        self.reader = node.reader(topic, self.kind, SENSOR_DATA)
        # The thread sleeps until an image comes (or a tenth of a second passes), never polls.
        self._waitset = WaitSet(node.participant)
        self._waitset.attach(ReadCondition(self.reader, SampleState.Any | ViewState.Any | InstanceState.Any))
        self.latest: Capture | None = None
        self.recent: collections.deque[Capture] = collections.deque(maxlen=4)
        self.problem: str | None = f"no image on {topic} yet"
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"camera {topic}", daemon=True)
        self._count = 0
        self._heard = time.monotonic()

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=3)

    def _run(self) -> None:
        while not self._stop.is_set():
            samples = [s for s in self.reader.take(8) if isinstance(s, self.kind)]
            if not samples:
                if time.monotonic() - self._heard > SILENT_AFTER and self.latest is not None:
                    self.problem = f"no image on {self.source} for {time.monotonic() - self._heard:.0f} s"
                self._waitset.wait(100_000_000)  # ns
                continue
            msg = samples[-1]  # the newest wins; older ones are late already
            arrived = time.time()
            t0 = time.perf_counter()
            try:
                image = self._decode(msg)
            except ValueError as e:
                self.problem = f"{self.source}: {e}"
                rate_log.warning(f"decode {self.source}", "ROS 2 camera %s: %s", self.source, e)
                continue
            decode_ms = (time.perf_counter() - t0) * 1e3
            stamp = msg.header.stamp.seconds()
            captured = stamp if abs(stamp - arrived) < STAMP_TRUSTED else arrived
            self._count += 1
            self._heard = time.monotonic()
            self.problem = None
            self.latest = Capture(image, captured, self._count, 0.0, decode_ms, time.time())
            self.recent.append(self.latest)
            self.on_frame()

    def _decode(self, msg) -> np.ndarray:
        """The image as BGR (what the USB readers hand on)."""
        if not self.raw:
            image = cv2.imdecode(np.asarray(msg.data, np.uint8), cv2.IMREAD_COLOR)
            if image is None:
                raise ValueError(f"an image in format {msg.format!r} that does not decode")
            return image
        channels = {"rgb8": 3, "bgr8": 3, "mono8": 1}.get(msg.encoding)
        if channels is None:
            raise ValueError(f"image encoding {msg.encoding!r} (rgb8, bgr8 or mono8 are taken)")
        data = np.asarray(msg.data, np.uint8)
        if msg.step < msg.width * channels or data.size < msg.step * msg.height:
            raise ValueError(f"an image of {data.size} bytes for {msg.width}x{msg.height} at step {msg.step}")
        rows = data[: msg.step * msg.height].reshape(msg.height, msg.step)
        pixels = rows[:, : msg.width * channels].reshape(msg.height, msg.width, channels)
        if msg.encoding == "rgb8":
            return cv2.cvtColor(pixels, cv2.COLOR_RGB2BGR)
        return cv2.cvtColor(pixels, cv2.COLOR_GRAY2BGR) if channels == 1 else pixels.copy()


class Ros2StereoCamera(OpenCVStereoCamera):
    """The robot's stereo pair from its image topics."""

    Config = Ros2CameraConfig  # type: ignore[assignment]

    def __init__(self, config: Ros2CameraConfig):
        from teleop_dds.domain import DdsSettings, Node

        self._node = Node(DdsSettings(config.domain_id, config.loopback))
        self._raw = config.raw
        super().__init__(config)  # type: ignore[arg-type]
        reads_info = not self.side_by_side and not config.calibration and config.camera_info.strip() != "none"
        self._lens = _InfoLens(self._node, config, self.readers) if reads_info else None

    @property
    def problem(self) -> str | None:
        problems = [p for p in (super().problem, self._lens.problem if self._lens else None) if p]
        return "; ".join(problems) or None

    def start(self) -> None:
        if self._lens is not None:
            self._lens.since = time.monotonic()
        super().start()

    def _publish_pair(self, caps: list[Capture]) -> None:
        """A pair of topics with camera_info: the lens it gives first (none shown while it
        is awaited, or while it is one this build cannot resample)."""
        if self._lens is not None:
            if not self._lens.update(time.monotonic()):
                return
            if self._lens.changed:
                self.calibration = self._lens.calibration
                self._eyes = IdealEyes(self.calibration, self.config.eye_size) if self.calibration else None
                self._lens.changed = False
        super()._publish_pair(caps)

    def sources(self) -> list[str]:
        topics = [t.strip() for t in self.config.source.split(",") if t.strip()]
        if len(topics) not in (1, 2):
            raise ValueError(
                f"ros2 takes one side-by-side image topic or two, left then right (got {self.config.source!r})"
            )
        self.side_by_side = len(topics) == 1
        return topics

    def _make_reader(self, source: str):
        return _TopicReader(self._node, source, self._raw, self._wake)


class _InfoLens:
    """The pair's `camera_info`, read where the frames are paired: the newest of each, the
    calibration they make, and why there is none yet."""

    def __init__(self, node, config: Ros2CameraConfig, readers):
        from teleop_dds import messages as m
        from teleop_dds.domain import SENSOR_DATA

        self.topics = info_topics(config.camera_info, [r.source for r in readers])
        self._readers = [node.reader(t, m.CameraInfo, SENSOR_DATA) for t in self.topics]
        self._kind = m.CameraInfo
        self._latest: list = [None] * len(self.topics)
        self._seen: tuple | None = None
        self.since = time.monotonic()
        self.calibration: StereoCalibration | None = None
        self.changed = False
        self.problem: str | None = None
        self._warned = False

    def update(self, now: float) -> bool:
        """Take what came; False while no frame should be shown (awaited, or refused)."""
        for i, reader in enumerate(self._readers):
            got = [s for s in reader.take(4) if isinstance(s, self._kind)]
            if got:
                self._latest[i] = got[-1]
        if any(info is None for info in self._latest):
            missing = [t for t, info in zip(self.topics, self._latest) if info is None]
            if now - self.since < INFO_WAIT:
                self.problem = f"waiting for camera_info on {', '.join(missing)}"
                return False
            if not self._warned:
                log.warning("no camera_info on %s: each image circle is taken as the ideal lens", ", ".join(missing))
                self._warned = True
            self.problem = None
            return True
        key = tuple(info_key(info) for info in self._latest)
        if key != self._seen:
            self._seen = key
            try:
                self.calibration = stereo_calibration(*self._latest)
                self.problem = None
                self.changed = True
                log.info("the pair's lenses from camera_info on %s", ", ".join(self.topics))
            except CalibrationError as e:
                self.problem = f"camera_info: {e}"
                log.error("ROS 2 camera: %s", self.problem)
        return self.problem is None

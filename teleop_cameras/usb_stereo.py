"""Real stereo fisheye cameras through OpenCV, behind the camera contract: two UVC
devices (the paper's pair of ELP 180-degree cameras), one side-by-side stereo device,
or a recorded side-by-side file (tests, replays), all through the same code.

Each device is read by its own thread (a one-frame driver buffer, MJPG, the newest
frame wins, never a queue); the pairing thread matches the two eyes by capture time,
resamples them once to the ideal rectified equidistant eyes with the pair's
calibration (`teleop_cameras/calibration.py`), and publishes. A device that stops, unplugs or
returns garbage is said once, left to age (the server holds an operator whose video is
older than its limit), and opened again every second until it answers.
"""

from __future__ import annotations

import abc
import collections
import logging
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from teleop_cameras.calibration import IdealEyes, StereoCalibration
from teleop_core.ratelog import RateLimitedLog
from teleop_hardware.camera import LensModel, StereoCamera, StereoFrame

log = logging.getLogger(__name__)
rate_log = RateLimitedLog(log)

REOPEN_EVERY = 1.0  # s between attempts to open a device that is gone
DEFAULT_BASELINE = 0.065  # m, when no calibration says


@dataclass(frozen=True)
class UsbStereoConfig:
    """`--camera v4l2:/dev/video0,/dev/video2`, `--camera sbs:/dev/video0` or `--camera
    file:PATH`, with `--camera-calibration FILE`."""

    source: str = ""
    calibration: str = ""  # a `teleop camera calibrate` file; none: each image circle taken as ideal
    eye_size: int = 960  # pixels per eye of what the headset gets
    fps: float = 30.0
    width: int = 1280  # asked of each device (a side-by-side device: both eyes together)
    height: int = 720
    loop: bool = True  # a file plays again from the start

    def __post_init__(self):
        if not self.source:
            raise ValueError("the camera needs its source: --camera v4l2:DEV,DEV, sbs:DEV or file:PATH")
        if not 32 <= self.eye_size <= 4096 or self.eye_size % 2:
            raise ValueError("eye_size must be an even number of pixels within 32..4096")
        if not 1 <= self.fps <= 120:
            raise ValueError("fps must be within 1..120")


@dataclass
class Capture:
    """One eye's exposure as a reader hands it to the pairing: the image, when it was
    captured and decoded, and what reading it cost."""

    image: np.ndarray  # BGR, as decoded
    time: float  # wall clock at capture
    number: int
    grab_ms: float
    retrieve_ms: float
    decoded: float  # wall clock once decoded


class _Reader:
    """One device or file on its own thread: the newest decoded frame, its capture time."""

    def __init__(self, source: str, config: UsbStereoConfig, on_frame, is_file: bool = False):
        self.source, self.config, self.on_frame, self.is_file = source, config, on_frame, is_file
        self.latest: Capture | None = None
        self.recent: collections.deque[Capture] = collections.deque(maxlen=4)  # for pairing
        self.problem: str | None = "not opened yet"
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"camera {source}", daemon=True)
        self._count = 0

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=3)

    def _open(self):
        if self.is_file:
            if not Path(self.source).exists() and "%" not in self.source:
                raise OSError(f"no such file {self.source}")
            cap = cv2.VideoCapture(self.source)
        else:
            cap = cv2.VideoCapture(self.source, cv2.CAP_V4L2)
            cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter.fourcc(*"MJPG"))
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.config.width)
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.config.height)
            cap.set(cv2.CAP_PROP_FPS, self.config.fps)
            cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)  # the newest exposure, not a backlog
        if not cap.isOpened():
            cap.release()
            raise OSError(f"cannot open {self.source}")
        return cap

    def _run(self) -> None:
        cap = None
        period = 1.0 / self.config.fps
        next_t = time.monotonic()
        while not self._stop.is_set():
            if cap is None:
                try:
                    cap = self._open()
                    if self.problem:
                        log.info("camera %s opened", self.source)
                    self.problem = None
                    if self.is_file:
                        file_fps = cap.get(cv2.CAP_PROP_FPS)
                        period = 1.0 / (file_fps if 1 <= file_fps <= 120 else self.config.fps)
                except OSError as e:
                    self._fail(str(e))
                    self._stop.wait(REOPEN_EVERY)
                    continue
            if self.is_file:  # a recording plays at its own rate, as the camera did
                next_t += period
                self._stop.wait(max(0.0, next_t - time.monotonic()))
            t0 = time.perf_counter()
            grabbed = cap.grab()
            t = time.time() if self.is_file else _driver_time(cap)
            t1 = time.perf_counter()
            ok, img = cap.retrieve() if grabbed else (False, None)
            grab_ms, retrieve_ms = (t1 - t0) * 1e3, (time.perf_counter() - t1) * 1e3
            if not ok and self.is_file and self.config.loop and self._count:
                cap.set(cv2.CAP_PROP_POS_FRAMES, 0)  # the end: from the start again
                next_t = time.monotonic()
                continue
            if not ok or img is None or img.ndim != 3 or img.shape[0] < 16 or img.shape[1] < 16:
                self._fail(
                    "no frame (unplugged, stopped or garbage)" if not ok else f"bad frame {getattr(img, 'shape', None)}"
                )
                cap.release()
                cap = None
                self._stop.wait(REOPEN_EVERY)
                continue
            self._count += 1
            self.latest = Capture(img, t, self._count, grab_ms, retrieve_ms, time.time())
            self.recent.append(self.latest)
            self.on_frame()
        if cap is not None:
            cap.release()

    def _fail(self, why: str) -> None:
        if self.problem != why:
            log.error("camera %s: %s; trying again every %.0f s", self.source, why, REOPEN_EVERY)
        self.problem = why


def _driver_time(cap) -> float:
    """The frame's capture time on the wall clock: V4L2 stamps each buffer on the
    monotonic clock when the frame was captured, and OpenCV hands it on as the position
    (ms); a stamp that is not a recent monotonic time means the driver gives none, and
    the time of the grab stands in."""
    now_wall, now_mono = time.time(), time.monotonic()
    stamp = cap.get(cv2.CAP_PROP_POS_MSEC) / 1e3
    age = now_mono - stamp
    return now_wall - age if 0.0 <= age < 1.0 else now_wall


class OpenCVStereoCamera(StereoCamera):
    """The shared part: readers, pairing by capture time, the one resampling, publishing."""

    Config = UsbStereoConfig
    side_by_side = False  # one image holds both eyes (left | right)
    is_file = False

    def __init__(self, config: UsbStereoConfig):
        super().__init__()
        self.config = config
        self.calibration = StereoCalibration.load(Path(config.calibration)) if config.calibration else None
        self._eyes = IdealEyes(self.calibration, config.eye_size) if self.calibration else None
        self.lens = LensModel.ideal(config.eye_size)
        self.readers = [self._make_reader(s) for s in self.sources()]
        self._pair_problem: str | None = None
        self._latest: StereoFrame | None = None
        self._wakeup = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._published: tuple[int, ...] = ()
        self.last_raw: tuple[np.ndarray, np.ndarray] | None = None
        self._number = 0

    @classmethod
    def from_config(cls, config: UsbStereoConfig, robot=None) -> OpenCVStereoCamera:
        return cls(config)

    @abc.abstractmethod
    def sources(self) -> list[str]:
        """The devices or files this camera reads, in eye order."""

    def _make_reader(self, source: str):
        """The reader of one source: an OpenCV capture on its own thread. A backend with
        frames from elsewhere (a robot's image topics) gives its own, with the same
        `latest`, `recent`, `problem`, `start()` and `stop()`."""
        return _Reader(source, self.config, self._wake, self.is_file)

    @property
    def problem(self) -> str | None:
        """Why a device gives no frames now (None: all do)."""
        problems = [f"{r.source}: {r.problem}" for r in self.readers if r.problem]
        return "; ".join(problems) or None

    def fault(self) -> str | None:
        """A device that gives nothing, or frames that make no stereo frame (the reason)."""
        return self.problem or self._pair_problem

    def start(self) -> None:
        self._stop.clear()
        self._thread = threading.Thread(target=self._pair_loop, name="camera-pairing", daemon=True)
        self._thread.start()
        for r in self.readers:
            r.start()

    def stop(self) -> None:
        self._stop.set()
        self._wakeup.set()
        for r in self.readers:
            r.stop()
        if self._thread is not None:
            self._thread.join(timeout=3)
            self._thread = None

    def latest(self) -> StereoFrame | None:
        return self._latest

    def _wake(self) -> None:
        self._wakeup.set()

    def _pair_loop(self) -> None:
        while not self._stop.is_set():
            self._wakeup.wait(0.5)
            self._wakeup.clear()
            caps = self._pair()
            if caps is None:
                continue
            self._published = tuple(c.number for c in caps)
            try:
                self._publish_pair(caps)
                self._pair_problem = None
            except Exception as e:
                self._pair_problem = f"could not make a stereo frame: {e}"
                rate_log.exception("pair", "could not make a stereo frame")

    def _pair(self) -> list[Capture] | None:
        """The eyes' exposures that belong together: the newest of the eye that is behind,
        and the other eye's capture nearest it in time. Two free-running cameras at one
        rate are never more than half a frame from their nearest; a pair further apart
        than a frame (an eye stalled or gone) is not shown: the video ages and the server
        holds, rather than show the eyes out of step."""
        newest = [r.latest for r in self.readers]
        if any(c is None for c in newest):
            return None
        if len(newest) == 1:
            return None if (newest[0].number,) == self._published else newest
        behind = min(range(len(newest)), key=lambda i: newest[i].time)
        anchor = newest[behind]
        caps = [
            anchor if i == behind else min(list(r.recent), key=lambda c: abs(c.time - anchor.time))
            for i, r in enumerate(self.readers)
        ]
        if self._published and any(c.number <= p for c, p in zip(caps, self._published)):
            return None  # shown already: wait for newer exposures
        if max(c.time for c in caps) - min(c.time for c in caps) > 1.0 / self.config.fps:
            return None
        return caps

    def _publish_pair(self, caps: list[Capture]) -> None:
        paired = time.time()  # the newest eye's decode done and its partner found
        t0 = time.perf_counter()
        if self.side_by_side:
            img = caps[0].image
            half = img.shape[1] // 2
            left, right = img[:, :half], img[:, half : 2 * half]
        else:
            left, right = caps[0].image, caps[1].image
        self.last_raw = (left, right)  # the raw eyes, for the calibration walk-through
        if self._eyes is not None:
            if (left.shape[1], left.shape[0]) != self._eyes.calibration.image_size:
                got = f"{left.shape[1]}x{left.shape[0]}"
                raise ValueError(f"the cameras give {got}, the calibration is for {self._eyes.calibration.image_size}")
            sbs = self._eyes(left, right)
        else:
            sbs = np.hstack([_centre_square(e, self.config.eye_size) for e in (left, right)])
        t1 = time.perf_counter()
        rgb = cv2.cvtColor(sbs, cv2.COLOR_BGR2RGB)
        t2 = time.perf_counter()
        self._number += 1
        capture, newest = min(c.time for c in caps), max(c.time for c in caps)
        frame = StereoFrame(
            image=rgb,
            frame_number=self._number,
            capture_time=capture,
            sim_time=capture,
            lens=self.lens,
            baseline=self.calibration.baseline if self.calibration else DEFAULT_BASELINE,
            timing={
                "grab_ms": max(c.grab_ms for c in caps),
                "retrieve_ms": max(c.retrieve_ms for c in caps),
                "pair_ms": (paired - max(c.decoded for c in caps)) * 1e3,  # both decoded -> paired
                "remap_ms": (t1 - t0) * 1e3,
                "convert_ms": (t2 - t1) * 1e3,
                "eyes_apart_ms": (newest - capture) * 1e3,
                "capture_to_ready_ms": (time.time() - capture) * 1e3,
            },
        )
        self._latest = frame
        self._publish(frame)


def _centre_square(eye: np.ndarray, size: int) -> np.ndarray:
    """Uncalibrated: the image circle across the short side, taken as the ideal lens."""
    h, w = eye.shape[:2]
    s = min(h, w)
    y, x = (h - s) // 2, (w - s) // 2
    return cv2.resize(eye[y : y + s, x : x + s], (size, size), interpolation=cv2.INTER_AREA)


class V4L2PairCamera(OpenCVStereoCamera):
    """`--camera v4l2:/dev/video0,/dev/video2`: two UVC devices, left first."""

    def sources(self) -> list[str]:
        devices = [d.strip() for d in self.config.source.split(",") if d.strip()]
        if len(devices) != 2:
            raise ValueError(f"v4l2 takes two devices, left then right (got {self.config.source!r})")
        return devices


class SideBySideCamera(OpenCVStereoCamera):
    """`--camera sbs:/dev/video0`: one stereo device giving both eyes side by side."""

    side_by_side = True

    def sources(self) -> list[str]:
        return [self.config.source]


class FileStereoCamera(OpenCVStereoCamera):
    """`--camera file:PATH`: a recorded side-by-side video (or an image sequence such as
    `frames/%04d.png`), or `file:LEFT,RIGHT`, one recording per eye, through the same
    capture code (one reader each, paired by capture time), at the files' frame rate."""

    is_file = True

    def sources(self) -> list[str]:
        files = [f.strip() for f in self.config.source.split(",") if f.strip()]
        if len(files) not in (1, 2):
            raise ValueError(
                f"file takes one side-by-side recording or two, left then right (got {self.config.source!r})"
            )
        self.side_by_side = len(files) == 1
        return files

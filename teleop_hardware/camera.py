"""The stereo camera contract: the newest side-by-side fisheye frame, its capture time,
each eye's lens and the baseline. The sim's renderer and real USB fisheye pairs are
backends of it; the video stream and the headset's domes depend only on this.
"""

from __future__ import annotations

import abc
import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class LensModel:
    """One eye's fisheye in pixels of that eye's image: r = f * d(theta).

    With no `distortion` it is the ideal equidistant lens (d(theta) = theta) that the
    domes draw; with Kannala-Brandt k1..k4 it is a calibrated real lens,
    d(theta) = theta + k1 theta^3 + k2 theta^5 + k3 theta^7 + k4 theta^9.
    """

    fov_deg: float
    width: int
    height: int
    cx: float
    cy: float
    radius: float  # image radius that corresponds to fov/2
    distortion: tuple[float, ...] = ()  # Kannala-Brandt k1..k4, or () for the ideal lens

    def __post_init__(self):
        if self.distortion and len(self.distortion) != 4:
            raise ValueError("Kannala-Brandt distortion has four coefficients (k1..k4)")
        values = (self.fov_deg, self.cx, self.cy, self.radius, *self.distortion)
        if not all(np.isfinite(values)) or self.radius <= 0 or not 0 < self.fov_deg <= 360:
            raise ValueError(f"lens parameters must be finite and positive: {self}")

    @classmethod
    def ideal(cls, eye_size: int, fov_deg: float = 180.0) -> LensModel:
        """The ideal equidistant lens the domes draw; its image circle fills the square eye."""
        c = (eye_size - 1) / 2.0
        return cls(fov_deg=fov_deg, width=eye_size, height=eye_size, cx=c, cy=c, radius=eye_size / 2.0)

    @property
    def model(self) -> str:
        return "kannala-brandt" if self.distortion else "equidistant"

    def distorted_angle(self, theta):
        """d(theta): the angle the lens maps to radius r = f * d(theta)."""
        theta = np.asarray(theta, dtype=float)
        d = theta.copy()
        for i, k in enumerate(self.distortion):
            d = d + k * theta ** (2 * i + 3)
        return d

    @property
    def focal(self) -> float:
        """f in r = f * d(theta) (pixels per radian)."""
        return float(self.radius / self.distorted_angle(np.deg2rad(self.fov_deg / 2.0)))

    def to_dict(self) -> dict:
        return {
            "model": self.model,
            "fov_deg": self.fov_deg,
            "width": self.width,
            "height": self.height,
            "cx": self.cx,
            "cy": self.cy,
            "radius": self.radius,
            "focal": self.focal,
            "distortion": list(self.distortion),
        }


@dataclass(frozen=True)
class CameraMount:
    """Where the two eyes sit on the robot's body: each eye's position in the body frame
    and their common orientation (eye frame x forward, y left, z up). A drawing that must
    land where the camera sees a point (the arm's preview) needs it beside the lens."""

    left: tuple[float, float, float]
    right: tuple[float, float, float]
    rotation: tuple[tuple[float, ...], ...] = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))

    @classmethod
    def centred(cls, midpoint, baseline: float, pitch_deg: float = 0.0) -> CameraMount:
        """A level pair across the body's y axis, `baseline` apart, tilted down by `pitch_deg`."""
        mid = np.asarray(midpoint, float)
        half = np.array([0.0, baseline / 2.0, 0.0])
        p = np.deg2rad(pitch_deg)
        c, s = float(np.cos(p)), float(np.sin(p))
        rot = ((c, 0.0, s), (0.0, 1.0, 0.0), (-s, 0.0, c))
        return cls(tuple((mid + half).tolist()), tuple((mid - half).tolist()), rot)

    def eye(self, side: str) -> tuple[np.ndarray, np.ndarray]:
        """(position, rotation) of one eye ("left" or "right") in the body frame."""
        return np.asarray(self.left if side == "left" else self.right, float), np.asarray(self.rotation, float)

    def to_dict(self) -> dict:
        return {"left": list(self.left), "right": list(self.right), "rotation": [list(r) for r in self.rotation]}


@dataclass(frozen=True)
class StereoFrame:
    """One side-by-side stereo capture (left | right), RGB uint8, H x 2W x 3."""

    image: np.ndarray
    frame_number: int
    capture_time: float  # time.time() at capture (exposure), seconds
    sim_time: float  # the source's own clock: sim time, or the driver's timestamp
    lens: LensModel  # the left eye's lens
    baseline: float  # m between the eyes
    lens_right: LensModel | None = None  # None: the same as the left
    timing: dict = field(default_factory=dict)  # how the frame was made, ms (render, remap)
    mount: CameraMount | None = None  # None: the robot's nominal mount (hardware.description)
    # "fisheye": each eye as its lens saw it; "vr180": already resampled to the equirect eye
    # (teleop_hardware.equirect) by a backend that resamples anyway, the lenses saying what saw it.
    projection: str = "fisheye"

    @property
    def lenses(self) -> tuple[LensModel, LensModel]:
        return self.lens, self.lens_right or self.lens


FrameListener = Callable[[StereoFrame], None]


class StereoCamera(abc.ABC):
    """A stereo fisheye pair: newest frame wins, listeners hear of each new one."""

    def __init__(self):
        self._listeners: list[FrameListener] = []
        self._listeners_lock = threading.Lock()

    @abc.abstractmethod
    def start(self) -> None:
        """Start capturing on the backend's own thread."""

    @abc.abstractmethod
    def stop(self) -> None:
        """Stop capturing and release the devices."""

    @abc.abstractmethod
    def latest(self) -> StereoFrame | None:
        """The newest frame (latest wins; never a queue), or None before the first."""

    def offer_projection(self, projection: str) -> bool:
        """Deliver each eye in `projection` ("vr180": teleop_hardware.equirect) from the next
        frame on, where the backend resamples anyway and so can at no extra cost; False where
        it cannot (the stream then resamples the fisheye itself)."""
        return projection == "fisheye"

    def fault(self) -> str | None:
        """Why no frame comes now (a device unplugged, a calibration for another size), or
        None: what a failed start says as its reason."""
        return None

    def add_listener(self, fn: FrameListener) -> None:
        """fn(frame) runs on the capture thread for every new frame; keep it short."""
        with self._listeners_lock:
            self._listeners.append(fn)

    def _publish(self, frame: StereoFrame) -> None:
        """For backends: hand a new frame to every listener; one that raises is logged."""
        with self._listeners_lock:
            listeners = list(self._listeners)
        for fn in listeners:
            try:
                fn(frame)
            except Exception:
                log.exception("frame listener failed")

"""Stereo fisheye calibration and the one resampling that makes a real pair look like
the ideal lens the headset's domes draw.

A real USB fisheye is not the ideal equidistant lens, and two of them on a mount are
never exactly parallel. OpenCV's fisheye model (Kannala-Brandt: r = f * d(theta),
d(theta) = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)) is fitted per
eye, then the rotation and baseline between the eyes. Each eye is then resampled once
per frame, by one precomputed `cv2.remap`, to the ideal equidistant 180-degree image
with half the rotation between the eyes taken out of each: both eyes share one
orientation, so a point at infinity lands on the same pixel in both, and the domes and
the video stream stay exactly as they are for the simulated cameras.

Why resample on the server rather than send the model to the page: the remap costs a
few milliseconds per eye on the CPU (measured in `teleop bench camera`), the page's
domes stay one shader for every camera, and the rotation between the eyes, which the
domes cannot undo per pixel, is removed where the full model is known.

Frames: OpenCV's camera frame (x right, y down, z forward); `R`, `T` map a point from
the left eye's frame to the right's (x_right = R x_left + T), as `cv2.fisheye.stereoCalibrate`.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from teleop_hardware.camera import LensModel

CALIBRATION_VERSION = 1
FISHEYE_FLAGS = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW
TERMINATION = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-10)


class CalibrationError(ValueError):
    """A calibration that cannot be made or loaded, with the reason."""


@dataclass(frozen=True)
class EyeCalibration:
    """One eye: camera matrix K (fx, fy, cx, cy; no skew), Kannala-Brandt k1..k4, its RMS."""

    K: np.ndarray
    D: np.ndarray
    rms: float

    def __post_init__(self):
        K, D = np.asarray(self.K, float), np.asarray(self.D, float).reshape(-1)
        if K.shape != (3, 3) or D.shape != (4,) or not (np.all(np.isfinite(K)) and np.all(np.isfinite(D))):
            raise CalibrationError("an eye needs a finite 3x3 camera matrix and four distortion coefficients")
        if K[0, 0] <= 0 or K[1, 1] <= 0:
            raise CalibrationError("focal lengths must be positive")
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "D", D)

    @property
    def focal(self) -> float:
        return float((self.K[0, 0] + self.K[1, 1]) / 2.0)

    @property
    def principal_point(self) -> tuple[float, float]:
        return float(self.K[0, 2]), float(self.K[1, 2])

    def project(self, rays: np.ndarray) -> np.ndarray:
        """Pixels (..., 2) of unit rays (..., 3) in this eye's frame (any angle below 180 degrees)."""
        x, y, z = rays[..., 0], rays[..., 1], rays[..., 2]
        r = np.hypot(x, y)
        theta = np.arctan2(r, z)
        t2 = theta * theta
        k1, k2, k3, k4 = self.D
        d = theta * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
        scale = np.where(r > 1e-12, d / np.maximum(r, 1e-12), 1.0)
        u = self.K[0, 0] * x * scale + self.K[0, 2]
        v = self.K[1, 1] * y * scale + self.K[1, 2]
        return np.stack([u, v], axis=-1)

    def to_dict(self) -> dict:
        return {"K": self.K.tolist(), "D": self.D.tolist(), "rms_px": self.rms}


@dataclass(frozen=True)
class StereoCalibration:
    """A calibrated pair: each eye, the rotation and translation between them, the sizes."""

    image_size: tuple[int, int]  # (width, height) of each eye's raw image
    left: EyeCalibration
    right: EyeCalibration
    R: np.ndarray  # left -> right rotation
    T: np.ndarray  # left -> right translation, m
    rms: float  # the stereo fit's reprojection RMS, px
    views: int = 0

    def __post_init__(self):
        R, T = np.asarray(self.R, float), np.asarray(self.T, float).reshape(-1)
        if R.shape != (3, 3) or T.shape != (3,) or not (np.all(np.isfinite(R)) and np.all(np.isfinite(T))):
            raise CalibrationError("the pair needs a finite 3x3 rotation and a translation")
        if abs(np.linalg.det(R) - 1.0) > 1e-6 or np.abs(R @ R.T - np.eye(3)).max() > 1e-6:
            raise CalibrationError("R between the eyes is not a rotation")
        w, h = (int(v) for v in self.image_size)
        if w <= 0 or h <= 0:
            raise CalibrationError("image size must be positive")
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "T", T)
        object.__setattr__(self, "image_size", (w, h))

    @property
    def baseline(self) -> float:
        return float(np.linalg.norm(self.T))

    @property
    def eye_rotation_deg(self) -> float:
        """The angle between the two eyes' orientations."""
        return float(np.rad2deg(np.linalg.norm(cv2.Rodrigues(self.R)[0])))

    def to_dict(self) -> dict:
        return {
            "version": CALIBRATION_VERSION,
            "model": "opencv-fisheye (kannala-brandt)",
            "image_size": list(self.image_size),
            "left": self.left.to_dict(),
            "right": self.right.to_dict(),
            "R": self.R.tolist(),
            "T_m": self.T.tolist(),
            "rms_px": self.rms,
            "views": self.views,
            "baseline_m": self.baseline,
            "eye_rotation_deg": self.eye_rotation_deg,
        }

    @classmethod
    def from_dict(cls, d: dict) -> StereoCalibration:
        if not isinstance(d, dict) or d.get("version") != CALIBRATION_VERSION:
            got = d.get("version") if isinstance(d, dict) else type(d).__name__
            raise CalibrationError(f"calibration file version {got!r}; this build reads version {CALIBRATION_VERSION}")
        try:
            return cls(
                image_size=tuple(d["image_size"]),
                left=EyeCalibration(np.array(d["left"]["K"]), np.array(d["left"]["D"]), float(d["left"]["rms_px"])),
                right=EyeCalibration(np.array(d["right"]["K"]), np.array(d["right"]["D"]), float(d["right"]["rms_px"])),
                R=np.array(d["R"]),
                T=np.array(d["T_m"]),
                rms=float(d["rms_px"]),
                views=int(d.get("views", 0)),
            )
        except (KeyError, TypeError, ValueError) as e:
            if isinstance(e, CalibrationError):
                raise
            raise CalibrationError(f"calibration file is incomplete or malformed: {e}") from e

    def save(self, path: Path) -> None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_dict(), indent=1) + "\n")

    @classmethod
    def load(cls, path: Path) -> StereoCalibration:
        try:
            data = json.loads(Path(path).read_text())
        except (OSError, ValueError) as e:
            raise CalibrationError(f"cannot read the calibration {path}: {e}") from e
        return cls.from_dict(data)


def _as_fisheye_points(points: list[np.ndarray], dims: int) -> list[np.ndarray]:
    return [np.asarray(p, np.float64).reshape(-1, 1, dims) for p in points]


def calibrate_pair(
    object_points: list[np.ndarray],
    left_points: list[np.ndarray],
    right_points: list[np.ndarray],
    image_size: tuple[int, int],
) -> StereoCalibration:
    """Fit each eye, then the pair, from views of a target seen by both eyes.

    `object_points[i]` are the target's corners (N x 3, m, in the target's frame) and
    `left_points[i]`, `right_points[i]` where each eye saw them (N x 2, px).
    """
    n = len(object_points)
    if n < 5 or len(left_points) != n or len(right_points) != n:
        raise CalibrationError(f"a pair calibration needs at least 5 views seen by both eyes (got {n})")
    obj = _as_fisheye_points(object_points, 3)
    left, right = _as_fisheye_points(left_points, 2), _as_fisheye_points(right_points, 2)
    eyes = [_fit_eye(name, obj, pts, image_size) for name, pts in (("left", left), ("right", right))]
    try:
        rms, _, _, _, _, R, T, *_ = cv2.fisheye.stereoCalibrate(
            obj,
            left,
            right,
            eyes[0].K.copy(),
            eyes[0].D.reshape(4, 1).copy(),
            eyes[1].K.copy(),
            eyes[1].D.reshape(4, 1).copy(),
            tuple(image_size),
            flags=cv2.fisheye.CALIB_FIX_INTRINSIC,
            criteria=TERMINATION,
        )
    except cv2.error as e:
        raise CalibrationError(f"the pair did not calibrate: {e}") from e
    return StereoCalibration(tuple(image_size), eyes[0], eyes[1], R, T.reshape(3), float(rms), views=n)


def _fit_eye(name: str, obj: list[np.ndarray], pts: list[np.ndarray], image_size: tuple[int, int]) -> EyeCalibration:
    """One eye's lens. OpenCV starts each view's pose from its points undistorted with the
    current guess, and a guess far from the lens cannot undistort points near the rim:
    so fit the views near the centre first, from a 180-degree circle across the short
    side, then add views outward a few at a time, each fit starting from the last."""
    w, h = image_size
    f0 = min(w, h) / 2.0 / (math.pi / 2.0)
    K = np.array([[f0, 0.0, (w - 1) / 2.0], [0.0, f0, (h - 1) / 2.0], [0.0, 0.0, 1.0]])
    D = np.zeros((4, 1))
    centre = np.array([(w - 1) / 2.0, (h - 1) / 2.0])
    reach = [float(np.linalg.norm(p.reshape(-1, 2) - centre, axis=1).max()) for p in pts]
    order = sorted(range(len(pts)), key=reach.__getitem__)
    n = max(3, sum(r < 0.5 * min(w, h) / 2.0 for r in reach))
    step = max(1, len(pts) // 8)
    while True:
        views = order[: min(n, len(pts))]
        try:
            rms, K, D, _, _ = cv2.fisheye.calibrate(
                [obj[i] for i in views],
                [pts[i] for i in views],
                tuple(image_size),
                K,
                D,
                flags=FISHEYE_FLAGS | cv2.fisheye.CALIB_USE_INTRINSIC_GUESS,
                criteria=TERMINATION,
            )
        except cv2.error as e:
            raise CalibrationError(
                f"the {name} eye did not calibrate with {len(views)} views (too few, too similar, or "
                f"corners found wrongly?): {str(e).strip().splitlines()[-1]}"
            ) from e
        if len(views) == len(pts):
            return EyeCalibration(K, D, float(rms))
        n += step


def half_rotations(R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotations taking each eye's rays into one shared orientation, half the way each:
    a direction d seen as d_l by the left eye and R d_l by the right lands on the same
    shared direction from both (`rect_left @ d_l == rect_right @ (R @ d_l)`)."""
    half = cv2.Rodrigues(cv2.Rodrigues(np.asarray(R, float))[0] / 2.0)[0]
    return half, half.T


class IdealEyes:
    """Resamples a calibrated pair to two ideal, rectified equidistant eyes (side by
    side), with one precomputed `cv2.remap` per eye."""

    def __init__(self, calibration: StereoCalibration, eye_size: int, fov_deg: float = 180.0):
        self.calibration = calibration
        self.lens = LensModel.ideal(eye_size, fov_deg)
        rect_left, rect_right = half_rotations(calibration.R)
        self.maps = [
            ideal_maps(calibration.left, rect_left, self.lens),
            ideal_maps(calibration.right, rect_right, self.lens),
        ]
        self.eye_size = eye_size

    def __call__(self, left: np.ndarray, right: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Both eyes' raw images -> one side-by-side ideal frame (H x 2H x C)."""
        s = self.eye_size
        if out is None:
            out = np.empty((s, 2 * s) + left.shape[2:], left.dtype)
        for k, (img, (mx, my)) in enumerate(zip((left, right), self.maps)):
            cv2.remap(img, mx, my, cv2.INTER_LINEAR, dst=out[:, k * s : (k + 1) * s], borderMode=cv2.BORDER_CONSTANT)
        return out


def ideal_maps(eye: EyeCalibration, rect: np.ndarray, lens: LensModel) -> tuple[np.ndarray, np.ndarray]:
    """For each pixel of the ideal equidistant image `lens` (a shared, rectified
    orientation), where to sample the raw eye image; outside the image circle: off the
    image (black)."""
    u, v = np.meshgrid(np.arange(lens.width, dtype=np.float64), np.arange(lens.height, dtype=np.float64))
    du, dv = u - lens.cx, v - lens.cy
    theta = np.hypot(du, dv) / lens.focal
    phi = np.arctan2(dv, du)
    st = np.sin(theta)
    shared = np.stack([st * np.cos(phi), st * np.sin(phi), np.cos(theta)], axis=-1)
    rays = shared @ rect  # rect.T @ ray for every pixel: the shared frame back to the eye's
    px = eye.project(rays)
    outside = theta > math.radians(lens.fov_deg / 2.0)
    px[outside] = -1.0
    return px[..., 0].astype(np.float32), px[..., 1].astype(np.float32)

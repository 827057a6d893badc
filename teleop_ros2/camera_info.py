"""A ROS 2 stereo pair's lenses from its `sensor_msgs/CameraInfo`: the calibration the
USB cameras load from a file, read from the topics a camera driver publishes beside its
images, so a robot's own calibration is used without copying it by hand.

ROS's conventions: the info is the image topic's sibling (`left/image_raw` and
`left/camera_info`; a transport's suffix such as `/compressed` is not part of the base
name). A fisheye lens is `distortion_model = "equidistant"` with four coefficients (the
Kannala-Brandt k1..k4 OpenCV's fisheye model takes); `k` is the camera matrix; for a
stereo pair, `r` rotates each camera's frame into the pair's rectified one and the right
camera's `p` holds `Tx = -fx' * baseline`. A camera matrix of zeros is ROS's
"uncalibrated": then each image circle is taken as the ideal lens, as without a file.
"""

from __future__ import annotations

import numpy as np

from teleop_cameras.calibration import CalibrationError, EyeCalibration, StereoCalibration

FISHEYE_MODELS = ("equidistant", "fisheye", "kannala_brandt")
DEFAULT_BASELINE = 0.065  # m, when the right camera's projection does not say


def info_topic(image_topic: str) -> str:
    """The `camera_info` topic beside an image topic (ROS's image_transport convention)."""
    base = image_topic.strip().rstrip("/")
    for transport in ("/compressed", "/compressedDepth", "/theora"):
        if base.endswith(transport):
            base = base[: -len(transport)]
            break
    head, _, _ = base.rpartition("/")
    return f"{head}/camera_info" if head else "camera_info"


def info_topics(option: str, image_topics: list[str]) -> list[str]:
    """The info topics a `camera_info` option names: `auto` (beside each image topic),
    `none`, or `LEFT,RIGHT`."""
    option = option.strip()
    if option == "none":
        return []
    if option == "auto":
        return [info_topic(t) for t in image_topics]
    topics = [t.strip() for t in option.split(",") if t.strip()]
    if len(topics) != 2:
        raise ValueError(f"camera_info takes auto, none, or LEFT,RIGHT topics (got {option!r})")
    return topics


def _eye(info, name: str) -> EyeCalibration | None:
    k = np.asarray(info.k, float).reshape(3, 3)
    if not np.any(k):
        return None  # ROS's uncalibrated camera
    model = str(info.distortion_model).strip().lower()
    d = np.asarray(info.d, float).reshape(-1)
    if model not in FISHEYE_MODELS:
        raise CalibrationError(
            f"the {name} camera_info's distortion model is {info.distortion_model!r}; a fisheye pair needs "
            f"'equidistant' (k1..k4): give its calibration with --camera-calibration or camera_info=none"
        )
    if d.size == 0:
        d = np.zeros(4)
    if d.size != 4:
        raise CalibrationError(f"the {name} camera_info has {d.size} equidistant coefficients, not 4")
    if abs(k[0, 1]) > 1e-9:
        raise CalibrationError(f"the {name} camera_info has skew, which the fisheye model does not take")
    return EyeCalibration(k, d, rms=0.0)


def _rotation(info) -> np.ndarray:
    r = np.asarray(info.r, float).reshape(3, 3)
    return np.eye(3) if not np.any(r) else r


def stereo_calibration(left, right) -> StereoCalibration | None:
    """The pair from its two `CameraInfo` (None: uncalibrated, take the ideal lens).

    Both eyes' rectified frames differ by the baseline along x, so a point seen in the
    left camera's frame is, in the right's, `R_r^T (R_l x + [Tx / fx', 0, 0])`.
    """
    eyes = [_eye(left, "left"), _eye(right, "right")]
    if eyes[0] is None or eyes[1] is None:
        if eyes[0] is not eyes[1]:
            raise CalibrationError("one camera_info of the pair is calibrated and the other is not")
        return None
    size = (int(left.width), int(left.height))
    if size != (int(right.width), int(right.height)):
        raise CalibrationError(f"the pair's camera_info give two image sizes: {size} and {(right.width, right.height)}")
    r_left, r_right = _rotation(left), _rotation(right)
    p = np.asarray(right.p, float).reshape(3, 4)
    offset = p[0, 3] / p[0, 0] if p[0, 0] > 0 and p[0, 3] != 0 else -DEFAULT_BASELINE
    R = r_right.T @ r_left
    T = r_right.T @ np.array([offset, 0.0, 0.0])
    return StereoCalibration(size, eyes[0], eyes[1], R, T, rms=0.0)


def info_key(info) -> tuple:
    """What of an info makes the lens (a repeated info is not a new calibration)."""
    return (
        int(info.width),
        int(info.height),
        str(info.distortion_model),
        tuple(info.d),
        tuple(info.k),
        tuple(info.r),
        tuple(info.p),
    )

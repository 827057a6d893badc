"""The stream's VR180 projection (`teleop_webrtc.vr180`): what the lens saw in a
direction lands where that direction is in the equirect eye, through a calibrated
lens's distortion too, and each eye stays in its own half."""

import math
import time

import numpy as np
import pytest

from teleop_hardware.camera import LensModel, StereoCamera, StereoFrame
from teleop_webrtc import frame_marker
from teleop_webrtc.video_track import FrameSource
from teleop_webrtc.vr180 import Vr180Resampler

EYE = 256
IDEAL = LensModel(180.0, EYE, EYE, (EYE - 1) / 2, (EYE - 1) / 2, EYE / 2)
CALIBRATED = LensModel(190.0, EYE, EYE, 130.2, 125.7, EYE / 2, (-0.02, 0.003, 0.0, 0.0))
# Eye frame: x forward, y left, z up.
DIRECTIONS = [(1, 0, 0), (1, -1.7, 0), (1, 0.6, 0.7), (0.2, -0.3, -1.0), (0.3, 1.0, 0.4)]


def unit(d) -> np.ndarray:
    d = np.asarray(d, float)
    return d / np.linalg.norm(d)


def fisheye_pixel(lens: LensModel, d) -> tuple[float, float]:
    """Where the lens images direction d: r = f * d(theta), x right, y down."""
    d = unit(d)
    theta = math.acos(d[0])
    phi = math.atan2(-d[2], -d[1])
    r = lens.focal * float(lens.distorted_angle(theta))
    return lens.cx + r * math.cos(phi), lens.cy + r * math.sin(phi)


def equirect_pixel(size: int, d) -> tuple[float, float]:
    d = unit(d)
    lon, lat = math.atan2(-d[1], d[0]), math.atan2(d[2], math.hypot(d[0], d[1]))
    f, c = size / math.pi, (size - 1) / 2
    return c + f * lon, c - f * lat


def paint(image: np.ndarray, x0: int, centre: tuple[float, float], colour: tuple[int, int, int]) -> None:
    v, u = np.mgrid[0 : image.shape[0], 0:EYE]
    near = np.hypot(u - centre[0], v - centre[1]) <= 3.0
    image[:, x0 : x0 + EYE][near] = colour


def centroid(image: np.ndarray, colour: tuple[int, int, int]) -> tuple[float, float] | None:
    hit = np.all(np.abs(image.astype(int) - colour) < 60, axis=-1)
    if hit.sum() < 3:
        return None
    v, u = np.nonzero(hit)
    return float(u.mean()), float(v.mean())


@pytest.mark.parametrize("lens", [IDEAL, CALIBRATED], ids=["ideal", "calibrated"])
def test_what_the_lens_saw_lands_where_its_direction_is_in_the_vr180_eye(lens):
    resampler = Vr180Resampler((lens, lens), size=EYE)
    for d in DIRECTIONS:
        frame = np.zeros((EYE, 2 * EYE, 3), np.uint8)
        paint(frame, 0, fisheye_pixel(lens, d), (255, 0, 0))
        paint(frame, EYE, fisheye_pixel(lens, d), (0, 0, 255))
        out = resampler.resample(frame)
        assert out.shape == (EYE, 2 * EYE, 3)
        ex, ey = equirect_pixel(EYE, d)
        left, right = centroid(out[:, :EYE], (255, 0, 0)), centroid(out[:, EYE:], (0, 0, 255))
        assert left is not None and right is not None, d
        # Within a pixel and a half; ignoring the calibrated lens's distortion is 4 px off at 80 degrees.
        assert math.dist(left, (ex, ey)) < 1.5, (d, left, (ex, ey))
        assert math.dist(right, (ex, ey)) < 1.5, (d, right, (ex, ey))
        # Each eye in its own half: the left eye's dot never shows in the right one's.
        assert centroid(out[:, EYE:], (255, 0, 0)) is None and centroid(out[:, :EYE], (0, 0, 255)) is None


def test_outside_the_lens_field_is_black():
    narrow = LensModel(120.0, EYE, EYE, (EYE - 1) / 2, (EYE - 1) / 2, EYE / 2)
    out = Vr180Resampler((narrow, narrow), size=EYE).resample(np.full((EYE, 2 * EYE, 3), 200, np.uint8))
    x, _ = equirect_pixel(EYE, (1, -math.tan(math.radians(75)), 0))  # 75 degrees right: past 60
    assert out[EYE // 2, round(x)].max() == 0 and out[EYE // 2, EYE + round(x)].max() == 0
    assert out[EYE // 2, EYE // 2].min() == 200  # straight ahead is the lens's


class _OneShot(StereoCamera):
    """Publishes the frames the test hands it."""

    def start(self):
        pass

    def stop(self):
        pass

    def latest(self):
        return None

    def give(self, image: np.ndarray, number: int) -> None:
        self._publish(StereoFrame(image, number, time.time(), 0.0, CALIBRATED, 0.063))


def test_a_vr180_stream_is_resampled_before_its_marker_and_described_as_equirect():
    camera = _OneShot()
    source = FrameSource(camera, projection="vr180")
    image = np.zeros((EYE, 2 * EYE, 3), np.uint8)
    paint(image, 0, fisheye_pixel(CALIBRATED, (1, -1.7, 0)), (255, 255, 255))
    camera.give(image, 41)
    info = source.describe()
    assert info["projection"] == "vr180" and info["lens"]["model"] == "equirect"
    assert (info["width"], info["height"]) == (2 * EYE, EYE)
    frame = source.latest()
    assert frame is not None and frame.i420.shape == (EYE * 3 // 2, 2 * EYE)
    assert frame_marker.read(frame.i420[:EYE], source.layout) == 41
    ex, ey = equirect_pixel(EYE, (1, -1.7, 0))
    assert frame.i420[round(ey), round(ex)] > 200  # the dot, where VR180 puts it
    with pytest.raises(ValueError, match="projection"):
        FrameSource(_OneShot(), projection="cubemap")


class _MakesVr180(_OneShot):
    """A backend that resamples anyway, and so makes VR180 itself when offered it."""

    def __init__(self):
        super().__init__()
        self.offered: list[str] = []

    def offer_projection(self, projection):
        self.offered.append(projection)
        return True

    def give(self, image: np.ndarray, number: int) -> None:
        self._publish(StereoFrame(image, number, time.time(), 0.0, CALIBRATED, 0.063, projection="vr180"))


def test_a_camera_that_makes_vr180_itself_is_not_resampled_again():
    camera = _MakesVr180()
    source = FrameSource(camera, projection="vr180")
    assert camera.offered == ["vr180"] and not _OneShot().offer_projection("vr180")  # the contract's default: no
    image = np.zeros((EYE, 2 * EYE, 3), np.uint8)
    paint(image, 0, (40.0, 50.0), (255, 255, 255))  # where it is drawn, not where a lens would put it
    camera.give(image, 7)
    frame = source.latest()
    assert frame is not None and frame.i420[50, 40] > 200  # passed through as it came
    assert source.describe()["lens"]["model"] == "equirect"

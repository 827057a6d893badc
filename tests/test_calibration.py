"""Stereo fisheye calibration against a known answer: checkerboards projected with
`cv2.fisheye.projectPoints` through lenses with known Kannala-Brandt distortion and a
known rotation between the eyes; then the resampling to the ideal rectified lens,
checked on images made through the true lenses."""

import json
import math

import cv2
import numpy as np
import pytest

from teleop_cameras.calibration import CalibrationError, IdealEyes, StereoCalibration, calibrate_pair, half_rotations

SIZE = (1280, 720)
# Far enough from the calibration's start (a 180-degree circle across the short side,
# centred: f 229 px, (639.5, 359.5)) that a fit that did nothing would fail.
K_LEFT = np.array([[246.0, 0, 652.4], [0, 245.1, 349.1], [0, 0, 1]])
K_RIGHT = np.array([[238.4, 0, 628.8], [0, 238.9, 367.5], [0, 0, 1]])
D_LEFT = np.array([0.052, -0.021, 0.0041, -0.0006])
D_RIGHT = np.array([0.047, -0.017, 0.0032, -0.0004])
R_TRUE = cv2.Rodrigues(np.deg2rad([0.6, -1.4, 0.9]))[0]  # the eyes are not parallel
T_TRUE = np.array([-0.065, 0.0008, 0.0012])  # the right eye 6.5 cm to the right


def board(cols=9, rows=6, square=0.04) -> np.ndarray:
    g = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square
    return np.column_stack([g - g.mean(axis=0), np.zeros(len(g))])


def project(points, rvec, tvec, K, D) -> np.ndarray:
    px, _ = cv2.fisheye.projectPoints(points.reshape(-1, 1, 3), rvec, tvec, K, D)
    return px.reshape(-1, 2)


def views(n=30, seed=3, noise=0.1):
    """Boards all over both eyes' fields, tilted, at 0.3 to 0.8 m; corner noise 0.1 px."""
    rng = np.random.default_rng(seed)
    obj = board()
    out = ([], [], [])
    while len(out[0]) < n:
        dist = rng.uniform(0.3, 0.8)
        off = np.deg2rad(rng.uniform(0, 70))  # where in the field: up to 70 degrees off axis
        az = rng.uniform(-math.pi, math.pi)
        centre = dist * np.array([math.sin(off) * math.cos(az), math.sin(off) * math.sin(az), math.cos(off)])
        tilt = np.deg2rad(rng.uniform(-40, 40, 3))
        r_board = cv2.Rodrigues(tilt)[0]
        pts_left = obj @ r_board.T + centre  # in the left eye's frame
        if np.any(pts_left[:, 2] <= 0.05):
            continue
        pts_right = pts_left @ R_TRUE.T + T_TRUE
        if np.any(np.arccos(pts_right[:, 2] / np.linalg.norm(pts_right, axis=1)) > np.deg2rad(85)):
            continue
        left = project(pts_left, np.zeros(3), np.zeros(3), K_LEFT, D_LEFT)
        right = project(pts_right, np.zeros(3), np.zeros(3), K_RIGHT, D_RIGHT)
        inside = all(
            np.all((p >= 0) & (p < [SIZE[0] - 1, SIZE[1] - 1])) for p in (left, right)
        )  # a corner off the image is not seen
        if not inside:
            continue
        out[0].append(obj)
        out[1].append(left + rng.normal(0, noise, left.shape))
        out[2].append(right + rng.normal(0, noise, right.shape))
    return out


@pytest.fixture(scope="module")
def calibration():
    return calibrate_pair(*views(), SIZE)


def test_a_pair_calibrates_to_the_known_lenses_and_rotation(calibration):
    c = calibration
    for eye, K in ((c.left, K_LEFT), (c.right, K_RIGHT)):
        f_true = (K[0, 0] + K[1, 1]) / 2
        assert abs(eye.focal - f_true) / f_true < 0.01, (eye.focal, f_true)
        assert np.hypot(*(np.subtract(eye.principal_point, (K[0, 2], K[1, 2])))) < 2.0, eye.principal_point
        assert eye.rms < 0.5
    err = np.rad2deg(np.linalg.norm(cv2.Rodrigues(c.R @ R_TRUE.T)[0]))
    assert err < 0.2, f"eye rotation off by {err:.3f} deg"
    assert abs(c.baseline - np.linalg.norm(T_TRUE)) < 0.002
    assert c.rms < 0.5 and c.views == 30


def _blob(size, centre, sigma=1.5) -> np.ndarray:
    u, v = np.meshgrid(np.arange(size[0]), np.arange(size[1]))
    g = np.exp(-((u - centre[0]) ** 2 + (v - centre[1]) ** 2) / (2 * sigma**2))
    return (255 * g).astype(np.uint8)


def _centroid(img) -> np.ndarray:
    w = img.astype(float)
    w[w < 20] = 0
    v, u = np.indices(w.shape)
    return np.array([(u * w).sum() / w.sum(), (v * w).sum() / w.sum()])


def test_resampled_eyes_are_the_ideal_lens_and_a_far_point_lands_on_one_row(calibration):
    eyes = IdealEyes(calibration, eye_size=480)
    lens = eyes.lens
    true = StereoCalibration(
        SIZE,
        calibration.left.__class__(K_LEFT, D_LEFT, 0),
        calibration.right.__class__(K_RIGHT, D_RIGHT, 0),
        R_TRUE,
        T_TRUE,
        0,
    )
    rect_left, rect_right = half_rotations(R_TRUE)
    for theta_deg, phi_deg in ((0, 0), (35, 20), (60, -130), (80, 95)):
        theta, phi = np.deg2rad(theta_deg), np.deg2rad(phi_deg)
        shared = np.array([math.sin(theta) * math.cos(phi), math.sin(theta) * math.sin(phi), math.cos(theta)])
        # A point at infinity in that (shared) direction, seen through the true lenses.
        raw_left = _blob(SIZE, true.left.project(rect_left.T @ shared))
        raw_right = _blob(SIZE, true.right.project(rect_right.T @ shared))
        out = eyes(raw_left, raw_right)
        expected = np.array([lens.cx, lens.cy]) + lens.focal * theta * np.array([math.cos(phi), math.sin(phi)])
        got_left, got_right = _centroid(out[:, :480]), _centroid(out[:, 480:])
        assert np.linalg.norm(got_left - expected) < 1.0, (theta_deg, phi_deg, got_left, expected)
        assert abs(got_left[1] - got_right[1]) < 1.0, (theta_deg, phi_deg, got_left, got_right)
        assert np.linalg.norm(got_left - got_right) < 1.0


def test_without_rectification_the_far_point_misses_the_row(calibration):
    """The check above can fail: the same pair, resampled without taking the rotation
    between the eyes out, puts a far point on different rows."""
    unrectified = StereoCalibration(SIZE, calibration.left, calibration.right, np.eye(3), calibration.T, 0)
    eyes = IdealEyes(unrectified, eye_size=480)
    rect_left, rect_right = half_rotations(R_TRUE)
    shared = np.array([0.0, 0.0, 1.0])
    out = eyes(
        _blob(SIZE, calibration.left.project(rect_left.T @ shared)),
        _blob(SIZE, calibration.right.project(rect_right.T @ shared)),
    )
    assert np.linalg.norm(_centroid(out[:, :480]) - _centroid(out[:, 480:])) > 3.0


def test_the_calibration_file_round_trips_and_bad_ones_say_why(calibration, tmp_path):
    path = tmp_path / "pair.json"
    calibration.save(path)
    back = StereoCalibration.load(path)
    np.testing.assert_allclose(back.R, calibration.R)
    np.testing.assert_allclose(back.left.K, calibration.left.K)
    assert json.loads(path.read_text())["version"] == 1
    data = json.loads(path.read_text())
    for broken, why in (
        ({**data, "version": 99}, "version"),
        ({**data, "R": [[1, 0, 0], [0, 1, 0], [0, 0, 2]]}, "rotation"),
        ({**data, "left": {**data["left"], "D": [float("nan")] * 4}}, "finite"),
        ({k: v for k, v in data.items() if k != "T_m"}, "malformed"),
    ):
        path.write_text(json.dumps(broken))
        with pytest.raises(CalibrationError, match=why):
            StereoCalibration.load(path)
    with pytest.raises(CalibrationError, match="at least 5 views"):
        calibrate_pair([], [], [], SIZE)


def _render_views(n=15, size=(800, 450), cols=9, rows=6, square=0.03, seed=5, max_off_deg=40):
    """Checkerboard images through the true lenses (2x supersampled): each pixel's ray
    (the lens undistorted once per eye) meets the board's plane."""
    w, h = size
    scale = w / SIZE[0]
    lenses = []
    for K, D in ((K_LEFT, D_LEFT), (K_RIGHT, D_RIGHT)):
        Ks = K.copy()
        Ks[:2] *= scale
        u, v = np.meshgrid((np.arange(2 * w) + 0.5) / 2 - 0.5, (np.arange(2 * h) + 0.5) / 2 - 0.5)
        und = cv2.fisheye.undistortPoints(np.stack([u, v], -1).reshape(-1, 1, 2), Ks, D).reshape(-1, 2)
        lenses.append(np.column_stack([und, np.ones(len(und))]))
    rng = np.random.default_rng(seed)
    pairs = []
    while len(pairs) < n:
        off, az = np.deg2rad(rng.uniform(0, max_off_deg)), rng.uniform(-math.pi, math.pi)
        centre = rng.uniform(0.22, 0.4) * np.array(
            [math.sin(off) * math.cos(az), math.sin(off) * math.sin(az), math.cos(off)]
        )
        r_board = cv2.Rodrigues(np.deg2rad(rng.uniform(-30, 30, 3)))[0]
        t_board = centre - r_board @ [(cols - 1) * square / 2, (rows - 1) * square / 2, 0]
        images = []
        for k, rays in enumerate(lenses):
            r_eye, t_eye = (np.eye(3), np.zeros(3)) if k == 0 else (R_TRUE, T_TRUE)
            rb, tb = r_eye @ r_board, r_eye @ t_board + t_eye  # the board in this eye's frame
            n_ = rb[:, 2]
            s = (n_ @ tb) / (rays @ n_)
            local = (rays * s[:, None] - tb) @ rb
            x, y = local[:, 0] / square, local[:, 1] / square
            on_board = (s > 0) & (x > -2) & (x < cols + 1) & (y > -2) & (y < rows + 1)
            squares = (x > -1) & (x < cols) & (y > -1) & (y < rows)
            dark = ((np.floor(x) + np.floor(y)) % 2 == 0) & squares
            img = np.where(on_board, np.where(dark, 20, 235), 110).astype(np.float32).reshape(2 * h, 2 * w)
            images.append(cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA).astype(np.uint8))
        pairs.append(images)
    return pairs


def test_the_walkthrough_calibrates_from_rendered_checkerboard_images(tmp_path, capsys):
    """`teleop camera calibrate --images`: corners found in fisheye images of a board made
    through the known lenses, the pair fitted, the file written."""
    import argparse

    from teleop_cameras.cli import _cmd_calibrate, add_parser

    folder = tmp_path / "views"
    folder.mkdir()
    for k, (left, right) in enumerate(_render_views()):
        cv2.imwrite(str(folder / f"left_{k:02d}.png"), left)
        cv2.imwrite(str(folder / f"right_{k:02d}.png"), right)
    parser = argparse.ArgumentParser()
    add_parser(parser.add_subparsers())
    out = tmp_path / "pair.json"
    args = parser.parse_args(
        [
            "camera",
            "calibrate",
            "--images",
            str(folder),
            "--board",
            "9x6",
            "--square",
            "0.03",
            "--views",
            "14",
            "--coverage",
            "0",
            "--out",
            str(out),
            "--preview",
            str(tmp_path / "corners.png"),
        ]
    )
    assert _cmd_calibrate(args) == 0, capsys.readouterr()
    c = StereoCalibration.load(out)
    scale = 800 / SIZE[0]
    for eye, K in ((c.left, K_LEFT), (c.right, K_RIGHT)):
        f_true = scale * (K[0, 0] + K[1, 1]) / 2
        assert abs(eye.focal - f_true) / f_true < 0.02, (eye.focal, f_true)
        assert np.hypot(*(np.subtract(eye.principal_point, scale * K[:2, 2]))) < 3.0, eye.principal_point
    err = np.rad2deg(np.linalg.norm(cv2.Rodrigues(c.R @ R_TRUE.T)[0]))
    assert err < 0.3 and c.rms < 0.5, (err, c.rms)
    assert (tmp_path / "corners.png").stat().st_size > 10000
    assert "calibration written" in capsys.readouterr().out

"""The real-camera backend (OpenCV capture, pairing, the one resampling) on recordings
the test makes: side by side and one file per eye, calibrated and not, a source that is
missing and then appears, and the stream reaching the Python client and the real page."""

import asyncio
import time

import cv2
import numpy as np
import pytest
from helpers import local_config, until, wait_for

from teleop_cameras.calibration import EyeCalibration, StereoCalibration
from teleop_cameras.usb_stereo import FileStereoCamera, UsbStereoConfig, V4L2PairCamera

RAW = (640, 360)  # one eye, as a USB fisheye gives it (scaled down for the test)


def raw_eye(k: int, right: bool) -> np.ndarray:
    """An image circle (red left, green right) with a bar that sweeps with the frame number."""
    w, h = RAW
    img = np.full((h, w, 3), 20, np.uint8)
    cv2.circle(img, (w // 2, h // 2), h // 2 - 2, (60, 160, 60) if right else (60, 60, 160), -1)
    for y in range(h // 2 - 150, h // 2 + 150, 40):  # texture in every channel, wherever the bar is
        img[y : y + 20, w // 2 - 150 : w // 2 + 150] += np.uint8(60)
    x = 40 + (k * 9) % (w - 80)
    cv2.rectangle(img, (x, 40), (x + 20, h - 40), (250, 250, 250), -1)
    return img


def record(path, frames=45, fps=30.0, eye=None):
    """A recording the way `cv2.VideoWriter` makes one (MJPG in AVI)."""
    w, h = RAW
    width = w if eye is not None else 2 * w
    out = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), fps, (width, h))
    assert out.isOpened()
    for k in range(frames):
        if eye is None:
            out.write(np.hstack([raw_eye(k, False), raw_eye(k, True)]))
        else:
            out.write(raw_eye(k, eye == "right"))
    out.release()
    return path


def frames_from(camera, n, timeout=15.0) -> list:
    got = []
    camera.add_listener(got.append)
    camera.start()
    try:
        assert wait_for(lambda: len(got) >= n, timeout), (len(got), camera.problem)
    finally:
        camera.stop()
    return got


def test_a_side_by_side_recording_plays_through_the_capture_code(tmp_path):
    path = record(tmp_path / "pair.avi")
    frames = frames_from(FileStereoCamera(UsbStereoConfig(source=str(path), eye_size=240)), 20)
    f = frames[-1]
    assert f.image.shape == (240, 480, 3) and f.lens.model == "equidistant"
    numbers = [x.frame_number for x in frames]
    assert numbers == sorted(numbers) and len(set(numbers)) == len(numbers)
    assert all(b.capture_time > a.capture_time for a, b in zip(frames, frames[1:]))
    # Played at the file's rate (30 fps), not as fast as it decodes.
    span = frames[-1].capture_time - frames[0].capture_time
    assert span > 0.5 * (len(frames) - 1) / 30.0
    # The left eye is the left half (red-ish), the right eye green-ish; the bar moves.
    left, right = f.image[:, :240].astype(int), f.image[:, 240:].astype(int)
    assert left[20, 120, 0] > left[20, 120, 1] and right[20, 120, 1] > right[20, 120, 0]  # above the bar
    assert np.abs(frames[-1].image.astype(int) - frames[-5].image.astype(int)).mean() > 1.0
    assert {"retrieve_ms", "remap_ms", "pair_ms"} <= set(f.timing)


def test_two_recordings_are_paired_by_capture_time_and_resampled_with_the_calibration(tmp_path):
    left, right = record(tmp_path / "l.avi", eye="left"), record(tmp_path / "r.avi", eye="right")
    w, h = RAW
    K = np.array([[h / np.pi, 0, (w - 1) / 2], [0, h / np.pi, (h - 1) / 2], [0, 0, 1]])
    eye = EyeCalibration(K, np.zeros(4), 0.2)
    calib = StereoCalibration(RAW, eye, eye, np.eye(3), np.array([-0.07, 0, 0]), 0.3, views=12)
    calib.save(tmp_path / "pair.json")
    cam = FileStereoCamera(
        UsbStereoConfig(source=f"{left},{right}", calibration=str(tmp_path / "pair.json"), eye_size=200)
    )
    frames = frames_from(cam, 15)
    assert all(f.baseline == pytest.approx(0.07) for f in frames)
    for f in frames:  # each frame's eyes were exposed within a frame of each other
        assert f.image.shape == (200, 400, 3) and f.timing["eyes_apart_ms"] <= 1e3 / 30
    # With this lens the ideal image is the raw image circle: the eyes keep their colours.
    f = frames[-1].image.astype(int)
    assert f[17, 100, 0] > f[17, 100, 1] and f[17, 300, 1] > f[17, 300, 0]  # above the bar
    assert f[2, 2].max() < 30  # outside the image circle: black


def test_a_calibration_for_another_size_is_a_clear_error_not_a_crash(tmp_path, caplog):
    path = record(tmp_path / "pair.avi", frames=10)
    eye = EyeCalibration(np.array([[300.0, 0, 639.5], [0, 300.0, 359.5], [0, 0, 1]]), np.zeros(4), 0.2)
    StereoCalibration((1280, 720), eye, eye, np.eye(3), np.array([-0.07, 0, 0]), 0.3).save(tmp_path / "c.json")
    cam = FileStereoCamera(UsbStereoConfig(source=str(path), calibration=str(tmp_path / "c.json"), eye_size=200))
    cam.start()
    try:
        assert wait_for(lambda: "the calibration is for (1280, 720)" in caplog.text, 10), caplog.text
        assert cam.latest() is None  # nothing wrong is shown
    finally:
        cam.stop()


def test_a_missing_source_says_so_and_is_opened_when_it_appears(tmp_path):
    path = tmp_path / "late.avi"
    cam = FileStereoCamera(UsbStereoConfig(source=str(path), eye_size=120))
    got = []
    cam.add_listener(got.append)
    cam.start()
    try:
        assert wait_for(lambda: cam.problem is not None and "no such file" in cam.problem, 5), cam.problem
        time.sleep(1.2)  # past the one-second reopen: an unplugged device still gives no frame
        assert cam.latest() is None and not got
        record(tmp_path / "tmp.avi", frames=20).rename(path)  # plugged in
        assert wait_for(lambda: len(got) >= 3, 10), cam.problem
        assert cam.problem is None
    finally:
        cam.stop()


def test_unplugged_usb_devices_are_reported_not_fatal(tmp_path):
    cam = V4L2PairCamera(UsbStereoConfig(source="/dev/video-none-0,/dev/video-none-1", eye_size=120))
    cam.start()
    try:
        assert wait_for(lambda: cam.problem and "cannot open /dev/video-none-0" in cam.problem, 5), cam.problem
        assert cam.latest() is None
    finally:
        cam.stop()
    with pytest.raises(ValueError, match="two devices"):
        V4L2PairCamera(UsbStereoConfig(source="/dev/video0"))
    with pytest.raises(ValueError, match="source"):
        UsbStereoConfig()


def test_serve_names_the_camera_and_its_source(tmp_path):
    from teleop_server.cli import build_parser
    from teleop_server.serve_cli import config_from_args

    args = build_parser().parse_args(
        ["serve", "--camera", "file:/data/run.avi", "--camera-calibration", "/data/pair.json"]
    )
    cfg = config_from_args(args)
    assert cfg.camera == "file" and cfg.camera_options == {"source": "/data/run.avi", "calibration": "/data/pair.json"}
    with pytest.raises(SystemExit):
        build_parser().parse_args(["serve", "--camera", "webcam:/dev/video0"])


def test_a_recording_reaches_the_python_client_and_the_page_with_the_marker(tmp_path):
    from teleop_clients.browser_operator import BrowserOperator, available
    from teleop_clients.python_client import TeleopClient
    from teleop_server.serve import ServerThread

    path = record(tmp_path / "pair.avi", frames=60)
    cfg = local_config(eye_size=240, camera="file", camera_options={"source": str(path)}, autonomy="none")
    with ServerThread(cfg) as srv:

        async def python_client():
            c = TeleopClient(srv.url, cfg.token)
            await c.connect()
            ok = await until(lambda: len(c.frames) >= 10, 30)
            markers = [m for m, _ in c.frames]
            await c.close()
            return ok, markers

        ok, markers = asyncio.run(python_client())
        assert ok and markers == sorted(markers) and markers[-1] > markers[0]
        if available():
            raise RuntimeError(f"this test needs Chromium and the page's npm packages: {available()}")
        with BrowserOperator(log_path=tmp_path / "browser.log") as b:
            b.open(url=f"{srv.url}/?token={cfg.token}", xr=False)
            s = b.wait_video(frames=10)
            assert s["stats"]["markersRead"] >= 10
            assert s["video"]["left"]["std"] > 8  # the recording, not a blank frame

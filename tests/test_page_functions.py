"""The page's pure functions and the server agree, through one set of vectors
(tests/vectors): the frame marker's bits and checksum, and the lens's texture
coordinates, the latter checked against OpenCV's own fisheye projection."""

import json
import re
import shutil
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest

from teleop_hardware.camera import LensModel
from teleop_webrtc import frame_marker

ROOT = Path(__file__).resolve().parent.parent
VECTORS = Path(__file__).resolve().parent / "vectors"


def test_the_shared_marker_vectors_are_what_the_server_writes():
    marker = json.loads((VECTORS / "frame_marker.json").read_text())["marker"]
    for v in marker:
        assert frame_marker.checksum(v["number"]) == v["checksum"]
        luma = np.zeros((480, 960), np.uint8)
        layout = frame_marker.MarkerLayout.for_frame(480, 480)
        frame_marker.stamp(luma, v["number"], layout)
        assert frame_marker.read(luma, layout) == v["number"]
        cells = [
            int(
                luma[layout.y + (i // layout.cols) * layout.cell + 1, layout.x + (i % layout.cols) * layout.cell + 1]
                > 128
            )
            for i in range(layout.cols * layout.rows)
        ]
        assert cells == v["bits"]


def test_the_shared_luma_vectors_are_how_the_server_converts_its_frames():
    """The page turns its decoded RGB back into luma as the server made it (BT.601,
    limited range, OpenCV's conversion): the picture's quality compares like with like."""
    for v in json.loads((VECTORS / "luma.json").read_text())["luma"]:
        rgb = np.zeros((2, 2, 3), np.uint8)
        rgb[:] = v["rgb"]
        assert int(cv2.cvtColor(rgb, cv2.COLOR_RGB2YUV_I420)[0, 0]) == v["luma"], v


def test_the_shared_lens_vectors_match_opencvs_fisheye_projection():
    cases = json.loads((VECTORS / "lens_uv.json").read_text())["lens_uv"]
    checked = 0
    for c in cases:
        if c["uv"] is None:
            continue
        d = c["lens"]
        lens = LensModel(d["fov_deg"], d["width"], d["height"], d["cx"], d["cy"], d["radius"], tuple(d["distortion"]))
        assert lens.focal == pytest.approx(d["focal"])
        k = np.array([[lens.focal, 0, lens.cx], [0, lens.focal, lens.cy], [0, 0, 1]], float)
        dist = np.array(lens.distortion or (0, 0, 0, 0), float).reshape(4, 1)
        x, y, z = c["direction"]  # the page's: looking along -z, y up; OpenCV's: along +z, y down
        if -z < 1e-3:
            continue  # OpenCV projects points in front of the camera only
        pts, _ = cv2.fisheye.projectPoints(np.array([[[x, -y, -z]]], float), np.zeros(3), np.zeros(3), k, dist)
        u, v = pts[0, 0]
        expected = [(c["eye"] * lens.width + u + 0.5) / c["frame_width"], 1 - (v + 0.5) / lens.height]
        assert c["uv"] == pytest.approx(expected, abs=1e-6)
        checked += 1
    assert checked >= 10


def test_the_page_functions_agree_with_the_vectors():
    assert shutil.which("node"), "Node is needed to test the page (make setup installs it)"
    out = subprocess.run(
        ["node", "--test", "webxr_client/test/"], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stdout + out.stderr
    passed = re.search(r"^# pass (\d+)$", out.stdout, re.M)
    assert "# fail 0" in out.stdout and passed and int(passed.group(1)) >= 3, out.stdout  # none skipped


def test_the_shared_ghost_vectors_are_the_servers_retargeting_and_opencvs_projection():
    """The page predicts the arm with the server's own clutch (ik/retarget.py) and draws it
    where the camera sees it: the vectors it is held to come from those."""
    from ik.retarget import ClutchRetargeter
    from ik.rotations import XR_TO_ROBOT, rot_z
    from teleop_hardware.camera import CameraMount
    from teleop_hardware.input_device import ControllerSample

    vectors = json.loads((VECTORS / "ghost.json").read_text())
    clamps = set()
    for c in vectors["retarget"]:
        d = c["definition"]
        ws = d["workspace"]
        frame = np.asarray(d["frame"])
        yaw = np.degrees(np.arctan2((frame @ XR_TO_ROBOT.T)[1, 0], (frame @ XR_TO_ROBOT.T)[0, 0]))
        assert np.allclose(rot_z(np.radians(yaw)) @ XR_TO_ROBOT, frame)
        retarget = ClutchRetargeter(
            {"translation_scale": d["translation_scale"], "rotation_scale": d["rotation_scale"], "yaw_offset_deg": yaw},
            {
                "shoulder": ws["shoulder"],
                "reach": ws["reach"],
                "floor_z": ws["floor_z"],
                "body_keepout_min": ws["keepout_min"],
                "body_keepout_max": ws["keepout_max"],
            },
        )
        assert np.allclose(retarget.definition()["frame"], frame)
        sample = lambda h, t: ControllerSample(t, np.asarray(h["p"]), np.asarray(h["q"]), True, 0.0)  # noqa: E731
        t0 = np.eye(4)
        t0[:3, :3], t0[:3, 3] = c["tool0"]["r"], c["tool0"]["p"]
        retarget.engage(sample(c["hand0"], 0.0), t0)
        t = retarget.target(sample(c["hand"], 0.1))
        assert t[:3, 3] == pytest.approx(c["p"], abs=1e-9) and t[:3, :3] == pytest.approx(np.asarray(c["r"]), abs=1e-9)
        assert retarget.last_clamp == c["clamp"]
        clamps.add(c["clamp"])
    assert clamps >= {None, "beyond reach", "below the floor limit", "inside the body keep-out"}
    checked = 0
    for c in vectors["projection"]:
        m, d = c["mount"], c["lens"]
        mount = CameraMount(tuple(m["left"]), tuple(m["right"]), tuple(tuple(r) for r in m["rotation"]))
        lens = LensModel(d["fov_deg"], d["width"], d["height"], d["cx"], d["cy"], d["radius"], tuple(d["distortion"]))
        pos, rot = mount.eye("left" if c["eye"] == 0 else "right")
        x, y, z = rot.T @ (np.asarray(c["point"]) - pos)  # forward, left, up
        if x <= 1e-3:
            continue  # OpenCV projects points in front of the camera only
        k = np.array([[lens.focal, 0, lens.cx], [0, lens.focal, lens.cy], [0, 0, 1]], float)
        dist = np.array(lens.distortion or (0, 0, 0, 0), float).reshape(4, 1)
        pts, _ = cv2.fisheye.projectPoints(np.array([[[-y, -z, x]]], float), np.zeros(3), np.zeros(3), k, dist)
        assert c["pixel"] == pytest.approx(pts[0, 0].tolist(), abs=1e-6)
        checked += 1
    assert checked >= 10 and any(c["pixel"] is None for c in vectors["projection"])


def test_the_shared_equirect_vectors_are_where_the_servers_vr180_put_each_direction():
    """The domes' fallback for a VR180 stream samples each direction where the server's
    resampler wrote what the lens saw in it."""
    from teleop_webrtc.vr180 import fisheye_maps

    cases = json.loads((VECTORS / "equirect_uv.json").read_text())["equirect_uv"]
    checked = 0
    for c in cases:
        d = c["lens"]
        size = d["width"]
        fisheye = LensModel.ideal(size)
        nx, ny, nz = c["direction"]  # the page's: looking along -z, x right, y up
        eye_dir = np.array([-nz, -nx, ny])  # the lens's: x forward, y left, z up
        if c["uv"] is None:
            assert abs(np.arctan2(-eye_dir[1], eye_dir[0])) > np.pi / 2  # behind the eye's half
            continue
        x = c["uv"][0] * c["frame_width"] - c["eye"] * size - 0.5
        y = (1 - c["uv"][1]) * d["height"] - 0.5
        mu, mv = fisheye_maps(fisheye, size)
        at = (np.array([[x]], np.float32), np.array([[y]], np.float32))
        u, v = (float(cv2.remap(m, *at, cv2.INTER_LINEAR)[0, 0]) for m in (mu, mv))
        theta = np.arccos(eye_dir[0] / np.linalg.norm(eye_dir))
        phi = np.arctan2(-eye_dir[2], -eye_dir[1])
        r = fisheye.focal * theta
        assert (u, v) == pytest.approx((fisheye.cx + r * np.cos(phi), fisheye.cy + r * np.sin(phi)), abs=0.1), c
        checked += 1
    assert checked >= 10

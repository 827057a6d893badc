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

from hardware.camera import LensModel
from teleop_server import frame_marker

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

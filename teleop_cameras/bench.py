"""`teleop bench camera`: what a real stereo pair costs from capture to a frame ready
for the stream, per stage (grab, decode, pair, remap to the ideal rectified lens,
colour conversion), at 2 x 1280 x 720 and 2 x 1920 x 1080, through the real capture
code on a side-by-side MJPG recording made here (the format a UVC fisheye sends)."""

from __future__ import annotations

import math
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from teleop_cameras.calibration import EyeCalibration, StereoCalibration
from teleop_cameras.usb_stereo import FileStereoCamera, UsbStereoConfig
from teleop_core.figures import figure
from teleop_core.stats import percentiles

SIZES = ((1280, 720), (1920, 1080))
STAGES = ("grab_ms", "retrieve_ms", "pair_ms", "remap_ms", "convert_ms", "capture_to_ready_ms")


def _lens_for(size) -> EyeCalibration:
    """A 180-degree Kannala-Brandt lens across the short side, as an ELP fisheye."""
    w, h = size
    f = h / 2.0 / (math.pi / 2.0) * 1.04
    return EyeCalibration(
        np.array([[f, 0, w / 2 + 3.1], [0, f, h / 2 - 2.4], [0, 0, 1]]), [0.05, -0.02, 0.004, -0.0005], 0.3
    )


def _record(path: Path, size, frames: int, fps: float) -> None:
    w, h = size
    rng = np.random.default_rng(0)
    base = cv2.GaussianBlur(rng.integers(0, 255, (h, w, 3), dtype=np.uint8), (0, 0), 3)  # texture, as a scene
    out = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), fps, (2 * w, h))
    for k in range(frames):
        eye = np.roll(base, 4 * k, axis=1)
        out.write(np.hstack([eye, np.roll(eye, 12, axis=1)]))
    out.release()


def run(quick: bool = False, out_dir: Path | None = None) -> dict:
    from tqdm import tqdm

    seconds = 3.0 if quick else 10.0
    fps = 30.0
    results: dict = {}
    per_size = {}
    work = Path(tempfile.mkdtemp(prefix="teleop-camera-bench-"))
    for size in SIZES:
        w, h = size
        name = f"2x{w}x{h}"
        path = work / f"{name}.avi"
        _record(path, size, frames=60, fps=fps)
        eye = _lens_for(size)
        rot = cv2.Rodrigues(np.deg2rad([0.4, -1.0, 0.6]))[0]
        StereoCalibration(size, eye, eye, rot, np.array([-0.065, 0, 0]), 0.4, views=20).save(work / f"{name}.json")
        eye_size = 960
        cam = FileStereoCamera(
            UsbStereoConfig(source=str(path), calibration=str(work / f"{name}.json"), eye_size=eye_size, fps=fps)
        )
        frames = []
        cam.add_listener(frames.append)
        cam.start()
        with tqdm(total=int(seconds), desc=name, unit="s") as bar:
            t0 = time.time()
            while time.time() - t0 < seconds:
                time.sleep(0.5)
                bar.n = min(int(seconds), int(time.time() - t0))
                bar.refresh()
        cam.stop()
        frames = frames[5:]  # past the start
        stages = {s: percentiles([f.timing[s] for f in frames], (50, 95, 99)) for s in STAGES}
        per_size[name] = stages
        results[f"{name}.frames"] = len(frames)
        results[f"{name}.fps"] = len(frames) / seconds
        for s, p in stages.items():
            for k in ("p50", "p95"):
                results[f"{name}.{s}_{k}"] = p[k]
    if out_dir is not None:
        _plot(per_size, Path(out_dir))
    return results


def _plot(per_size: dict, out_dir: Path) -> None:
    with figure(out_dir / "camera_stages.png", figsize=(7, 3.5), dpi=120) as (fig, ax):
        names = list(per_size)
        stages = [s for s in STAGES if s != "capture_to_ready_ms"]
        bottom = np.zeros(len(names))
        for s in stages:
            v = np.array([per_size[n][s]["p50"] for n in names])
            ax.bar(names, v, bottom=bottom, label=s.removesuffix("_ms"))
            bottom += v
        ax.set_ylabel("ms (p50)")
        ax.set_title("capture -> frame ready, per stage (file source, MJPG)")
        ax.legend(fontsize=8)

"""The two clients a run drives: the Python aiortc one and the real page in headless
Chromium with IWER, each stepping the hand and counting what it was shown."""

from __future__ import annotations

import asyncio
import base64
import os
import time
from pathlib import Path

import numpy as np

from teleop_benchmarks.latency.processes import Server, cpu_seconds, descendants
from teleop_benchmarks.latency.spec import (
    HAND0,
    POSE_RATE,
    QUALITY_EVERY,
    QUALITY_EVERY_PAGE,
    STEP,
    STEP_PERIOD,
    RunSpec,
)


def _regrip_window(now: float, t0: float) -> bool:
    """The grip released (then pressed again) before the start and shortly before each
    step, as an operator re-grips: the arm engages only on a fresh press, so a hold in
    between (a late heartbeat on a loaded machine) costs one step, not the run."""
    if now < t0 - 0.5:
        return True
    to_next = STEP_PERIOD - ((now - t0) % STEP_PERIOD) if now >= t0 else t0 + STEP_PERIOD - now
    return 0.2 < to_next <= 0.35


def _hand_at(t: float, t0: float) -> np.ndarray:
    return HAND0 + (STEP if int((t - t0) / STEP_PERIOD) % 2 else 0.0)


async def python_client(server: Server, spec: RunSpec, progress, ended=lambda: None) -> dict:
    from teleop_clients.python_client import TeleopClient, hand

    c = TeleopClient(server.url, server.token, name="bench", keep_luma_every=QUALITY_EVERY)
    await c.connect()
    await asyncio.wait_for(c.first_frame.wait(), 30)
    head = {"p": [0.0, 1.6, 0.0], "q": [0.0, 0.0, 0.0, 1.0]}
    steps, t0 = [], time.time() + 1.0
    last_phase = 0
    end = t0 + spec.seconds
    period = 1.0 / POSE_RATE
    next_t = time.time()
    while True:
        now = time.time()
        if now >= end:
            break
        phase = int((now - t0) / STEP_PERIOD) if now >= t0 and spec.scene == "moving" else 0
        if now >= t0 and phase != last_phase:
            steps.append(now)
            last_phase = phase
        grip = 0.0 if _regrip_window(now, t0) or spec.scene == "still" else 1.0
        c.send_pose(right=hand(_hand_at(now, t0) if phase else HAND0, grip=grip), head=head)
        progress(now - t0)
        next_t += period
        await asyncio.sleep(max(0.0, next_t - time.time()))
    decoded = c.decoded
    await asyncio.sleep(0.3)  # the last frame reports
    ended()  # the run's end: what follows (reading back, the picture's figures) is not the run's
    raw = await asyncio.get_running_loop().run_in_executor(None, server.get, "/api/latency")
    kept = dict(c.kept_luma)
    await c.close()
    return {"steps": steps, "decoded": decoded, "client_pids": [os.getpid()], "raw": raw, "kept_lumas": kept}


def picture_quality(server: Server, decoded: dict, still: bool = False) -> dict:
    """PSNR and SSIM of each kept decoded luma against the one the server sent (the marker
    names it), inside the image circles; standing still, the label board's legibility too."""
    import httpx

    from teleop_benchmarks import readability
    from teleop_benchmarks.quality import eye_circles, psnr, ssim
    from teleop_hardware.camera import LensModel

    out: dict = {"psnr_db": [], "ssim": [], "frames": [], "readability": []}
    mask = boxes = None
    if still:
        lens = server.get("/api/status")["video"]["lens"]
        boxes = readability.patch_boxes(
            LensModel(lens["fov_deg"], lens["width"], lens["height"], lens["cx"], lens["cy"], lens["radius"])
        )
    for number, luma in sorted(decoded.items()):
        r = httpx.get(f"{server.url}/api/frames/{number}/luma", headers=server.auth, timeout=10)
        if r.status_code != 200:
            continue  # no longer kept there
        sent = np.frombuffer(r.content, np.uint8).reshape(int(r.headers["X-Height"]), int(r.headers["X-Width"]))
        if sent.shape != luma.shape:
            continue
        if mask is None:
            mask = eye_circles(sent.shape[1], sent.shape[0])
        out["frames"].append(number)
        out["psnr_db"].append(min(psnr(sent, luma, mask), 99.0))  # identical: capped, not inf
        out["ssim"].append(ssim(sent, luma, mask))
        if boxes is not None:
            out["readability"].append(readability.probe(sent, luma, boxes))
    return out


def _page_lumas(b) -> dict:
    """The lumas the page kept (its LumaKeeper), by frame number, at the frame's size (a
    smaller picture of the ladder scaled up, as the Python client and a screen do)."""
    import cv2

    info = b.eval(expr="teleop.link.videoInfo")["value"] or {}
    out = {}
    for n in b.eval(expr="teleop.keptLumas")["value"] or []:
        kept = b.eval(expr=f"teleop.keptLuma({int(n)})")["value"]
        if not kept or not info.get("width"):
            continue
        y = np.frombuffer(base64.b64decode(kept["data"]), np.uint8).reshape(kept["height"], kept["width"])
        if y.shape != (info["height"], info["width"]):
            y = cv2.resize(y, (info["width"], info["height"]), interpolation=cv2.INTER_LINEAR)
        out[int(n)] = y
    return out


def browser_client(server: Server, spec: RunSpec, progress, log_dir: Path, ended=lambda: None) -> dict:
    from teleop_clients.browser_operator import BrowserOperator

    with BrowserOperator(log_path=log_dir / "browser.log") as b:
        # A small window: the emulated headset renders on the CPU (SwiftShader) and would
        # otherwise take the cores the server needs; a real headset decodes and draws on its own.
        # One machine, one wall clock: the page need not estimate the server's over the link.
        # Every Nth decoded frame's luma kept by the page, for the picture's quality.
        url = f"{server.url}/?token={server.token}&clock=shared&keepluma={QUALITY_EVERY_PAGE}"
        b.open(url=url, xr=True, width=640, height=360, layers=spec.video_path == "media-layer")
        b.wait_video(frames=10, timeout_ms=60000)
        b.enter_vr(timeout_ms=60000)
        b.wait_for(expr=f"teleop.videoPath === {spec.video_path!r}", ms=10000, timeout=20)  # the path measured
        b.controller(hand="right", position=HAND0.tolist(), quaternion=[0, 0, 0, 1], buttons={"squeeze": 0})
        if spec.audio:  # the robot's bursts heard, the page's own bursts sent
            b.wait_for(expr="teleop.audio.playing", ms=20000, timeout=30)
            b.eval(expr="teleop.audioBench.start()")
        # The eyes' picture at the first frame with the ghost clearly ahead of the arm.
        b.eval(expr="(() => { window.__ghostPicture = teleop.ghostSnapshot(0.5); return 1; })()")
        xr0 = b.eval(expr="teleop.xrFrames")["value"]
        pids = [b.proc.pid] + descendants(b.proc.pid)
        cpu0 = {p: cpu_seconds(p) for p in pids}
        steps, t0 = [], time.time() + 1.0
        end = t0 + spec.seconds
        phase_done = 0
        squeeze = 0
        while spec.scene == "still" and time.time() < end:  # the hand at rest, nothing pressed
            progress(time.time() - t0)
            time.sleep(0.1)
        while time.time() < end and spec.scene == "moving":
            now = time.time()
            want = 0 if _regrip_window(now, t0) else 1
            if want != squeeze:
                b.controller(hand="right", buttons={"squeeze": want})
                squeeze = want
            phase = int((now - t0) / STEP_PERIOD) if now >= t0 else 0
            if phase != phase_done:
                b.controller(hand="right", position=_hand_at(now, t0).tolist())
                steps.append(now)
                phase_done = phase
            progress(now - t0)
            time.sleep(0.02)
        state = b.state()
        cpu = sum(cpu_seconds(p) - cpu0.get(p, 0.0) for p in pids)
        audio = b.eval(expr="teleop.audioBench.stop()")["value"] if spec.audio else None
        ghost_steps = b.eval(expr="teleop.ghost.steps")["value"]
        picture = b.eval(
            expr="Promise.race([window.__ghostPicture, new Promise((r) => setTimeout(() => r(null), 2000))])"
        )["value"]
        time.sleep(0.3)  # the last frame reports
        ended()
        raw = server.get("/api/latency")
        kept = _page_lumas(b)
    return {
        "kept_lumas": kept,
        "audio": audio,
        "ghost_steps": ghost_steps,
        "ghost_picture": picture,
        "steps": steps,
        "decoded": state["stats"]["framesDecoded"],
        "client_cpu_s": cpu,
        "client_pids": pids,
        "xr_frames": state["xrFrames"] - xr0,
        "raw": raw,
    }


# -- analysis ------------------------------------------------------------------------

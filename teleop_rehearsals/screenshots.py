"""`teleop screenshots`: the pictures in the docs, made by the real stack.

The server on the simulated Spot, the real page in headless Chromium: the desktop
fallback, and the emulated Quest 3's view with the fisheye domes (both eyes).
"""

from __future__ import annotations

import time
from pathlib import Path

from teleop_clients.browser_operator import BrowserOperator
from teleop_server.config import ServerConfig, VideoSettings
from teleop_server.serve import ServerThread


def run(out_dir: Path, eye_size: int = 960) -> list[Path]:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    cfg = ServerConfig(http=True, host="127.0.0.1", port=0, loopback_ice=True, video=VideoSettings(eye_size=eye_size))
    made = []
    with ServerThread(cfg) as srv:
        url = f"{srv.url}/?token={srv.config.token}"
        with BrowserOperator() as b:
            b.open(url=url, xr=False, width=1280, height=720)
            b.wait_video(frames=20)
            time.sleep(2.0)  # a few telemetry rounds, so the HUD shows latency
            made.append(Path(b.screenshot(path=str(out_dir / "desktop_fallback.png"))["path"]))
        with BrowserOperator() as b:
            b.open(url=url, xr=True, width=1280, height=720)
            b.wait_video(frames=20)
            b.enter_vr()
            b.controller(hand="right", position=[0.25, 1.1, -0.45], quaternion=[0, 0, 0, 1])
            time.sleep(2.0)
            made.append(Path(b.screenshot(path=str(out_dir / "headset_eyes.png"), selector="#xr-canvas")["path"]))
    return made

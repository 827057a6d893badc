"""What several test modules share: a local server configuration and polling waits."""

import asyncio
import time

from teleop_server.config import ControlSettings, ServerConfig, VideoSettings


def relaxed_control(**kw) -> ControlSettings:
    """The control loop's holds for a loaded 2-core machine (see `local_config`)."""
    return ControlSettings(
        **({"max_frame_age": 1.0, "heartbeat_timeout": 0.8, "arm_sample_timeout": 1.0, "max_sample_lateness": 1.0} | kw)
    )


def local_config(eye_size: int = 480, codec: str = "h264", **kw) -> ServerConfig:
    """The server on this machine only: plain HTTP, a free port, loopback ICE.

    The sim camera renders on the CPU beside the suite and the clients share its two
    cores, so frames, heartbeats and the emulated headset's poses come late more often
    than on a robot with a headset: here the frame-age hold waits 1 s, the heartbeat
    0.8 s, the clutch 1 s for a controller sample and a sample may come 1 s late (0.3 s
    each and 0.2 s by default; the mission rehearsal relaxes them too). The tests of those holds set their own.
    The camera runs at 15 frames a second: each sim frame costs the CPU rasteriser about
    50 ms of CPU here, so at 30 it would take most of both cores from what a test watches
    (the latency benchmarks measure the full rate)."""
    kw.setdefault("control", relaxed_control())
    return ServerConfig(
        http=True,
        host="127.0.0.1",
        port=0,
        loopback_ice=True,
        video=VideoSettings(eye_size=eye_size, fps=15, codec=codec),
        **kw,
    )


def only_session(runtime):
    """The one session a server has; a test that expects one and finds more fails here."""
    sessions = list(runtime.sessions.values())
    assert len(sessions) == 1, f"expected one session, found {[s.name for s in sessions]}"
    return sessions[0]


async def until(pred, timeout=10.0, period=0.02) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        await asyncio.sleep(period)
    return False


def wait_for(pred, timeout=10.0, period=0.02) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(period)
    return False


def grip_until_engaged(browser, server, tries: int = 3) -> None:
    """Press the grip; if the HUD says "grip again" (a hold came first), release and press
    again, as an operator would."""
    for _ in range(tries):
        browser.controller(hand="right", buttons={"squeeze": 1})
        if wait_for(lambda: server.runtime.control.engaged, 5):
            return
        browser.controller(hand="right", buttons={"squeeze": 0})
        browser.sleep(ms=400)
    raise AssertionError("the grip never engaged the arm")

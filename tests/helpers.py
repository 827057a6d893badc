"""What several test modules share: a local server configuration and polling waits."""

import asyncio
import time

from teleop_server.config import ServerConfig, VideoSettings


def local_config(eye_size: int = 480, **kw) -> ServerConfig:
    """The server on this machine only: plain HTTP, a free port, loopback ICE."""
    return ServerConfig(http=True, host="127.0.0.1", port=0, loopback_ice=True,
                        video=VideoSettings(eye_size=eye_size, fps=30), **kw)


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

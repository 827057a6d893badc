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


HEAD = {"p": [0.0, 1.6, 0.0], "q": [0.0, 0.0, 0.0, 1.0]}


class Headset:
    """A headset's hands through the Python client, sent at a headset's frame rate: the
    right hand at `p` with its grip, the left hand's thumbstick forward or back (`stick`)."""

    def __init__(self, client):
        self.client = client

    async def drive(self, seconds, p, grip=1.0, stick=0.0):
        from teleop_clients.python_client import hand

        end = time.monotonic() + seconds
        while time.monotonic() < end:
            left = hand([-0.2, 1.2, -0.4], axes=(0, 0, 0, stick))
            self.client.send_pose(right=hand(p, grip=grip), left=left, head=HEAD)
            await asyncio.sleep(1 / 60)  # a headset sends at its frame rate: a real peer's pacing

    async def move(self, p, dp, steps=60, stick=0.0):
        """The hand from `p` by `dp` over `steps` frames, then held there a second."""
        for k in range(steps):
            await self.drive(1 / 60, p + min(1.0, k / (steps - 10)) * dp, stick=stick)
        await self.drive(1.0, p + dp, stick=stick)

    async def moved(self, tool, p, dp, stick=0.0):
        """How far `tool()` went while the hand moved from `p` by `dp` (and held there)."""
        start = tool()
        await self.move(p, dp, stick=stick)
        return tool() - start

    async def fresh_grip(self, p):
        await self.drive(0.5, p, grip=0.0)
        await self.drive(0.3, p, grip=1.0)


def arm_tool(runtime):
    """The robot's tool point now (in its body frame), from its measured arm through the
    server's own model of the arm."""
    from ik.solver import ArmIK

    fk = ArmIK(runtime.control.arm.config)
    return lambda: fk.tool_pose(runtime.robot.state().arm_q)[:3, 3]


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

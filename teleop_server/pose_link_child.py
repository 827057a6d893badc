"""The pose link's process (`python -m teleop_server.pose_link_child WAKE_FD`): each page's
hand samples on a WebRTC peer of their own, read here, outside the server's interpreter
(whose network thread waits for the video's threads), and written straight into the
control process's shared memory (`LinkWriter`).

Its stdin brings the server's requests, one JSON object a line (the first line its
arguments, pickled and base64'd): `offer` (a page's SDP offer for its session: answered
on stdout) and `close`. Every message a link brings goes on to the server too, with when
it came and the seq it was written under, so the server's own records, heartbeat and base
input see it as they see the session's own channel. The process ends with its stdin (the
server gone, even by SIGKILL).
"""

from __future__ import annotations

import asyncio
import base64
import json
import logging
import os
import pickle
import sys
import time
from dataclasses import dataclass

from teleop_control.child import OWN_SHARE, set_priority
from teleop_control.shared import Blocks
from teleop_core.ratelog import RateLimitedLog
from teleop_server.messages import MAX_POSE_BYTES, MessageError, RateLimit, decode, pose_from
from teleop_server.pose_link_writer import LinkWriter
from teleop_webrtc import ice, sctp_link
from teleop_webrtc.patches import PATCHES

log = logging.getLogger(__name__)
rate_log = RateLimitedLog(log)

POSE_RATE, POSE_BURST = 250.0, 50.0  # as on the session's own pose channel
MAX_BACKLOG = 1 << 20  # bytes for the server not yet written: beyond, its copies are dropped


@dataclass(frozen=True)
class LinkArgs:
    """What the server hands its pose link (plain data, pickled across the spawn)."""

    names: tuple[str, ...]  # the control process's blocks
    dof: int
    ice: ice.IceSettings
    loopback_ice: bool
    max_lateness: float
    realtime_priority: int | None
    max_links: int


class PoseLinkProcess:
    """The links of the pages, by session, and the server's pipe both ways."""

    def __init__(self, args: LinkArgs, writer: LinkWriter, out: asyncio.WriteTransport):
        self.args = args
        self.writer = writer
        self.out = out
        self.links: dict[str, object] = {}
        self.limits: dict[str, RateLimit] = {}

    def say(self, item: dict) -> None:
        if self.out.get_write_buffer_size() > MAX_BACKLOG:
            rate_log.warning("backlog", "the server is not reading: its copies of the link's messages are dropped")
            return  # the arm's part is done already
        self.out.write((json.dumps(item) + "\n").encode())

    async def request(self, req: dict) -> None:
        op, session = req.get("op"), str(req.get("session", ""))
        if op == "offer":
            try:
                answer = await self.open(session, str(req["sdp"]))
                self.say({"op": "answer", "id": req.get("id"), "sdp": answer})
            except Exception as e:  # a broken offer is the page's error, said to the server
                self.say({"op": "error", "id": req.get("id"), "error": f"{type(e).__name__}: {e}"})
        elif op == "close":
            await self.close(session)

    async def open(self, session: str, sdp: str) -> str:
        from aiortc import RTCPeerConnection, RTCSessionDescription

        if session not in self.links and len(self.links) >= self.args.max_links:
            raise RuntimeError(f"this link takes at most {self.args.max_links} pages")
        pc = RTCPeerConnection(ice.aiortc_configuration(self.args.ice))

        @pc.on("datachannel")
        def on_channel(channel) -> None:
            if channel.label == "pose":
                channel.on("message", lambda raw: self.message(session, raw))

        @pc.on("connectionstatechange")
        async def on_state() -> None:
            if pc.connectionState in ("failed", "closed") and self.links.get(session) is pc:
                await self.close(session)

        try:
            await pc.setRemoteDescription(RTCSessionDescription(sdp=sdp, type="offer"))
            await pc.setLocalDescription(await pc.createAnswer())
        except Exception:  # a broken offer costs the page's link under way nothing
            await pc.close()
            raise
        sctp_link.widen_receive_buffers(pc)  # a burst waits in the kernel, not dropped
        await self.close(session)  # a page's new link replaces its old one
        self.links[session] = pc
        self.limits[session] = RateLimit(POSE_RATE, POSE_BURST)
        return pc.localDescription.sdp

    async def close(self, session: str) -> None:
        pc = self.links.pop(session, None)
        self.limits.pop(session, None)
        if pc is not None:
            await pc.close()  # type: ignore[attr-defined]
            self.say({"op": "closed", "session": session})

    def message(self, session: str, raw) -> None:
        """A page's message: to shared memory if it moves the arm, then to the server."""
        arrival, mono = time.time(), time.monotonic()
        limit = self.limits.get(session)
        if limit is None or not limit.allow(mono):
            self.say({"op": "rejected", "session": session, "reason": "pose rate"})
            return
        try:
            data = decode(raw, MAX_POSE_BYTES)
            if data.get("type") != "pose":
                raise MessageError(f"only poses on the pose link, not {str(data.get('type'))[:32]!r}")
            msg = pose_from(data)
        except MessageError as e:
            self.say({"op": "rejected", "session": session, "reason": f"pose: {e}"})
            return
        seq, _ = self.writer.offer(session, msg, arrival, mono)
        text = raw if isinstance(raw, str) else raw.decode()
        self.say(
            {
                "op": "pose",
                "session": session,
                "raw": text,
                "arrival": arrival,
                "mono": mono,
                "seq": seq,
                "written": time.time(),
            }
        )


async def _share_watch(scheduling: str) -> None:
    """Real time given back where this process's own work takes half a core (a flood)."""
    cpu, wall = time.process_time(), time.monotonic()
    while scheduling.startswith("fifo"):
        await asyncio.sleep(1.0)
        c, w = time.process_time(), time.monotonic()
        if c - cpu > OWN_SHARE * (w - wall):
            scheduling = set_priority(None)
            log.warning(
                "pose link: its work took %.0f %% of a core: back to normal priority", 100 * (c - cpu) / (w - wall)
            )
        cpu, wall = c, w


async def main(wake: int) -> None:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    loop = asyncio.get_running_loop()
    reader = asyncio.StreamReader(limit=1 << 20)
    await loop.connect_read_pipe(lambda: asyncio.StreamReaderProtocol(reader), sys.stdin)
    out, _ = await loop.connect_write_pipe(asyncio.Protocol, os.fdopen(sys.stdout.fileno(), "wb", 0))
    args: LinkArgs = pickle.loads(base64.b64decode(await reader.readline()))
    PATCHES.cap_dtls()
    if args.loopback_ice:
        PATCHES.offer_loopback()
    import aiortc  # noqa: F401  (before the first page's offer waits for it)

    blocks = Blocks(args.dof, args.names)
    link = PoseLinkProcess(args, LinkWriter(blocks, wake, args.max_lateness), out)  # type: ignore[arg-type]
    scheduling = set_priority(args.realtime_priority)
    watch = asyncio.ensure_future(_share_watch(scheduling))
    log.info("pose link %d at %s", os.getpid(), scheduling)
    link.say({"op": "ready"})
    try:
        while line := await reader.readline():
            try:
                req = json.loads(line)
            except ValueError:
                continue
            asyncio.ensure_future(link.request(req))
    finally:
        watch.cancel()
        for session in list(link.links):
            await link.close(session)
        blocks.close()


if __name__ == "__main__":
    fd = int(sys.argv[1])
    os.set_blocking(fd, False)
    asyncio.run(main(fd))

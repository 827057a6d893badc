"""A headless operator client on aiortc: the same wire protocol as the headset page.

Used by tests and by the latency benchmark where no browser is wanted. It answers
the server's offer, reads the frame marker from every decoded frame, reports frames
back (so the server measures glass-to-glass on one clock), and sends poses and
heartbeats like the page does. Like the page it watches its link: when neither video
nor a channel message has come for `link_timeout` seconds (a dead relay leaves aiortc's
peer "connected" for many seconds more), it drops the peer and, where asked to,
reconnects as the same client with the page's backoff.
"""

from __future__ import annotations

import asyncio
import collections
import json
import time

import cv2
import httpx
import numpy as np
from aiortc import RTCPeerConnection, RTCSessionDescription
from aiortc.mediastreams import MediaStreamError

from teleop_webrtc import frame_marker, ice, sctp_link
from teleop_webrtc.patches import PATCHES

IDENTITY = (0.0, 0.0, 0.0, 1.0)
KEPT_LUMAS = 64  # decoded lumas kept for the quality figures
DROP_CLOSE_WAIT = 5.0  # s a close waits for a peer being given up to finish closing


def hand(position, orientation=IDENTITY, grip=0.0, trigger=0.0, axes=(0.0, 0.0, 0.0, 0.0)) -> dict:
    return {
        "p": list(map(float, position)),
        "q": list(map(float, orientation)),
        "grip": grip,
        "trigger": trigger,
        "buttons": [],
        "axes": list(axes),
    }


class TeleopClient:
    """A headless operator on aiortc that speaks the page's protocol (tests, benchmarks)."""

    def __init__(
        self,
        url: str,
        token: str,
        name: str = "python-client",
        control: bool = True,
        heartbeat_hz: float = 10.0,
        verify=False,
        client_key: str | None = None,
        ice_override: dict | None = None,
        link_timeout: float | None = 5.0,
        reconnect: bool = False,
        keep_luma_every: int = 0,
        pose_link: bool = True,
    ):
        self.url, self.token, self.name, self.control = url.rstrip("/"), token, name, control
        # What the server says to use, unless this client reaches the TURN server by
        # another way (a test network's impaired link): a page-style configuration.
        self.ice: dict | None = None
        self.ice_override = ice_override
        self.client_key = client_key
        #: Every Nth decoded frame's luma at the full frame's size (as the page would show
        #: it): the latency bench compares it with the one the server sent.
        self.keep_luma_every = keep_luma_every
        self.kept_luma: collections.OrderedDict[int, np.ndarray] = collections.OrderedDict()
        self.heartbeat_period = 1.0 / heartbeat_hz
        self.verify = verify
        self.pc: RTCPeerConnection | None = None
        # The hand samples on a peer of their own where the server offers one (--pose-link).
        self.use_pose_link = pose_link
        self.link_pc: RTCPeerConnection | None = None
        self.link_channel = None
        self.session_id: str | None = None
        self.video: dict = {}
        self.channels: dict = {}
        self.events: list[dict] = []
        self.frames: collections.deque = collections.deque(maxlen=20000)  # (marker, decoded wall time)
        self.last_luma = None
        self.decoded = 0
        self.unreadable = 0
        self._seq = 0
        self._tasks: list[asyncio.Task] = []
        self._reports: list = []
        self.silent = False  # True: send nothing by itself (a frozen or killed page)
        self.opened = asyncio.Event()
        self.welcome = asyncio.Event()
        self.first_frame = asyncio.Event()
        self.link_timeout, self.reconnect = link_timeout, reconnect
        self.last_heard = time.monotonic()
        self.drops: list[tuple[float, str, str]] = []  # (wall time, why, the peer's own state then)
        self.connects = 0
        self.reconnected = asyncio.Event()
        self._backoff = 0.5
        self._dropping = self._closing = False
        self._link_tasks: list[asyncio.Task] = []
        self._drop_tasks: list[asyncio.Task] = []  # peers being given up (and reconnects)

    @property
    def headers(self) -> dict:
        return {"Authorization": f"Bearer {self.token}"}

    async def connect(self, timeout: float = 20.0) -> None:
        await self._open(timeout)
        self._tasks.append(asyncio.ensure_future(self._heartbeat_loop()))
        if self.link_timeout is not None:
            self._tasks.append(asyncio.ensure_future(self._watch_link()))

    async def _open(self, timeout: float) -> None:
        PATCHES.for_receiver()
        self.channels, self.welcome = {}, asyncio.Event()
        async with httpx.AsyncClient(verify=self.verify, timeout=timeout) as http:
            r = await http.post(
                f"{self.url}/api/sessions",
                json={"name": self.name, "control": self.control, "client": self.client_key},
                headers=self.headers,
            )
            r.raise_for_status()
            body = r.json()
            self.session_id, self.video = body["id"], body["video"]
            self.ice = body.get("ice")
            self.pc = pc = RTCPeerConnection(ice.client_configuration(self.ice_override or self.ice))
            pc.on("datachannel", self._on_channel)
            pc.on("track", self._on_track)
            pc.on("connectionstatechange", lambda: self._on_state(pc))
            await pc.setRemoteDescription(RTCSessionDescription(**body["offer"]))
            await pc.setLocalDescription(await pc.createAnswer())
            sctp_link.widen_receive_buffers(pc)
            r = await http.post(
                f"{self.url}/api/sessions/{self.session_id}/answer",
                json={"sdp": pc.localDescription.sdp, "type": "answer"},
                headers=self.headers,
            )
            r.raise_for_status()
            await asyncio.wait_for(self.welcome.wait(), timeout)
            if body.get("pose_link") and self.use_pose_link:
                await self._open_pose_link(http, timeout)
        self.last_heard = time.monotonic()
        self.connects += 1

    async def _open_pose_link(self, http: httpx.AsyncClient, timeout: float) -> None:
        """A peer of its own for the hand samples, offered by this client (as the page does)."""
        pc = RTCPeerConnection(ice.client_configuration(self.ice_override or self.ice))
        channel = pc.createDataChannel("pose", ordered=False, maxRetransmits=0)
        opened = asyncio.Event()
        channel.on("open", opened.set)
        await pc.setLocalDescription(await pc.createOffer())
        r = await http.post(
            f"{self.url}/api/sessions/{self.session_id}/pose-link",
            json={"sdp": pc.localDescription.sdp, "type": "offer"},
            headers=self.headers,
        )
        r.raise_for_status()
        await pc.setRemoteDescription(RTCSessionDescription(**r.json()))
        await asyncio.wait_for(opened.wait(), timeout)
        self.link_pc, self.link_channel = pc, channel

    async def _close_pose_link(self) -> None:
        pc, self.link_pc, self.link_channel = self.link_pc, None, None
        if pc is not None:
            await pc.close()

    # -- the link's watch ------------------------------------------------------------
    def _on_state(self, pc) -> None:
        if pc is self.pc and pc.connectionState in ("failed", "closed"):
            self._drop(f"connection {pc.connectionState}")

    async def _watch_link(self) -> None:
        assert self.link_timeout is not None
        while True:
            await asyncio.sleep(min(0.25, self.link_timeout / 4))
            quiet = time.monotonic() - self.last_heard
            if quiet > self.link_timeout and not self._dropping:
                self._drop(f"no video and no message for {quiet:.1f} s")

    def _drop(self, why: str) -> None:
        """Give up on this peer (as the page does) and, if asked to, connect again."""
        if self._dropping or self._closing or self.pc is None:
            return
        self._dropping = True
        self.drops.append((time.time(), why, self.pc.connectionState))
        old, self.channels = self.pc, {}
        for t in self._link_tasks:
            t.cancel()
        self._link_tasks = []
        self._drop_tasks = [t for t in self._drop_tasks if not t.done()]
        self._drop_tasks.append(asyncio.ensure_future(self._after_drop(old)))

    async def _after_drop(self, old) -> None:
        await self._close_pose_link()
        await old.close()
        while self.reconnect:
            await asyncio.sleep(self._backoff)
            try:
                await self._open(timeout=max(5.0, 2 * (self.link_timeout or 5.0)))
            except Exception:  # the link is still down: try again, later
                self._backoff = min(5.0, self._backoff * 2)
                if self.pc is not None and self.pc is not old:
                    await self.pc.close()
                continue
            self._backoff = 0.5
            self.reconnected.set()
            break
        self._dropping = False

    def video_buffer(self):
        """The video receiver's jitter buffer (its holes given up and frames dropped
        waiting for a keyframe tell what the link cost the picture), or None."""
        for receiver in self.pc.getReceivers() if self.pc else []:
            if receiver.track is not None and receiver.track.kind == "video":
                return getattr(receiver, "_RTCRtpReceiver__jitter_buffer", None)
        return None

    def _on_channel(self, channel) -> None:
        self.channels[channel.label] = channel
        if channel.label == "control":
            channel.on("message", self._on_control)
        if {"pose", "control"} <= set(self.channels):
            self.opened.set()

    def _on_control(self, raw) -> None:
        self.last_heard = time.monotonic()
        msg = json.loads(raw)
        self.events.append(msg)
        if msg.get("type") == "pose_link" and msg.get("state") == "closed":  # the session's own channel, then
            self._link_tasks.append(asyncio.ensure_future(self._close_pose_link()))
        if msg.get("type") == "welcome":
            self.video = msg.get("video") or self.video
            self.welcome.set()

    def _on_track(self, track) -> None:
        if track.kind == "video":
            self._link_tasks.append(asyncio.ensure_future(self._read_video(track)))

    async def _read_video(self, track) -> None:
        while True:
            try:
                frame = await track.recv()
            except MediaStreamError:
                return
            self.last_heard = time.monotonic()
            now = time.time()
            img = frame.to_ndarray(format="yuv420p")
            luma = img[: frame.height]
            self.last_luma = luma
            self.decoded += 1
            layout = self._layout()
            full = (self.video or {}).get("width"), (self.video or {}).get("height")
            if layout and full[0] and frame.width != full[0]:  # the link's ladder sent it smaller
                luma = cv2.resize(luma, (int(full[0]), int(full[1])), interpolation=cv2.INTER_NEAREST)
            marker = frame_marker.read(luma, layout) if layout else None
            if marker is None:
                self.unreadable += 1
                continue
            self.frames.append((marker, now))
            if self.keep_luma_every and marker % self.keep_luma_every == 0:
                self._keep_luma(marker, img[: frame.height], full)
            self._reports.append([marker, now * 1e3, now * 1e3])
            self.first_frame.set()
            if len(self._reports) >= 5 and not self.silent:
                self.send_unreliable({"type": "frames", "items": self._reports})
                self._reports = []

    def _keep_luma(self, marker: int, luma: np.ndarray, full: tuple) -> None:
        if full[0] and luma.shape[1] != full[0]:  # smaller on the wire: scaled up as a screen would
            luma = cv2.resize(luma, (int(full[0]), int(full[1])), interpolation=cv2.INTER_LINEAR)
        self.kept_luma[marker] = np.ascontiguousarray(luma)
        while len(self.kept_luma) > KEPT_LUMAS:
            self.kept_luma.popitem(last=False)

    def _layout(self) -> frame_marker.MarkerLayout | None:
        m = (self.video or {}).get("marker")
        return frame_marker.MarkerLayout(**m) if m else None

    async def _heartbeat_loop(self) -> None:
        while True:
            await asyncio.sleep(self.heartbeat_period)
            if not self.silent:
                self.send_unreliable({"type": "heartbeat", "t": time.time() * 1e3})

    # -- sending ---------------------------------------------------------------------
    def send_control(self, msg: dict | str) -> None:
        ch = self.channels.get("control")
        if ch is not None and ch.readyState == "open":
            ch.send(msg if isinstance(msg, str) else json.dumps(msg))

    def send_unreliable(self, msg: dict) -> None:
        """Heartbeats and frame reports, as the page sends them: on the pose channel (the
        next one replaces a lost one), the control channel before that one is open."""
        ch = self.channels.get("pose")
        if ch is not None and ch.readyState == "open":
            ch.send(json.dumps(msg))
        else:
            self.send_control(msg)

    def send_raw_pose(self, raw) -> None:
        """On the pose link where it is open, the session's own pose channel otherwise."""
        link = self.link_channel
        if link is not None and link.readyState == "open":
            link.send(raw)
            return
        ch = self.channels.get("pose")
        if ch is not None and ch.readyState == "open":
            ch.send(raw)

    def send_pose(
        self, right: dict | None = None, left: dict | None = None, head: dict | None = None, source: str = "xr"
    ) -> None:
        self._seq += 1
        hands = {k: v for k, v in (("right", right), ("left", left)) if v is not None}
        msg = {"type": "pose", "seq": self._seq, "t": time.time() * 1e3, "source": source, "hands": hands}
        if head is not None:
            msg["head"] = head
        self.send_raw_pose(json.dumps(msg))

    def events_of(self, kind: str) -> list[dict]:
        return [e for e in self.events if e.get("type") == kind]

    async def close(self) -> None:
        self.reconnect, self._closing = False, True
        for t in self._tasks + self._link_tasks:
            t.cancel()
        # A peer being given up finishes its close first: cancelled there, it would cancel
        # the future aiortc's close hands every other caller (this one included).
        pending = [t for t in self._drop_tasks if not t.done()]
        if pending:
            _, still = await asyncio.wait(pending, timeout=DROP_CLOSE_WAIT)
            for t in still:  # a reconnect under way: its old peer is closed already
                t.cancel()
        await self._close_pose_link()
        if self.pc is not None:
            await self.pc.close()

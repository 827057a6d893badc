"""One connected page: its WebRTC peer, its data channels, what it may do.

The server makes the offer (a Quest browser's own createOffer() is known to stall)
with one send-only video track and two data channels: "pose", unordered with no
retransmits (latest wins), and "control", reliable, for everything else. Every
incoming message is validated; a bad one is counted and dropped.
"""

from __future__ import annotations

import asyncio
import collections
import logging
import secrets
import time
from typing import Protocol

from aiortc import RTCConfiguration, RTCPeerConnection, RTCRtpSender, RTCSessionDescription

from core.stats import percentiles
from teleop_server import frame_marker
from teleop_server.config import ServerConfig
from teleop_server.control_loop import ControlLoop
from teleop_server.messages import MessageError, RateLimit, Rejections, dumps, parse_control, parse_pose
from teleop_server.operators import Client
from teleop_server.video_track import FrameSource, PlainAiortcTrack, StereoVideoTrack

log = logging.getLogger(__name__)

POSE_RATE, POSE_BURST = 250.0, 50.0  # a headset sends 72-120 a second
CONTROL_RATE, CONTROL_BURST = 100.0, 100.0


def codec_preferences(preferred: str):
    """Video codecs in preference order: the chosen one first (H.264 constrained
    baseline, packetization-mode 1, is what Quest decodes in hardware), then the rest."""
    codecs = RTCRtpSender.getCapabilities("video").codecs
    mime = {"h264": "video/H264", "vp8": "video/VP8"}[preferred]

    def rank(c) -> tuple:
        params = c.parameters or {}
        baseline = str(params.get("profile-level-id", "")).lower().startswith("42e0")
        mode1 = str(params.get("packetization-mode", "")) == "1"
        return (c.mimeType != mime, not baseline, not mode1)

    media = sorted((c for c in codecs if c.mimeType != "video/rtx"), key=rank)
    return media + [c for c in codecs if c.mimeType == "video/rtx"]


class SessionHost(Protocol):
    """What a session needs of the stack that hosts it (the runtime): so this module
    never imports the runtime, which creates sessions."""

    config: ServerConfig
    control: ControlLoop
    frames: FrameSource
    low_latency: bool
    loop: asyncio.AbstractEventLoop | None

    def join(self, session: PeerSession) -> bool: ...

    def leave(self, session: PeerSession) -> None: ...

    def take_control(self, client_id: str) -> None: ...

    def release_control(self, client_id: str) -> None: ...

    def authority_message(self, session: PeerSession, kind: str, body: dict) -> None: ...

    def telemetry(self, session: PeerSession | None = None) -> dict: ...


class PeerSession:
    """One connected page: its peer connection, data channels, rate limits and reports."""

    def __init__(self, runtime: SessionHost, name: str, want_control: bool, client_key: str | None = None):
        self.runtime = runtime
        self.id = secrets.token_hex(8)
        self.client_key = client_key
        self.last_seen = time.monotonic()
        self.name = name[:64] or "operator"
        self.want_control = want_control
        self.answered = False  # one answer per offer: a second is refused
        self.opened = time.monotonic()
        # Who pressed a stop, for its reset: the page's own id survives its reconnects.
        self.endpoint = f"page:{client_key or self.id}"
        self.created = time.time()
        self.rejected = Rejections()
        self.received = collections.Counter()
        self.frame_latency: collections.deque = collections.deque(maxlen=5000)
        self.pose_oneway: collections.deque = collections.deque(maxlen=5000)
        self._pose_limit = RateLimit(POSE_RATE, POSE_BURST)
        self._control_limit = RateLimit(CONTROL_RATE, CONTROL_BURST)
        self.closed = asyncio.Event()
        self.pc = RTCPeerConnection(RTCConfiguration(iceServers=[]))
        if runtime.low_latency:
            self.track = StereoVideoTrack(runtime.frames, runtime.config.video.fps)
        else:
            self.track = PlainAiortcTrack(runtime.frames)
        transceiver = self.pc.addTransceiver(self.track, direction="sendonly")
        transceiver.setCodecPreferences(codec_preferences(runtime.config.video.codec))
        # Control first: its channel opens first, and the session joins before any pose can
        # arrive. Whichever opens first joins the session all the same.
        self.control_channel = self.pc.createDataChannel("control")
        self.pose_channel = self.pc.createDataChannel("pose", ordered=False, maxRetransmits=0)
        self._in_control: bool | None = None
        self.pose_channel.on("message", self._on_pose)
        self.control_channel.on("message", self._on_control)
        self.pose_channel.on("open", self._join)
        self.control_channel.on("open", self._on_open)
        self.pc.on("connectionstatechange", self._on_state)
        self.client = Client(self.id, self.name, self.send)
        self._telemetry: asyncio.Task | None = None

    # -- signaling -------------------------------------------------------------------
    async def offer(self) -> dict:
        await self.pc.setLocalDescription(await self.pc.createOffer())
        return {"sdp": self.pc.localDescription.sdp, "type": self.pc.localDescription.type}

    async def accept_answer(self, sdp: str, kind: str = "answer") -> None:
        if kind != "answer":
            raise ValueError("expected an SDP answer")
        self.answered = True
        await self.pc.setRemoteDescription(RTCSessionDescription(sdp=sdp, type="answer"))

    @property
    def codec(self) -> str | None:
        for t in self.pc.getTransceivers():
            if t.sender.track is self.track and t._codecs:
                return t._codecs[0].mimeType
        return None

    # -- channel events --------------------------------------------------------------
    @property
    def connected(self) -> bool:
        """Its data channels have opened and it has joined."""
        return self._in_control is not None

    def _join(self) -> bool:
        if self._in_control is None:
            self._in_control = self.runtime.join(self)
        return self._in_control

    def _on_open(self) -> None:
        in_control = self._join()
        self.send(
            {
                "type": "welcome",
                "id": self.id,
                "in_control": in_control,
                "video": self.runtime.frames.describe(),
                "server_time": time.time() * 1e3,
                "heartbeat_timeout": self.runtime.config.control.heartbeat_timeout,
            }
        )
        self._telemetry = asyncio.ensure_future(self._telemetry_loop())

    async def _on_state(self) -> None:
        state = self.pc.connectionState
        log.info("session %s (%s): connection %s", self.id, self.name, state)
        if state in ("failed", "closed"):
            await self.close()

    def _on_pose(self, raw) -> None:
        arrival = time.time()
        self.last_seen = time.monotonic()
        if not self._pose_limit.allow():
            self.rejected.add("pose rate")
            return
        try:
            msg = parse_pose(raw)
        except MessageError as e:
            self.rejected.add(f"pose: {e}")
            return
        self.received["pose"] += 1
        self.pose_oneway.append(arrival * 1e3 - msg.t)
        reason = self.runtime.control.submit(self.id, msg)
        if reason is not None:
            self.rejected.add(f"pose: {reason}")
        record = getattr(self.runtime, "record", None)
        if record is not None:  # after the control loop has it
            record.pose(self, msg)

    def _on_control(self, raw) -> None:
        self.last_seen = time.monotonic()
        if not self._control_limit.allow():
            self.rejected.add("control rate")
            return
        try:
            msg = parse_control(raw)
        except MessageError as e:
            self.rejected.add(f"control: {e}")
            return
        self.received[msg.type] += 1
        try:
            self._handle(msg.type, msg.body)
        except (PermissionError, ValueError, KeyError) as e:  # refused: say why, nothing more
            self.send({"type": "error", "message": f"{msg.type}: {e}"})
        except Exception as e:  # a valid message the server cannot act on: say so, keep going
            log.exception("control message %s failed", msg.type)
            self.send({"type": "error", "message": f"{msg.type}: {e}"})

    def _handle(self, kind: str, body: dict) -> None:
        rt = self.runtime
        if kind == "heartbeat":
            rt.control.heartbeat(self.id)
        elif kind == "ping":
            self.send({"type": "pong", "id": body.get("id"), "t": body.get("t"), "server_time": time.time() * 1e3})
        elif kind == "take_control":
            rt.take_control(self.id)
        elif kind == "release_control":
            rt.release_control(self.id)
        elif kind == "frames":
            self._frame_reports(body["items"])
        elif kind == "hello":
            pass
        else:
            rt.authority_message(self, kind, body)

    def _frame_reports(self, items: list) -> None:
        source = self.runtime.frames
        latest = source.latest()
        if latest is None:
            return
        for item in items:
            marker, presented_ms, decoded_ms = item[:3]
            number = frame_marker.unwrap(int(marker), latest.number)
            number = self.track.rtp_index.frame_of(number, int(item[6]) if len(item) == 7 else None)
            times = source.frame_times(number)
            if times is None:
                self.rejected.add("frame report: unknown frame")
                continue
            extra = (item[3] / 1e3, item[4] / 1e3, item[5] / 1e3) if len(item) >= 6 else (None, None, None)
            self.frame_latency.append(
                (number, times.capture, times.converted, times.sent, decoded_ms / 1e3, presented_ms / 1e3, times)
                + extra
            )

    # -- outgoing --------------------------------------------------------------------
    def send(self, event: dict) -> None:
        """Queue an event for the page (safe from any thread)."""
        loop = self.runtime.loop
        text = dumps(event)
        try:
            loop.call_soon_threadsafe(self._send_now, text)
        except RuntimeError:
            pass

    def _send_now(self, text: str) -> None:
        if self.control_channel.readyState == "open":
            try:
                self.control_channel.send(text)
            except Exception:
                log.debug("could not send to %s", self.id, exc_info=True)

    def latency_summary(self) -> dict:
        rows = list(self.frame_latency)
        g2g = [(r[5] - r[1]) * 1e3 for r in rows]  # presented - capture
        return {
            "frames": len(rows),
            "glass_to_glass_ms": percentiles(g2g),
            "pose_one_way_ms": percentiles(list(self.pose_oneway)),
        }

    async def _telemetry_loop(self) -> None:
        period = 1.0 / self.runtime.config.telemetry_hz
        failures = 0
        try:
            while not self.closed.is_set():
                await asyncio.sleep(period)
                try:
                    recent = list(self.frame_latency)[-60:]
                    g2g = [(r[5] - r[1]) * 1e3 for r in recent]
                    self.send(
                        self.runtime.telemetry(self)
                        | {
                            "glass_to_glass_ms": percentiles(g2g, (50, 95)) if g2g else None,
                            "rejected": self.rejected.total,
                            "frames_sent": self.track.sent,
                        }
                    )
                except Exception:  # one bad snapshot must not end the page's telemetry
                    failures += 1
                    if failures == 1 or failures % 100 == 0:
                        log.exception("telemetry for %s failed (%d times)", self.id, failures)
        except asyncio.CancelledError:
            pass

    async def close(self) -> None:
        if self.closed.is_set():
            return
        self.closed.set()
        if self._telemetry is not None:
            self._telemetry.cancel()
        self.track.stop()
        self.runtime.leave(self)
        await self.pc.close()

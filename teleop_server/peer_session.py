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
from typing import TYPE_CHECKING

from aiortc import RTCPeerConnection, RTCRtpSender, RTCSessionDescription

from teleop_core.stats import percentiles
from teleop_server.hosts import SessionHost
from teleop_server.messages import (
    MAX_POSE_BYTES,
    UNRELIABLE_TYPES,
    ControlMessage,
    MessageError,
    RateLimit,
    Rejections,
    control_from,
    decode,
    dumps,
    parse_control,
    pose_from,
)
from teleop_server.operators import Client
from teleop_webrtc import careful_resend, frame_marker, ice, sctp_link, transport_cc
from teleop_webrtc.link_adaptation import QualityLadder, RateController, link_bound, link_quality
from teleop_webrtc.transport_feedback import DeliveryReading, DeliveryWatch
from teleop_webrtc.video_track import PlainAiortcTrack, StereoVideoTrack

if TYPE_CHECKING:
    from teleop_server.pose_link import LinkedPose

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
        self.received: collections.Counter[str] = collections.Counter()
        self.frame_latency: collections.deque = collections.deque(maxlen=5000)
        self.pose_oneway: collections.deque = collections.deque(maxlen=5000)
        self._pose_limit = RateLimit(POSE_RATE, POSE_BURST)
        self._control_limit = RateLimit(CONTROL_RATE, CONTROL_BURST)
        self.closed = asyncio.Event()
        self.pc = RTCPeerConnection(ice.aiortc_configuration(runtime.config.ice))
        if runtime.low_latency:
            self.track: StereoVideoTrack | PlainAiortcTrack = StereoVideoTrack(runtime.frames, runtime.config.video.fps)
        else:
            self.track = PlainAiortcTrack(runtime.frames)
        transceiver = self.pc.addTransceiver(self.track, direction="sendonly")
        transceiver.setCodecPreferences(codec_preferences(runtime.config.video.codec))
        self.sender = transceiver.sender
        # Audio beside the video: the robot's microphone out, the operator's voice in (only
        # while push-to-talk is held, and heard only from the page that holds control).
        self.audio_track = None
        self.voice = None
        self._voice_task: asyncio.Task | None = None
        if runtime.audio is not None:
            from teleop_webrtc.audio import MicrophoneTrack, VoiceReceiver

            self.audio_track = MicrophoneTrack(runtime.audio)
            self.pc.addTransceiver(self.audio_track, direction="sendrecv")
            self.voice = VoiceReceiver(runtime.speaker, lambda: runtime.control.holder == self.id)
            self.pc.on("track", self._on_track)
        video = runtime.config.video
        # The low-latency pipeline follows the link (bitrate, then frame rate and size);
        # the plain-aiortc baseline keeps aiortc's own REMB-only behaviour.
        self.rate = RateController(video.bitrate_start, video.bitrate_min, video.bitrate_max)
        self.delivery: DeliveryWatch | None = None
        if runtime.low_latency:
            careful_resend.take_care(self.sender, self._on_nacks, self.rate.draining)
            if video.transport_feedback:
                self.delivery = DeliveryWatch()
                self.rate.queue_probe = self.delivery.queue
                transport_cc.watch_delivery(self.sender, self.delivery, self._on_delivery)
        self.ladder: QualityLadder | None = None
        self.link: dict = {}
        self._adapt: asyncio.Task | None = None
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
        self._preview: asyncio.Task | None = None
        self._progress = sctp_link.LinkProgress()

    def silent_for(self, now: float) -> float:
        """Seconds since the peer was last heard: a message, or its link taking in new
        data (a flood it sent still draining is not silence)."""
        if self._progress.moved(self.pc):
            self.last_seen = now
        return now - self.last_seen

    # -- signaling -------------------------------------------------------------------
    async def offer(self) -> dict:
        await self.pc.setLocalDescription(await self.pc.createOffer())
        sctp_link.widen_receive_buffers(self.pc)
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

    def _on_track(self, track) -> None:
        if track.kind == "audio" and self.voice is not None and self._voice_task is None:
            self._voice_task = asyncio.ensure_future(self.voice.run(track))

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
                # What the page needs to predict the arm: the clutch's numbers and the gripper.
                "arm": {
                    "retarget": self.runtime.control.arm.retarget.definition(),
                    "gripper": self.runtime.control.arm.config.arm.gripper_shape,
                },
            }
        )
        self._telemetry = asyncio.ensure_future(self._telemetry_loop())
        self._adapt = asyncio.ensure_future(self._adapt_loop())
        self._preview = asyncio.ensure_future(self._preview_loop())

    async def _on_state(self) -> None:
        state = self.pc.connectionState
        log.info("session %s (%s): connection %s", self.id, self.name, state)
        if state in ("failed", "closed"):
            await self.close()

    def _on_pose(self, raw, linked: LinkedPose | None = None) -> None:
        """The pose channel (unreliable): poses, and the frequent messages the next one
        replaces (heartbeats, frame reports); each decoded once and dispatched on its type.
        `linked`: a pose that came on the page's pose link (when, and whether the arm has it)."""
        arrival = time.time() if linked is None else linked.arrival
        self.last_seen = time.monotonic()
        if linked is None and not self._pose_limit.allow():  # the link keeps its own
            self.rejected.add("pose rate")
            return
        try:
            data = decode(raw, MAX_POSE_BYTES)
            if data.get("type") != "pose":
                self._on_unreliable(control_from(data))
                return
            msg = pose_from(data)
        except MessageError as e:
            self.rejected.add(f"pose: {e}")
            return
        self.received["pose"] += 1
        self.pose_oneway.append(arrival * 1e3 - msg.t)
        reason = self.runtime.control.submit(self.id, msg, linked)
        if reason is not None:
            self.rejected.add(f"pose: {reason}")
        record = self.runtime.record
        if record is not None:  # after the control loop has it
            record.pose(self, msg)

    def linked_pose(self, pose: LinkedPose) -> None:
        """A message the page's pose link brought (`teleop_server.pose_link`)."""
        self.received["linked"] += 1
        self._on_pose(pose.raw, pose)

    def link_refused(self, reason: str) -> None:
        self.rejected.add(f"pose link: {reason}")

    def link_closed(self) -> None:
        """The page's pose link is gone: its samples come the session's own way again."""
        if not self.closed.is_set():
            self.send({"type": "pose_link", "state": "closed"})

    def _on_unreliable(self, msg: ControlMessage) -> None:
        if msg.type not in UNRELIABLE_TYPES and msg.type != "estop":
            # A command must come reliably; a stop is never refused for the way it came.
            self.rejected.add(f"pose: {msg.type} belongs on the control channel")
            return
        self.received[msg.type] += 1
        self._handle(msg.type, msg.body)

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
        if loop is None:
            return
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
                            "link": self.link or None,
                        }
                    )
                except Exception:  # one bad snapshot must not end the page's telemetry
                    failures += 1
                    if failures == 1 or failures % 100 == 0:
                        log.exception("telemetry for %s failed (%d times)", self.id, failures)
        except asyncio.CancelledError:
            pass

    async def _preview_loop(self, rate: float = 60.0) -> None:
        """The arm's preview for the page's ghost, unreliably at the pose rate while the arm
        follows (newest wins); otherwise when it changes, and a few times a second."""
        failures, last, sent_at = 0, None, 0.0
        try:
            while not self.closed.is_set():
                await asyncio.sleep(1.0 / rate)
                if self.pose_channel.readyState != "open":
                    continue
                try:
                    preview = self.runtime.preview()
                    text = dumps(preview)
                    now = time.monotonic()
                    if not preview["engaged"] and text == last and now - sent_at < 0.25:
                        continue
                    self.pose_channel.send(text)
                    last, sent_at = text, now
                except Exception:
                    failures += 1
                    if failures == 1 or failures % 100 == 0:
                        log.exception("arm preview for %s failed (%d times)", self.id, failures)
        except asyncio.CancelledError:
            pass

    def _on_nacks(self, newest_age: float | None, loss: float | None, sent_bps: float | None) -> None:
        """The receiver asked for lost packets: cut the rate now if the loss says so,
        rather than at the next look at the statistics."""
        if loss is not None:
            self.rate.on_nacks(loss, time.monotonic(), sent_bps, newest_age)

    def _on_delivery(self, reading: DeliveryReading) -> None:
        """The receiver's transport-wide feedback, read: a link that slowed is answered
        now, within a frame or two, not at the next look at the statistics."""
        self.rate.on_delivery(
            reading.capacity_bps, reading.queue_s, reading.send_bps, time.monotonic(), reading.received_bps
        )
        self.link["capacity_kbps"] = None if reading.capacity_bps is None else round(reading.capacity_bps / 1e3)
        self.link["queue_ms"] = None if reading.queue_s is None else round(reading.queue_s * 1e3)

    async def _adapt_loop(self, period: float = 0.25) -> None:
        """Feed the receiver's reports to the rate controller, and the ladder's choice to
        the track and its encoder; keep the figures the HUD shows."""
        from aiortc.stats import RTCOutboundRtpStreamStats, RTCRemoteInboundRtpStreamStats

        last_report, last_sent = None, None
        adaptive = isinstance(self.track, StereoVideoTrack)
        try:
            while not self.closed.is_set():
                await asyncio.sleep(period)
                encoder = careful_resend.sender_encoder(self.sender)
                if adaptive and encoder is not None and getattr(encoder, "rate", False) is None:
                    encoder.rate = self.rate  # from now on its target is the controller's
                try:
                    stats = await self.sender.getStats()
                except Exception:
                    continue
                now = time.monotonic()
                for s in stats.values():
                    if isinstance(s, RTCRemoteInboundRtpStreamStats) and s.timestamp != last_report:
                        last_report = s.timestamp
                        rtt = None if s.roundTripTime is None else s.roundTripTime * 1e3
                        self.rate.on_report(s.fractionLost / 256.0, rtt, s.packetsLost, now)
                    elif isinstance(s, RTCOutboundRtpStreamStats):
                        sent_bps = None
                        if last_sent is not None and now > last_sent[0]:
                            sent_bps = (s.bytesSent - last_sent[1]) * 8 / (now - last_sent[0])
                            self.link["sent_kbps"] = (
                                0.8 * self.link.get("sent_kbps", sent_bps / 1e3) + 0.2 * sent_bps / 1e3
                            )
                        last_sent = (now, s.bytesSent)
                        if sent_bps is not None:
                            self.rate.on_sent(self.link["sent_kbps"] * 1e3)
                if encoder is None:
                    continue  # no frame encoded yet
                controlled = getattr(encoder, "rate", None) is self.rate
                target = self.rate.target if controlled else int(getattr(encoder, "target_bitrate", 0))
                if isinstance(self.track, StereoVideoTrack):
                    size = self.runtime.frames.size
                    if self.ladder is None and size is not None:
                        self.ladder = QualityLadder(self.track.max_fps, size[0] * size[1])
                    if self.ladder is not None:
                        rung = self._climb_or_step(self.ladder, target, now)
                        self.track.set_quality(rung.fps, rung.scale)
                        if controlled:
                            encoder.fps = min(rung.fps, self.track.max_fps)
                report = self.rate.report
                self.link.update(
                    {
                        "target_kbps": round(target / 1e3),
                        "estimate_kbps": round(self.rate.estimate / 1e3),
                        "loss": round(report.fraction_lost, 3),
                        "rtt_ms": None if report.rtt_ms is None else round(report.rtt_ms, 1),
                        "fps": self.ladder.rung.fps if self.ladder else self.runtime.config.video.fps,
                        "scale": self.ladder.rung.scale if self.ladder else 1.0,
                        "quality": link_quality(
                            report.fraction_lost,
                            report.rtt_ms,
                            target,
                            self.runtime.config.video.bitrate_min,
                            None if "sent_kbps" not in self.link else self.link["sent_kbps"] * 1e3,
                        ),
                        "keyframes": getattr(encoder, "keyframes", None),
                        "drains": self.rate.drains,  # pauses while an overflowed queue drained
                        "capacity_cuts": self.rate.capacity_cuts,  # the link was seen to slow
                        "resent": getattr(self.sender, "resent", 0),
                        "adaptive": controlled,
                    }
                )
        except asyncio.CancelledError:
            pass

    def _climb_or_step(self, ladder: QualityLadder, target: float, now: float):
        """The ladder's rung for `target`; a step said in the log (what changed and why)."""
        sent_kbps = self.link.get("sent_kbps")
        bound = link_bound(
            target,
            None if sent_kbps is None else sent_kbps * 1e3,
            self.rate.report.fraction_lost,
            self.rate,
            now,
            since_start=now - self.opened,
        )
        before = ladder.rung
        rung = ladder.update(target, now, link_bound=bound)
        if rung == before:
            return rung
        log.info(
            "session %s (%s): video %g fps at %.0f %% size (target %.2f Mb/s, sent %s, %s)",
            self.id,
            self.name,
            rung.fps,
            rung.scale * 100,
            target / 1e6,
            "-" if sent_kbps is None else f"{sent_kbps / 1e3:.2f} Mb/s",
            "the link holds it" if bound else "the picture needs less",
        )
        return rung

    async def close(self) -> None:
        if self.closed.is_set():
            return
        self.closed.set()
        if self._telemetry is not None:
            self._telemetry.cancel()
        if self._adapt is not None:
            self._adapt.cancel()
        if self._preview is not None:
            self._preview.cancel()
        self.track.stop()
        if self.audio_track is not None:
            self.audio_track.stop()
        if self._voice_task is not None:
            self._voice_task.cancel()
        self.runtime.leave(self)
        await self.pc.close()

"""Transport-wide feedback, which aiortc neither offers, reads (it takes it for a NACK)
nor sends: here it does all three, so that the sender sees a link slow down within a
frame (`teleop_webrtc.transport_feedback` holds the logic). Applied through
`teleop_webrtc.patches.PATCHES`."""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass
from struct import pack, unpack

from aiortc import rtp
from aiortc.codecs import CODECS, HEADER_EXTENSIONS
from aiortc.rtcdtlstransport import RtpRouter
from aiortc.rtcrtpparameters import RTCRtcpFeedback, RTCRtpHeaderExtensionParameters
from aiortc.rtcrtpreceiver import RTCRtpReceiver
from aiortc.rtcrtpsender import RTCRtpSender

from teleop_webrtc import transport_feedback as tf

TRANSPORT_CC_ID = 5  # aiortc uses 1 (mid) and 3 (abs-send-time), the playout delay 6


def offer_transport_feedback(enabled: bool) -> None:
    """Offer and accept transport-wide feedback on video (the header extension and the
    `transport-cc` RTCP feedback), or stop offering it."""
    video = HEADER_EXTENSIONS["video"]
    video[:] = [e for e in video if e.uri != tf.URI]
    feedback = RTCRtcpFeedback(type="transport-cc")
    for codec in CODECS["video"]:
        codec.rtcpFeedback[:] = [f for f in codec.rtcpFeedback if f != feedback]
    if enabled:
        video.append(RTCRtpHeaderExtensionParameters(id=TRANSPORT_CC_ID, uri=tf.URI))
        for codec in CODECS["video"]:
            if not codec.mimeType.lower().endswith("/rtx"):
                codec.rtcpFeedback.append(feedback)


@dataclass
class TransportFeedbackPacket(rtp.RtcpRtpfbPacket):
    """An RTCP transport-wide feedback packet, its FCI kept as it came."""

    fci: bytes = b""

    def __bytes__(self) -> bytes:
        body = pack("!LL", self.ssrc, self.media_ssrc) + self.fci
        return rtp.pack_rtcp_packet(rtp.RTCP_RTPFB, self.fmt, body)


def _read_feedback() -> None:
    """Parse the feedback as itself, and route it to whichever sender stamps the
    extension: the feedback's media SSRC may be the resends' (RTX) stream."""
    parse_rtpfb = rtp.RtcpRtpfbPacket.parse.__func__  # type: ignore[attr-defined]

    def parse(cls, data: bytes, fmt: int):
        if fmt != tf.FMT:
            return parse_rtpfb(cls, data, fmt)
        if len(data) < 8:
            raise ValueError("RTCP transport feedback length is invalid")
        ssrc, media_ssrc = unpack("!LL", data[:8])
        return TransportFeedbackPacket(fmt=fmt, ssrc=ssrc, media_ssrc=media_ssrc, fci=bytes(data[8:]))

    rtp.RtcpRtpfbPacket.parse = classmethod(parse)  # type: ignore[method-assign, assignment]
    route_rtcp = RtpRouter.route_rtcp

    def route(self, packet):
        if isinstance(packet, TransportFeedbackPacket):
            return {s for s in self.senders.values() if getattr(s, "delivery_watch", None) is not None}
        return route_rtcp(self, packet)

    RtpRouter.route_rtcp = route  # type: ignore[method-assign]


def _hand_feedback_to_watch() -> None:
    """A sender that `watch_delivery` set up reads the feedback into its watch."""
    handle_rtcp = RTCRtpSender._handle_rtcp_packet

    async def _handle_rtcp_packet(self, packet):
        if not isinstance(packet, TransportFeedbackPacket):
            return await handle_rtcp(self, packet)
        watch = getattr(self, "delivery_watch", None)
        if watch is None:
            return
        try:
            feedback = tf.parse_feedback(packet.fci)
        except ValueError:
            watch.malformed += 1
            return
        reading = watch.on_feedback(feedback, time.monotonic())
        hook = getattr(self, "on_delivery", None)
        if reading is not None and hook is not None:
            hook(reading)

    RTCRtpSender._handle_rtcp_packet = _handle_rtcp_packet  # type: ignore[method-assign]


def _stamp_packets() -> None:
    """A packet goes out stamped by its header map, where the map can stamp."""
    serialize = rtp.RtpPacket.serialize

    def serialize_stamped(self, *args, **kwargs) -> bytes:
        stamp = getattr(args[0] if args else kwargs.get("extensions_map"), "stamp", None)
        if stamp is not None:
            stamp(self)
        return serialize(self, *args, **kwargs)

    rtp.RtpPacket.serialize = serialize_stamped  # type: ignore[method-assign]


def _send_feedback() -> None:
    """A receiver logs the arrival of each packet that carries the extension and sends
    the feedback when due (aiortc's receiver sends none)."""
    handle_rtp = RTCRtpReceiver._handle_rtp_packet

    async def _handle_rtp_packet(self, packet, arrival_time_ms: int) -> None:
        seq = packet.extensions.transport_sequence_number
        if seq is not None:
            arrivals = self.__dict__.get("arrival_log")
            if arrivals is None:
                arrivals = self.__dict__["arrival_log"] = tf.ArrivalLog()
            now_us = time.monotonic_ns() // 1000
            arrivals.add(seq, now_us)
            ssrc = getattr(self, "_RTCRtpReceiver__rtcp_ssrc", None)
            if ssrc is not None and arrivals.due(now_us):
                data = arrivals.take(ssrc, packet.ssrc, now_us)
                if data is not None:
                    with contextlib.suppress(ConnectionError):
                        await self.transport._send_rtp(data)
        await handle_rtp(self, packet, arrival_time_ms)

    RTCRtpReceiver._handle_rtp_packet = _handle_rtp_packet  # type: ignore[method-assign]


def handle_transport_feedback() -> None:
    """Read transport-wide feedback where it comes, stamp the packets of a sender that
    `watch_delivery` set up, and send the feedback for packets that carry the extension."""
    _read_feedback()
    _hand_feedback_to_watch()
    _stamp_packets()
    _send_feedback()


class _StampingMap(rtp.HeaderExtensionsMap):
    """A sender's header map that stamps each packet with the next transport-wide
    sequence number, where the extension was negotiated."""

    def __init__(self, watch) -> None:
        super().__init__()
        self._watch = watch

    def stamp(self, packet) -> None:
        ids = getattr(self, "_HeaderExtensionsMap__ids", None)
        if ids is not None and ids.transport_sequence_number:
            size = len(packet.payload) + 12 + 4 * (1 + len(packet.csrc))
            packet.extensions.transport_sequence_number = self._watch.on_sent(size + 16, time.monotonic())


def watch_delivery(sender, watch, on_reading) -> None:
    """Stamp `sender`'s packets with transport-wide sequence numbers (where the
    extension is negotiated), log them in `watch` (a DeliveryWatch), and hand each
    reading of the receiver's feedback to `on_reading`. Call before negotiation."""
    sender._RTCRtpSender__rtp_header_extensions_map = _StampingMap(watch)
    sender.delivery_watch = watch
    sender.on_delivery = on_reading

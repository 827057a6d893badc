"""Everything this stack changes about aiortc/aioice's defaults, in one place.

- DTLS capped at 1.2: with OpenSSL 3.5+/4.x the DTLS 1.3 ClientHello carries
  post-quantum key shares (about 3.3 KB), goes out as several datagrams, and
  Chromium drops them; the handshake never completes. A DTLS 1.2 hello is ~170 bytes.
- Loopback ICE (opt-in): aioice never offers 127.0.0.1; a server and client on one
  machine inside an isolated network namespace have nothing else.
- Encoder bitrate: aiortc has no API for it, only module constants clamping REMB.
- Zero playout delay: aiortc cannot send the RTP playout-delay header extension.
  With it at min = max = 0 Chromium shows each video frame as soon as it is decoded
  instead of holding it in its jitter buffer (the page's `jitterBufferTarget = 0`
  only lowers the minimum).
- Marker-bit frame release and lost packets given up on (receiving side): see
  `release_video_frames_on_marker`.
- A sender's encoder: aiortc keeps it private; the link adaptation needs it.
- NACKs answered with care (`resend_with_care`): a resend at most once a round trip,
  none for a packet the receiver has given up (a keyframe instead), none while a queue
  drains; each NACK's first-time loss goes to the link adaptation at once (a receiver
  report comes about once a second).
- Transport-wide feedback (`negotiate_transport_feedback`): aiortc neither offers it,
  reads it (it takes it for a NACK) nor sends it; here it does all three, so that the
  sender sees a link slow down within a frame (teleop_webrtc.transport_feedback).
"""

from __future__ import annotations

import collections
import contextlib
import logging
import time
from dataclasses import dataclass
from struct import pack, unpack

log = logging.getLogger(__name__)

DTLS1_2_VERSION = 0xFEFD

_applied = {"dtls": False, "loopback": False}


def cap_dtls_at_1_2() -> None:
    """Make every aiortc DTLS context offer at most DTLS 1.2 (idempotent)."""
    if _applied["dtls"]:
        return
    from aiortc.rtcdtlstransport import RTCCertificate

    original = RTCCertificate._create_ssl_context

    def _create_ssl_context(self, *args, **kwargs):
        ctx = original(self, *args, **kwargs)
        ctx.set_max_proto_version(DTLS1_2_VERSION)
        return ctx

    _create_ssl_context.__wrapped__ = original
    RTCCertificate._create_ssl_context = _create_ssl_context
    _applied["dtls"] = True


def offer_loopback_candidates() -> None:
    """Let aioice gather 127.0.0.1 as a host candidate (tests, same-machine benchmarks)."""
    if _applied["loopback"]:
        return
    import aioice.ice

    original = aioice.ice.get_host_addresses

    def get_host_addresses(use_ipv4: bool, use_ipv6: bool) -> list[str]:
        addresses = original(use_ipv4, use_ipv6)
        if use_ipv4 and "127.0.0.1" not in addresses:
            addresses.append("127.0.0.1")
        return addresses

    aioice.ice.get_host_addresses = get_host_addresses
    _applied["loopback"] = True


@dataclass(frozen=True)
class BitrateLimits:
    """Start, minimum and maximum bitrate of a video encoder, bits per second."""

    start: int  # bits/s before the receiver's first estimate (REMB)
    minimum: int
    maximum: int


def set_video_bitrate(codec: str, limits: BitrateLimits) -> None:
    """Set aiortc's encoder bitrate for a codec ('h264' or 'vp8')."""
    from aiortc.codecs import h264, vpx

    module = {"h264": h264, "vp8": vpx}[codec]
    if not 0 < limits.minimum <= limits.start <= limits.maximum:
        raise ValueError(f"bitrates must satisfy 0 < min <= start <= max, got {limits}")
    module.MIN_BITRATE = limits.minimum
    module.DEFAULT_BITRATE = limits.start
    module.MAX_BITRATE = limits.maximum


def apply(loopback: bool = False) -> None:
    cap_dtls_at_1_2()
    resend_with_care()
    if loopback:
        offer_loopback_candidates()


PLAYOUT_DELAY_URI = "http://www.webrtc.org/experiments/rtp-hdrext/playout-delay"
PLAYOUT_DELAY_ID = 6  # aiortc uses 1 (mid) and 3 (abs-send-time) for video
#: 12 bits minimum, 12 bits maximum, in 10 ms units: both zero, show frames at once.
ZERO_PLAYOUT_DELAY = b"\x00\x00\x00"


def ask_for_zero_playout_delay(enabled: bool = True) -> None:
    """Offer the playout-delay extension on video (or stop offering it) and, where the
    answer accepts it, carry min = max = 0 in every video packet."""
    from aiortc import rtp
    from aiortc.codecs import HEADER_EXTENSIONS
    from aiortc.rtcrtpparameters import RTCRtpHeaderExtensionParameters

    video = HEADER_EXTENSIONS["video"]
    video[:] = [e for e in video if e.uri != PLAYOUT_DELAY_URI]
    if enabled:
        video.append(RTCRtpHeaderExtensionParameters(id=PLAYOUT_DELAY_ID, uri=PLAYOUT_DELAY_URI))
    if _applied.get("playout"):
        return
    configure, pack = rtp.HeaderExtensionsMap.configure, rtp.HeaderExtensionsMap.set

    def configure_with_playout_delay(self, parameters) -> None:
        configure(self, parameters)
        self.playout_delay_id = next((e.id for e in parameters.headerExtensions if e.uri == PLAYOUT_DELAY_URI), None)

    def set_with_playout_delay(self, values) -> tuple[int, bytes]:
        profile, value = pack(self, values)
        ext_id = getattr(self, "playout_delay_id", None)
        if ext_id is None:
            return profile, value
        return rtp.pack_header_extensions(rtp.unpack_header_extensions(profile, value) + [(ext_id, ZERO_PLAYOUT_DELAY)])

    rtp.HeaderExtensionsMap.configure = configure_with_playout_delay
    rtp.HeaderExtensionsMap.set = set_with_playout_delay
    _applied["playout"] = True


#: A hole in the video's packets is waited for (a NACK may bring it back) until the
#: stream is this far past it, in RTP time (90 kHz): then its frames are given up ...
GIVE_UP_HOLE_TICKS = 90 * 300
#: ... or longer where resent packets have been seen to come later than that (a long
#: round trip), half as long again as the latest of the last few, at most this long.
MOST_HOLE_WAIT_TICKS = 90 * 1000
LATE_PACKETS_REMEMBERED = 16
#: After giving up, frames wait for a keyframe (as a browser does), at most this long.
KEYFRAME_WAIT_TICKS = 90 * 1500


def _is_h264_keyframe(data: bytes) -> bool:
    """An IDR slice or a sequence parameter set in an Annex B access unit."""
    i = data.find(b"\x00\x00\x01")
    while i >= 0 and i + 3 < len(data):
        if data[i + 3] & 0x1F in (5, 7):
            return True
        i = data.find(b"\x00\x00\x01", i + 3)
    return False


def _begins_with_sps(data: bytes) -> bool:
    """An Annex B payload whose first NAL unit is a sequence parameter set."""
    for code in (b"\x00\x00\x00\x01", b"\x00\x00\x01"):
        if data.startswith(code):
            return len(data) > len(code) and data[len(code)] & 0x1F == 7
    return False


def _ticks_after(a: int, b: int) -> int:
    """How far RTP timestamp `a` is after `b` (32-bit, wrapping)."""
    d = (a - b) & 0xFFFFFFFF
    return d - (1 << 32) if d >= 1 << 31 else d


def release_video_frames_on_marker() -> None:
    """aiortc's receiver only knows a video frame is complete when the next frame's
    first packet arrives: one frame interval of added latency. The RTP marker bit ends
    a frame; release it then (the receiving side, used by the Python client).

    aiortc also waits for a lost packet until 512 more have come (seconds of video at a
    low rate): one packet lost for good, its retransmission too, freezes the picture. Here
    a hole is given up once the stream is 300 ms past it (longer where resent packets
    have come later, up to a second), or at once when a keyframe has begun after it:
    the frames up to the next frame's start are dropped, a keyframe is asked for (PLI),
    and frames until it are dropped too, since they refer to what was lost (at most
    1.5 s; a browser waits the same way)."""
    if _applied.get("marker"):
        return
    import aiortc.rtcrtpreceiver as receiver
    from aiortc.jitterbuffer import JitterBuffer, JitterFrame

    class MarkerJitterBuffer(JitterBuffer):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            self.newest_timestamp: int | None = None
            self.given_up = 0  # holes given up on
            self.dropped_for_keyframe = 0  # whole frames dropped waiting for the keyframe
            self._ask_keyframe = False
            self._keyframe_wait_since: int | None = None
            self._late: collections.deque[int] = collections.deque(maxlen=LATE_PACKETS_REMEMBERED)

        def hole_wait_ticks(self) -> int:
            """How far past a hole the stream may go before it is given up: long enough
            for the resends this link has brought (how late they came, in stream time)."""
            latest = max(self._late, default=0)
            return min(MOST_HOLE_WAIT_TICKS, max(GIVE_UP_HOLE_TICKS, latest * 3 // 2))

        def add(self, packet):
            if self.newest_timestamp is None or _ticks_after(packet.timestamp, self.newest_timestamp) > 0:
                self.newest_timestamp = packet.timestamp
            else:
                lag = _ticks_after(self.newest_timestamp, packet.timestamp)
                if lag > 0:  # a packet of an older frame: resent or reordered, this late
                    self._late.append(lag)
            pli, frame = super().add(packet)
            if frame is not None and self._keyframe_wait_since is not None:
                waited = _ticks_after(frame.timestamp, self._keyframe_wait_since)
                if frame.data.startswith(b"\x00\x00\x00\x01") and not _is_h264_keyframe(frame.data):
                    if waited < KEYFRAME_WAIT_TICKS:
                        frame = None  # it refers to what was lost
                        self.dropped_for_keyframe += 1
                    else:
                        self._keyframe_wait_since = None
                else:
                    self._keyframe_wait_since = None
            if self._ask_keyframe:
                self._ask_keyframe, pli = False, True
            return pli, frame

        def _give_up_hole(self, hole: int, timestamp) -> bool:
            """Drop up to the first frame start after the hole at `hole`, if the stream
            is far enough past it; True when something was dropped."""
            after = None
            for k in range(hole + 1, self.capacity):
                packet = self._packets[(self._origin + k) % self.capacity]
                if packet is not None:
                    after = packet
                    break
            if after is None or self.newest_timestamp is None:
                return False
            since = timestamp if timestamp is not None else after.timestamp
            waited_long = _ticks_after(self.newest_timestamp, since) >= self.hole_wait_ticks()
            if not waited_long and not self._keyframe_after(hole):
                return False
            start = self._frame_start_after(hole)
            if start is None:
                return False
            self.remove(start)
            self.given_up += 1
            self._ask_keyframe = True
            if self._keyframe_wait_since is None:
                self._keyframe_wait_since = since
            return True

        def _keyframe_after(self, hole: int) -> bool:
            """A keyframe has begun to arrive after the hole: nothing before it is worth
            waiting for any longer (the sender answered the loss with it)."""
            for k in range(hole + 1, self.capacity):
                packet = self._packets[(self._origin + k) % self.capacity]
                if packet is not None and _begins_with_sps(getattr(packet, "_data", b"")):
                    return True
            return False

        def _frame_start_after(self, hole: int) -> int | None:
            """The first packet after `hole` known to begin a frame: one after a marker
            or after a packet of another frame, or one that begins with a sequence
            parameter set (a keyframe). A link that drops at its tail loses the end of
            each burst, so each frame's marker and the boundary between frames are
            often lost: only the keyframe is then certain."""
            for k in range(hole + 1, self.capacity):
                packet = self._packets[(self._origin + k) % self.capacity]
                if packet is None:
                    continue
                before = self._packets[(self._origin + k - 1) % self.capacity]
                if before is not None:
                    if before.marker or before.timestamp != packet.timestamp:
                        return k
                elif _begins_with_sps(getattr(packet, "_data", b"")):
                    return k
            return None

        def _remove_frame(self, sequence_number: int):
            for _ in range(4):  # a few holes given up per packet at most
                packets, timestamp, hole = [], None, None
                for count in range(self.capacity):
                    packet = self._packets[(self._origin + count) % self.capacity]
                    if packet is None:
                        hole = count
                        break
                    if timestamp is None:
                        timestamp = packet.timestamp
                    elif packet.timestamp != timestamp:  # a frame that ended without a marker
                        self.remove(count)
                        return JitterFrame(data=b"".join(p._data for p in packets), timestamp=timestamp)
                    packets.append(packet)
                    if packet.marker:
                        self.remove(count + 1)
                        return JitterFrame(data=b"".join(p._data for p in packets), timestamp=timestamp)
                if hole is None or not self._give_up_hole(hole, timestamp):
                    return None
            return None

    def jitter_buffer(capacity, prefetch=0, is_video=False):
        cls = MarkerJitterBuffer if is_video else JitterBuffer
        return cls(capacity=capacity, prefetch=prefetch, is_video=is_video)

    receiver.JitterBuffer = jitter_buffer
    _applied["marker"] = True


def sender_encoder(sender):
    """The encoder an RTCRtpSender made for its negotiated codec (None before its first
    frame). aiortc keeps it in a private attribute."""
    encoder = getattr(sender, "_RTCRtpSender__encoder", None)
    return getattr(encoder, "inner", encoder)  # through the timing wrapper


#: A lost packet is resent at most once a round trip (this long while none is known) ...
RESEND_DEFAULT_RTT = 0.1  # s
#: ... and never once it is this old, or two round trips if longer: by then the
#: receiver has given up on it (the Python client asks for a keyframe instead), and
#: resending only fills the queue that lost it.
MAX_RESEND_AGE = 0.3  # s


def _abs_send_age(abs_send_time: int, now_ntp: int) -> float:
    """Seconds since an RTP packet's abs-send-time (6.18 fixed point, wrapping at 64 s)."""
    return (((now_ntp >> 14) - abs_send_time) & 0x00FFFFFF) / (1 << 18)


LOSS_WINDOW = 64  # packets


def _loss_up_to(history: dict, asked: dict, newest: int, size: int) -> tuple[float | None, float | None]:
    """The share of the packets up to `newest` that were NACKed, and the rate they went
    out at (bits/s), over the last `LOSS_WINDOW` of them the history still holds."""
    sent = lost = nbytes = 0
    first = last = None
    for k in range(min(LOSS_WINDOW, size)):
        seq = (newest - k) & 0xFFFF
        p = history.get(seq % size)
        if p is None or p.sequence_number != seq or p.extensions.abs_send_time is None:
            break
        sent += 1
        lost += seq in asked
        nbytes += len(p.payload) + 12
        last = p.extensions.abs_send_time if last is None else last
        first = p.extensions.abs_send_time
    if sent < 10 or first is None or last is None:
        return None, None
    span = ((last - first) & 0x00FFFFFF) / (1 << 18)
    return lost / sent, (nbytes * 8 / span if span > 0 else None)


def resend_with_care() -> None:
    """Answer NACKs as a careful sender does, and count them.

    aiortc's receiver asks again for every packet still missing each time it finds a
    new hole, and aiortc's sender resends all of them each time: behind a full queue (a
    link whose rate just fell) the same old packets go out again and again, keep that
    queue full and starve the keyframe that would end the freeze. Here a packet is
    resent at most once a round trip and not at all once `MAX_RESEND_AGE` (or two round
    trips) old; asked for then, and with no keyframe sent since it (the encoder's
    `keyframe_at`), a keyframe goes out instead, since the receiver would wait for the
    packet in vain.
    `sender.nacked` counts the packets asked for the first time (what was lost, not how
    often it was asked for), `sender.resent` and `sender.resends_refused` what was done.
    Only a sender with `careful_resends` set is answered so; any other as aiortc does.
    While `sender.resends_paused()` says so (a queue is draining), nothing is resent.

    `sender.on_nacks(age, loss, sent_bps)`, where set, hears of each NACK that asked for
    a packet for the first time: how old the newest of those was (s), and, over the
    `LOSS_WINDOW` packets sent up to it, the share lost and the rate they went out at:
    the loss of the moment they were sent, not of the moment the NACK came, which is a
    queue's length later."""
    if _applied.get("nacks"):
        return
    from aiortc import clock
    from aiortc.rtcrtpsender import RTCRtpSender
    from aiortc.rtp import RTCP_RTPFB_NACK, RTP_HISTORY_SIZE, RtcpRtpfbPacket

    original = RTCRtpSender._handle_rtcp_packet

    async def _handle_rtcp_packet(self, packet):
        if not (isinstance(packet, RtcpRtpfbPacket) and packet.fmt == RTCP_RTPFB_NACK):
            return await original(self, packet)
        if not getattr(self, "careful_resends", False):  # aiortc's own way (the baseline)
            self.nacked = getattr(self, "nacked", 0) + len(packet.lost)
            return await original(self, packet)
        asked = self.__dict__.setdefault("_resent_at", {})  # sequence number -> when resent
        given_up = self.__dict__.setdefault("_given_up", set())  # too old to resend
        history = getattr(self, "_RTCRtpSender__rtp_history", {})
        rtt = getattr(self, "_RTCRtpSender__rtt", None)
        rtt = RESEND_DEFAULT_RTT if rtt is None else rtt
        oldest = max(MAX_RESEND_AGE, 2.0 * rtt)  # older than this, a resend comes too late
        paused = getattr(self, "resends_paused", None)
        now, now_ntp = time.monotonic(), clock.current_ntp_time()
        first, newest_age, newest_seq, stale = False, None, None, False
        for seq in packet.lost:
            sent = history.get(seq % RTP_HISTORY_SIZE)
            age = None
            if sent is not None and sent.sequence_number == seq and sent.extensions.abs_send_time is not None:
                age = _abs_send_age(sent.extensions.abs_send_time, now_ntp)
            if seq not in asked:
                self.nacked = getattr(self, "nacked", 0) + 1
                first = True
                if age is not None and (newest_age is None or age < newest_age):
                    newest_age, newest_seq = age, seq
            too_soon = now - asked.get(seq, -float("inf")) < rtt
            gone = age is None or age > oldest  # too old, or no longer held
            if gone or too_soon or (paused is not None and paused()):
                self.resends_refused = getattr(self, "resends_refused", 0) + 1
                asked.setdefault(seq, now)
                if gone and seq not in given_up:
                    given_up.add(seq)
                    since_keyframe = now - getattr(sender_encoder(self), "keyframe_at", -float("inf"))
                    stale = stale or since_keyframe > (oldest if age is None else age)
                continue
            asked[seq] = now
            self.resent = getattr(self, "resent", 0) + 1
            await self._retransmit(seq)
        if len(asked) > 4 * RTP_HISTORY_SIZE:  # forget what is long gone
            for seq in sorted(asked, key=asked.get)[: len(asked) - 2 * RTP_HISTORY_SIZE]:
                del asked[seq]
                given_up.discard(seq)
        if stale:
            # What the receiver waits for will not come, and no keyframe has gone out
            # since it: a browser goes on asking, and only then wants one; send it now.
            self._send_keyframe()
        hook = getattr(self, "on_nacks", None)
        if first and hook is not None and newest_seq is not None:
            loss, sent_bps = _loss_up_to(history, asked, newest_seq, RTP_HISTORY_SIZE)
            hook(newest_age, loss, sent_bps)

    RTCRtpSender._handle_rtcp_packet = _handle_rtcp_packet
    _applied["nacks"] = True


TRANSPORT_CC_ID = 5  # aiortc uses 1 (mid) and 3 (abs-send-time), the playout delay 6


def negotiate_transport_feedback(enabled: bool = True) -> None:
    """Offer and accept transport-wide feedback on video (the header extension and the
    `transport-cc` RTCP feedback), or stop offering it, and handle the feedback
    (`_handle_transport_feedback`). See teleop_webrtc.transport_feedback."""
    from aiortc.codecs import CODECS, HEADER_EXTENSIONS
    from aiortc.rtcrtpparameters import RTCRtcpFeedback, RTCRtpHeaderExtensionParameters

    from teleop_webrtc import transport_feedback as tf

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
    _applied["transport-cc negotiated"] = True
    _handle_transport_feedback()


def send_transport_feedback() -> None:
    """A receiver's side (the Python client): send transport-wide feedback where packets
    carry the extension, offering it unless this process has already decided."""
    if _applied.get("transport-cc negotiated"):
        _handle_transport_feedback()
    else:
        negotiate_transport_feedback(True)


def _handle_transport_feedback() -> None:
    """Read transport-wide feedback where it comes (aiortc would parse it as a NACK),
    stamp the packets of a sender that `watch_delivery` set up, and send the feedback
    for packets that carry the extension (aiortc's receiver sends none)."""
    from aiortc import rtp
    from aiortc.rtcdtlstransport import RtpRouter
    from aiortc.rtcrtpreceiver import RTCRtpReceiver
    from aiortc.rtcrtpsender import RTCRtpSender

    from teleop_webrtc import transport_feedback as tf

    if _applied.get("transport-cc"):
        return

    @dataclass
    class TransportFeedbackPacket(rtp.RtcpRtpfbPacket):
        """An RTCP transport-wide feedback packet, its FCI kept as it came."""

        fci: bytes = b""

        def __bytes__(self) -> bytes:
            body = pack("!LL", self.ssrc, self.media_ssrc) + self.fci
            return rtp.pack_rtcp_packet(rtp.RTCP_RTPFB, self.fmt, body)

    parse_rtpfb = rtp.RtcpRtpfbPacket.parse.__func__

    def parse(cls, data: bytes, fmt: int):
        if fmt != tf.FMT:
            return parse_rtpfb(cls, data, fmt)
        if len(data) < 8:
            raise ValueError("RTCP transport feedback length is invalid")
        ssrc, media_ssrc = unpack("!LL", data[:8])
        return TransportFeedbackPacket(fmt=fmt, ssrc=ssrc, media_ssrc=media_ssrc, fci=bytes(data[8:]))

    rtp.RtcpRtpfbPacket.parse = classmethod(parse)

    route_rtcp = RtpRouter.route_rtcp

    def route(self, packet):
        if isinstance(packet, TransportFeedbackPacket):
            # To whichever sender stamps the extension: the feedback's media SSRC may be
            # the resends' (RTX) stream.
            return {s for s in self.senders.values() if getattr(s, "delivery_watch", None) is not None}
        return route_rtcp(self, packet)

    RtpRouter.route_rtcp = route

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

    RTCRtpSender._handle_rtcp_packet = _handle_rtcp_packet

    serialize = rtp.RtpPacket.serialize

    def serialize_stamped(self, *args, **kwargs) -> bytes:
        stamp = getattr(args[0] if args else kwargs.get("extensions_map"), "stamp", None)
        if stamp is not None:
            stamp(self)
        return serialize(self, *args, **kwargs)

    rtp.RtpPacket.serialize = serialize_stamped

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

    RTCRtpReceiver._handle_rtp_packet = _handle_rtp_packet
    _applied["transport-cc"] = True


def watch_delivery(sender, watch, on_reading) -> None:
    """Stamp `sender`'s packets with transport-wide sequence numbers (where the
    extension is negotiated), log them in `watch` (a DeliveryWatch), and hand each
    reading of the receiver's feedback to `on_reading`. Call before negotiation."""
    from aiortc import rtp

    class StampingMap(rtp.HeaderExtensionsMap):
        def stamp(self, packet) -> None:
            ids = getattr(self, "_HeaderExtensionsMap__ids", None)
            if ids is not None and ids.transport_sequence_number:
                size = len(packet.payload) + 12 + 4 * (1 + len(packet.csrc))
                packet.extensions.transport_sequence_number = watch.on_sent(size + 16, time.monotonic())

    sender._RTCRtpSender__rtp_header_extensions_map = StampingMap()
    sender.delivery_watch = watch
    sender.on_delivery = on_reading

"""Everything this stack changes about aiortc/aioice's defaults, in one place.

- DTLS capped at 1.2: with OpenSSL 3.5+/4.x the DTLS 1.3 ClientHello carries
  post-quantum key shares (about 3.3 KB), goes out as several datagrams, and
  Chromium drops them; the handshake never completes. A DTLS 1.2 hello is ~170 bytes.
- Loopback ICE (opt-in): aioice never offers 127.0.0.1; a server and client on one
  machine inside an isolated network namespace have nothing else.
- Encoder bitrate: aiortc has no API for it, only module constants clamping REMB.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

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
    if loopback:
        offer_loopback_candidates()


def release_video_frames_on_marker() -> None:
    """aiortc's receiver only knows a video frame is complete when the next frame's
    first packet arrives: one frame interval of added latency. The RTP marker bit ends
    a frame; release it then (the receiving side, used by the Python client)."""
    if _applied.get("marker"):
        return
    import aiortc.rtcrtpreceiver as receiver
    from aiortc.jitterbuffer import JitterBuffer, JitterFrame

    class MarkerJitterBuffer(JitterBuffer):
        def _remove_frame(self, sequence_number: int):
            packets, timestamp = [], None
            for count in range(self.capacity):
                packet = self._packets[(self._origin + count) % self.capacity]
                if packet is None:
                    return None
                if timestamp is None:
                    timestamp = packet.timestamp
                elif packet.timestamp != timestamp:  # a frame that ended without a marker
                    self.remove(count)
                    return JitterFrame(data=b"".join(p._data for p in packets), timestamp=timestamp)
                packets.append(packet)
                if packet.marker:
                    self.remove(count + 1)
                    return JitterFrame(data=b"".join(p._data for p in packets), timestamp=timestamp)
            return None

    def jitter_buffer(capacity, prefetch=0, is_video=False):
        cls = MarkerJitterBuffer if is_video else JitterBuffer
        return cls(capacity=capacity, prefetch=prefetch, is_video=is_video)

    receiver.JitterBuffer = jitter_buffer
    _applied["marker"] = True

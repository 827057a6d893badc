"""aiortc's and aioice's defaults this stack changes: DTLS capped at 1.2, loopback ICE
candidates, the encoders' bitrates and a zero playout delay. Applied through
`teleop_webrtc.patches.PATCHES`, never directly.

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
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import aioice.ice
from aiortc import rtp
from aiortc.codecs import HEADER_EXTENSIONS, h264, vpx
from aiortc.rtcdtlstransport import RTCCertificate
from aiortc.rtcrtpparameters import RTCRtpHeaderExtensionParameters

if TYPE_CHECKING:
    from teleop_webrtc.patches import BitrateLimits

DTLS1_2_VERSION = 0xFEFD
PLAYOUT_DELAY_URI = "http://www.webrtc.org/experiments/rtp-hdrext/playout-delay"
PLAYOUT_DELAY_ID = 6  # aiortc uses 1 (mid) and 3 (abs-send-time) for video
#: 12 bits minimum, 12 bits maximum, in 10 ms units: both zero, show frames at once.
ZERO_PLAYOUT_DELAY = b"\x00\x00\x00"


def cap_dtls_at_1_2() -> None:
    """Make every aiortc DTLS context offer at most DTLS 1.2."""
    original = RTCCertificate._create_ssl_context

    def _create_ssl_context(self, *args, **kwargs):
        ctx = original(self, *args, **kwargs)
        ctx.set_max_proto_version(DTLS1_2_VERSION)
        return ctx

    _create_ssl_context.__wrapped__ = original  # type: ignore[attr-defined]
    RTCCertificate._create_ssl_context = _create_ssl_context  # type: ignore[method-assign]


def offer_loopback_candidates() -> None:
    """Let aioice gather 127.0.0.1 as a host candidate (tests, same-machine benchmarks)."""
    original = aioice.ice.get_host_addresses

    def get_host_addresses(use_ipv4: bool, use_ipv6: bool) -> list[str]:
        addresses = original(use_ipv4, use_ipv6)
        if use_ipv4 and "127.0.0.1" not in addresses:
            addresses.append("127.0.0.1")
        return addresses

    aioice.ice.get_host_addresses = get_host_addresses


def set_video_bitrate(codec: str, limits: BitrateLimits) -> None:
    """Set aiortc's encoder bitrate for a codec ('h264' or 'vp8')."""
    module = {"h264": h264, "vp8": vpx}[codec]
    if not 0 < limits.minimum <= limits.start <= limits.maximum:
        raise ValueError(f"bitrates must satisfy 0 < min <= start <= max, got {limits}")
    module.MIN_BITRATE = limits.minimum  # type: ignore[attr-defined]
    module.DEFAULT_BITRATE = limits.start  # type: ignore[attr-defined]
    module.MAX_BITRATE = limits.maximum  # type: ignore[attr-defined]


def offer_zero_playout_delay(enabled: bool) -> None:
    """Offer the playout-delay extension on video, or stop offering it."""
    video = HEADER_EXTENSIONS["video"]
    video[:] = [e for e in video if e.uri != PLAYOUT_DELAY_URI]
    if enabled:
        video.append(RTCRtpHeaderExtensionParameters(id=PLAYOUT_DELAY_ID, uri=PLAYOUT_DELAY_URI))


def carry_zero_playout_delay() -> None:
    """Where the answer accepts the extension, carry min = max = 0 in every video packet."""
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

    rtp.HeaderExtensionsMap.configure = configure_with_playout_delay  # type: ignore[method-assign]
    rtp.HeaderExtensionsMap.set = set_with_playout_delay  # type: ignore[method-assign]

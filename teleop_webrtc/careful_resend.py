"""NACKs answered with care, a change to aiortc's sender. Applied through
`teleop_webrtc.patches.PATCHES`.

Answer NACKs as a careful sender does, and count them.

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
queue's length later.
"""

from __future__ import annotations

import time

from aiortc import clock
from aiortc.rtcrtpsender import RTCRtpSender
from aiortc.rtp import RTCP_RTPFB_NACK, RTP_HISTORY_SIZE, RtcpRtpfbPacket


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


async def _answer_nacks(original, self, packet) -> None:
    """A NACK answered with care; any other RTCP packet as aiortc answers it."""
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


def take_care(sender, on_nacks, paused) -> None:
    """Answer `sender`'s NACKs with care, telling `on_nacks(age, loss, sent_bps)` of the
    first-time ones, and resend nothing while `paused()` (a queue drains)."""
    sender.careful_resends = True
    sender.on_nacks = on_nacks
    sender.resends_paused = paused


def resend_with_care() -> None:
    """Every sender answers NACKs through `_answer_nacks` (see the module's docstring)."""
    original = RTCRtpSender._handle_rtcp_packet

    async def _handle_rtcp_packet(self, packet):
        return await _answer_nacks(original, self, packet)

    RTCRtpSender._handle_rtcp_packet = _handle_rtcp_packet  # type: ignore[method-assign]

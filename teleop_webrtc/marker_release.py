# mypy: disable-error-code="operator, attr-defined, misc"
# (aiortc's jitter buffer keeps its state in loosely typed private attributes.)
"""The receiving side's change to aiortc (the Python client): frames released at their
marker bit and holes given up in time. Applied through `teleop_webrtc.patches.PATCHES`.

aiortc's receiver only knows a video frame is complete when the next frame's
first packet arrives: one frame interval of added latency. The RTP marker bit ends
a frame; release it then (the receiving side, used by the Python client).

aiortc also waits for a lost packet until 512 more have come (seconds of video at a
low rate): one packet lost for good, its retransmission too, freezes the picture. Here
a hole is given up once the stream is 300 ms past it (longer where resent packets
have come later, up to a second), or at once when a keyframe has begun after it:
the frames up to the next frame's start are dropped, a keyframe is asked for (PLI),
and frames until it are dropped too, since they refer to what was lost (at most
1.5 s; a browser waits the same way).
"""

from __future__ import annotations

import collections

import aiortc.rtcrtpreceiver as receiver
from aiortc.jitterbuffer import JitterBuffer, JitterFrame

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


class MarkerJitterBuffer(JitterBuffer):
    """aiortc's jitter buffer releasing a frame at its marker bit and giving up a hole
    in time (see `release_video_frames_on_marker`)."""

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


def release_video_frames_on_marker() -> None:
    """Every receiver made from now on buffers video in a `MarkerJitterBuffer`."""
    receiver.JitterBuffer = jitter_buffer  # type: ignore[assignment, misc]

"""Video encoders for the stream: aiortc's, tuned for latency, and timed.

aiortc's H.264 encoder runs libx264 at its default preset (medium) and level 3.1
(made for 720p); for a 1920 x 960 stereo frame on two CPU cores that costs tens of
milliseconds a frame. The low-latency encoder keeps aiortc's packetisation and rate
control and changes what costs time: preset ultrafast, zero-latency tuning, level
4.0, two slice threads, and a VBV buffer of about one frame so no frame balloons.
Every encoder here reports each frame's encode start and end (the latency benchmark's
"encode" stage); the low-latency one also hands each access unit, as streamed, to the
run's record, and makes a keyframe when the record asks for one.
"""

from __future__ import annotations

import collections
import time
from collections.abc import Callable

import av
from aiortc.codecs import h264
from aiortc.codecs.h264 import H264Encoder

from teleop_webrtc.encoder_backends import BACKENDS, SOFTWARE, EncoderBackend, open_context

OnEncoded = Callable[[object, float, float, int], None]  # (frame, start, end, bytes)
OnAccessUnit = Callable[[int, object, bytes], None]  # (encoder id, frame, Annex B access unit)


#: A new bitrate reopens libx264 (PyAV cannot retune its VBV in place), and a new
#: encoder starts with a keyframe, several times a frame's size and time: the stream's
#: p99. So a new rate reopens it at most this often, unless it falls fast ...
REOPEN_EVERY = 1.0  # s
FAST_FALL = 0.7  # a target below this share of the current one reopens at once
FALL_STEP = 0.1  # ... and only for a change of more than this share down ...
RISE_STEP = 0.25  # ... or this share up (a rise is never urgent) ...
#: ... and only where it changes what is sent: a higher rate where the encoder sends
#: about what it has (the picture needs more), a lower one where it sends more than
#: this share of the new one (a picture that needs less is under it already).
USES_ITS_RATE = 0.8
OUTPUT_WINDOW = 1.0  # s of the encoder's own output that says what it sends
#: Keyframes asked for by the receiver (PLI, after a loss) come at most this often: a
#: lossy link asking for one per lost frame would otherwise get nothing but keyframes.
#: A keyframe of a new bitrate does not count: it may have gone into the very queue
#: that overflowed, and the receiver's request after it must not wait for it.
MIN_KEYFRAME_INTERVAL = 0.5  # s


def rate_reopens(current: float, target: float, sent_bps: float | None, since_open: float) -> bool:
    """Whether a new target is worth a new encoder (and its keyframe): the encoder runs
    at `current` bits a second, has sent `sent_bps` over the last `OUTPUT_WINDOW` (None:
    not open that long) and was opened `since_open` seconds ago."""
    if target < current * FAST_FALL:
        return True  # the link is much poorer: the encoder's bursts must fit it now
    rising = target > current
    if abs(target - current) <= (RISE_STEP if rising else FALL_STEP) * current or since_open < REOPEN_EVERY:
        return False
    if sent_bps is None:
        return True
    return sent_bps >= USES_ITS_RATE * current if rising else sent_bps > USES_ITS_RATE * target


class LowLatencyH264Encoder(H264Encoder):
    """aiortc's H.264 packetisation over libx264 ultrafast/zero-latency (or a hardware
    encoder, teleop_webrtc.encoder_backends), with intra refresh where asked, timed per frame.

    With a `rate` controller (teleop_webrtc.link_adaptation) its target bitrate is the
    controller's: the receiver's REMB, which aiortc writes to `target_bitrate`, goes to
    the controller as one input beside the loss reports."""

    def __init__(
        self,
        fps: float = 30.0,
        on_access_unit: OnAccessUnit | None = None,
        keyframe_wanted: Callable[[], bool] | None = None,
        backend: EncoderBackend = BACKENDS[SOFTWARE],
        intra_refresh: bool = False,
        clock: Callable[[], float] = time.monotonic,
    ):
        super().__init__()
        self.clock = clock
        self.fps = fps
        self.backend = backend
        self.intra_refresh = intra_refresh
        self.on_access_unit = on_access_unit
        self.keyframe_wanted = keyframe_wanted
        self.rate = None  # a RateController once the session attaches one
        self._bitrate = int(h264.DEFAULT_BITRATE)
        self._opened_at = -float("inf")
        self._asked_keyframe_at = -float("inf")
        self._keyframe_owed = False
        self.keyframes = 0
        self.reopened = 0
        self.skipped = 0  # frames not sent while the link drained
        self.keyframe_at = -float("inf")  # monotonic time of the last keyframe, whatever its cause
        self._restart_with_keyframe = False
        self._output: collections.deque = collections.deque()  # (monotonic s, bytes) of the latest window

    @property
    def target_bitrate(self) -> int:
        return self.rate.target if self.rate is not None else self._bitrate

    @target_bitrate.setter
    def target_bitrate(self, bitrate: int) -> None:
        if self.rate is not None:
            self.rate.on_estimate(bitrate)
        else:
            self._bitrate = max(h264.MIN_BITRATE, min(int(bitrate), h264.MAX_BITRATE))

    def _needs_reopen(self, frame: av.VideoFrame, now: float) -> bool:
        codec = self.codec
        if codec is None or frame.width != codec.width or frame.height != codec.height:
            return True
        if int(round(self.fps)) != codec.framerate:  # the ladder changed the frame rate
            return True
        current = codec.bit_rate
        if not current:
            return True
        return rate_reopens(current, self.target_bitrate, self.sent_bps(now), now - self._opened_at)

    def sent_bps(self, now: float) -> float | None:
        """What this encoder (since its last opening) put out over the last
        `OUTPUT_WINDOW`; None until it has been open that long."""
        while self._output and self._output[0][0] <= now - OUTPUT_WINDOW:
            self._output.popleft()
        if now - self._opened_at < OUTPUT_WINDOW:
            return None
        return sum(n for _, n in self._output) * 8 / OUTPUT_WINDOW

    def _encode_frame(self, frame: av.VideoFrame, force_keyframe: bool):
        now = self.clock()
        if self.rate is not None and self.rate.draining(now + 1.0 / max(self.fps, 1.0)):
            # The link's queue overflowed and is draining: send nothing into it, and
            # start again with a keyframe, since what was lost is what frames refer to.
            # (The frame due as the drain ends goes out: the queue has room for it.)
            self.skipped += 1
            self._restart_with_keyframe = True
            return
        if self.codec and (self._restart_with_keyframe or self._needs_reopen(frame, now)):
            # (After a drain the picture starts again at the rate the drain led to.)
            self.buffer_data = b""
            self.buffer_pts = None
            self.codec = None
            self.reopened += 1
            self._output.clear()
        if self.keyframe_wanted is not None and self.keyframe_wanted():
            force_keyframe = True
        if force_keyframe or self._keyframe_owed:
            # A receiver's request within the interval is owed, not dropped: it comes due.
            self._keyframe_owed = now - self._asked_keyframe_at < MIN_KEYFRAME_INTERVAL
            force_keyframe = not self._keyframe_owed
            if force_keyframe:
                self._asked_keyframe_at = now  # the interval is between keyframes asked for
        restart, self._restart_with_keyframe = self._restart_with_keyframe, False
        force_keyframe = force_keyframe or restart
        if force_keyframe or self.codec is None:
            self.keyframes += 1
            self.keyframe_at = now
        if self.codec is None:
            self._opened_at = now
            # A frame's worth of buffer after a drain: the keyframe that ends the freeze
            # is then no bigger than a frame, and crosses the link in a frame's time.
            self.codec = open_context(
                self.backend,
                frame.width,
                frame.height,
                self.target_bitrate,
                int(round(self.fps)),
                1 if restart else 2,
                self.intra_refresh,
            )
        given = frame
        if frame.format.name != self.backend.pix_fmt:  # (a hardware encoder's own layout)
            frame = frame.reformat(format=self.backend.pix_fmt)
            frame.pts, frame.time_base = given.pts, given.time_base
        frame.pict_type = av.video.frame.PictureType.I if force_keyframe else av.video.frame.PictureType.NONE
        data = b"".join(bytes(p) for p in self.codec.encode(frame))
        self._output.append((now, len(data)))
        if data and self.on_access_unit is not None:
            try:
                self.on_access_unit(id(self), given, data)
            except Exception:
                pass  # the record's trouble is never the stream's
        if data:
            yield from self._split_bitstream(data)


class TimedEncoder:
    """Wraps an encoder; calls `on_encoded(frame, start, end, bytes)` for every frame."""

    def __init__(self, inner, on_encoded: OnEncoded):
        self.inner = inner
        self.on_encoded = on_encoded

    def encode(self, frame, force_keyframe: bool = False):
        start = time.time()
        payloads, timestamp = self.inner.encode(frame, force_keyframe)
        end = time.time()
        try:
            self.on_encoded(frame, start, end, sum(len(p) for p in payloads))
        except Exception:
            pass
        return payloads, timestamp

    def pack(self, packet):
        return self.inner.pack(packet)

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def __setattr__(self, name, value):
        if name in ("inner", "on_encoded"):
            object.__setattr__(self, name, value)
        else:
            setattr(self.inner, name, value)


def encoder_factory(
    original: Callable[[object], object],
    low_latency: bool,
    fps: float,
    on_encoded: OnEncoded,
    on_access_unit: OnAccessUnit | None = None,
    keyframe_wanted: Callable[[], bool] | None = None,
    backend: EncoderBackend = BACKENDS[SOFTWARE],
    intra_refresh: bool = False,
) -> Callable[[object], object]:
    """The `get_encoder` aiortc's senders use (installed by `PATCHES.use_encoders`):
    these encoders, each video one timed, around aiortc's own factory `original`;
    H.264 on `backend` (chosen at start by `encoder_backends.choose`)."""

    def get_encoder(codec):
        inner: object
        if low_latency and codec.mimeType.lower() == "video/h264":
            inner = LowLatencyH264Encoder(fps, on_access_unit, keyframe_wanted, backend, intra_refresh)
        else:
            inner = original(codec)
        return TimedEncoder(inner, on_encoded) if codec.mimeType.lower().startswith("video/") else inner

    return get_encoder

"""The stereo video: the camera's newest side-by-side frame, stamped, into WebRTC.

One `FrameSource` per server converts each camera frame once (RGB -> I420, the frame
marker written into the luma) on the camera's thread; every peer's `StereoVideoTrack`
then hands the encoder the newest converted frame. Latest wins everywhere: a slow
encoder or link skips frames, it never builds a queue.
"""

from __future__ import annotations

import asyncio
import collections
import fractions
import math
import threading
import time
from dataclasses import dataclass

import cv2
import numpy as np
from aiortc import MediaStreamTrack, VideoStreamTrack
from av import VideoFrame

from teleop_hardware import description as desc
from teleop_hardware.camera import CameraMount, LensModel, StereoCamera, StereoFrame
from teleop_hardware.equirect import PROJECTIONS, equirect_lens
from teleop_webrtc import frame_marker
from teleop_webrtc.vr180 import Vr180Resampler

CLOCK_RATE = 90000
TIME_BASE = fractions.Fraction(1, CLOCK_RATE)
KEPT_LUMAS = 64  # sent lumas kept for the quality figures: a few seconds of every Nth frame


@dataclass(frozen=True)
class ConvertedFrame:
    """A camera frame converted once for every track: I420 with the marker in its luma."""

    number: int
    capture_time: float  # wall clock, s
    converted_time: float
    i420: np.ndarray  # (H * 3 / 2) x W, the marker already in its luma
    rgb: np.ndarray | None = None  # the same, RGB (only when the source keeps it)


@dataclass
class FrameTimes:
    """When one frame passed each stage, wall clock (s): for the latency figures."""

    capture: float  # the sim state was snapshotted (a real camera: exposure)
    rendered: float  # the stereo frame exists (after render and remap)
    converted: float  # I420 with the marker, ready for any track
    sent: float | None = None  # handed to the encoder (first track to take it)
    encode_start: float | None = None
    encode_end: float | None = None
    encoded_bytes: int = 0
    render_ms: float = 0.0
    remap_ms: float = 0.0


class FrameSource:
    """The camera's frames, converted once on its thread, newest first for every track."""

    def __init__(
        self,
        camera: StereoCamera,
        keep: int = 2000,
        rgb: bool = False,
        keep_luma_every: int = 0,
        projection: str = "fisheye",
    ):
        if projection not in PROJECTIONS:
            raise ValueError(f"projection must be one of {PROJECTIONS}, got {projection!r}")
        self.camera = camera
        self.projection = projection  # "vr180": each eye resampled for a headset's equirect media layer
        self._vr180: Vr180Resampler | None = None  # made for the first frame the camera did not make VR180
        self._eye_lens: dict | None = None  # how the stream describes a VR180 eye
        if projection != "fisheye":
            camera.offer_projection(projection)  # a backend that resamples anyway makes it in that pass
        self.rgb = rgb  # also keep the stamped RGB frame (the plain-aiortc baseline track wants RGB)
        self._pending: dict[int, int] = {}  # id(VideoFrame) -> frame number, until encoded
        self._lock = threading.Lock()
        self._latest: ConvertedFrame | None = None
        self._subscribers: list[StereoVideoTrack] = []
        self.times: collections.OrderedDict[int, FrameTimes] = collections.OrderedDict()
        self._keep = keep
        self.keep_luma_every = keep_luma_every  # every Nth frame's luma as sent, kept: the bench's quality
        self._lumas: collections.OrderedDict[int, np.ndarray] = collections.OrderedDict()
        self.layout: frame_marker.MarkerLayout | None = None
        self.lens: LensModel | None = None
        self.size: tuple[int, int] | None = None  # width, height of the SBS frame
        self.frames = 0
        camera.add_listener(self._on_frame)

    def describe(self) -> dict:
        """What a client needs to draw the video: lens, frame size, marker layout."""
        frame = self.camera.latest()
        if self.lens is None and frame is not None:
            self._prepare(frame)
        if self.lens is None or self.size is None or self.layout is None:
            return {}
        left, right = (lens.to_dict() for lens in self.lenses)
        if self._eye_lens is not None:
            left = right = self._eye_lens
        return {
            "projection": self.projection,
            "lens": left,
            "lens_right": right,
            "baseline": self.baseline,
            "width": self.size[0],
            "height": self.size[1],
            "marker": self.layout.to_dict(),
            "mount": self.mount.to_dict(),
        }

    def _prepare(self, frame: StereoFrame) -> None:
        h, w = frame.image.shape[:2]
        eye_width = frame.lens.width
        if self.projection == "vr180":  # square eyes as high as the frame
            self._eye_lens = equirect_lens(h)
            w, eye_width = 2 * h, h
        self.layout = frame_marker.MarkerLayout.for_frame(h, eye_width)
        self.size = (w, h)
        self.lenses, self.baseline = frame.lenses, frame.baseline
        self.mount = frame.mount or CameraMount.centred(desc.CAMERA_MOUNT, frame.baseline, desc.CAMERA_PITCH_DEG)
        self.lens = frame.lens  # last: describe() treats a lens as "ready"

    def _as_sent(self, frame: StereoFrame) -> np.ndarray:
        """The frame's picture in the stream's projection, resampled only where the camera did not make it so."""
        if self.projection == "fisheye" or frame.projection == self.projection:
            return frame.image
        if self._vr180 is None:
            self._vr180 = Vr180Resampler(frame.lenses, size=frame.image.shape[0])
        return self._vr180.resample(frame.image)

    def _on_frame(self, frame: StereoFrame) -> None:
        if self.layout is None:
            self._prepare(frame)
        rendered = time.time()
        timing = frame.timing
        image = self._as_sent(frame)
        i420 = cv2.cvtColor(image, cv2.COLOR_RGB2YUV_I420)
        h = image.shape[0]
        layout = self.layout
        assert layout is not None  # prepared above
        frame_marker.stamp(i420[:h], frame.frame_number, layout)
        rgb = None
        if self.rgb:
            rgb = image.copy()
            for c in range(3):
                frame_marker.stamp(rgb[..., c], frame.frame_number, layout)
        converted = ConvertedFrame(frame.frame_number, frame.capture_time, time.time(), i420, rgb)
        with self._lock:
            self._latest = converted
            self.frames += 1
            self.times[frame.frame_number] = FrameTimes(
                frame.capture_time,
                rendered,
                converted.converted_time,
                render_ms=float(timing.get("render_ms", 0.0)),
                remap_ms=float(timing.get("remap_ms", 0.0)),
            )
            while len(self.times) > self._keep:
                self.times.popitem(last=False)
            if self.keep_luma_every and frame.frame_number % self.keep_luma_every == 0:
                self._lumas[frame.frame_number] = i420[:h].copy()
                while len(self._lumas) > KEPT_LUMAS:
                    self._lumas.popitem(last=False)
            subscribers = list(self._subscribers)
        for track in subscribers:
            track.notify()

    def latest(self) -> ConvertedFrame | None:
        return self._latest

    def kept_luma(self, number: int) -> np.ndarray | None:
        """Frame `number`'s luma as it was sent, where it was kept (`keep_luma_every`)."""
        with self._lock:
            return self._lumas.get(number)

    def age(self) -> float:
        """Seconds since the newest frame was captured (inf before the first)."""
        latest = self._latest
        return float("inf") if latest is None else max(0.0, time.time() - latest.capture_time)

    def mark_sent(self, number: int, when: float, video_frame=None) -> None:
        with self._lock:
            t = self.times.get(number)
            if t is not None and t.sent is None:
                t.sent = when
            if video_frame is not None:
                self._pending[id(video_frame)] = number
                if len(self._pending) > 64:  # frames an encoder never saw (a closed peer)
                    self._pending.pop(next(iter(self._pending)))

    def on_encoded(self, video_frame, start: float, end: float, nbytes: int) -> None:
        """Called by the timed encoder (on an encoder thread)."""
        with self._lock:
            number = self._pending.pop(id(video_frame), None)
            t = self.times.get(number) if number is not None else None
            if t is not None and t.encode_end is None:
                t.encode_start, t.encode_end, t.encoded_bytes = start, end, nbytes

    def capture_time_of(self, video_frame) -> float | None:
        """When the camera captured the frame an encoder is encoding (None: unknown)."""
        with self._lock:
            number = self._pending.get(id(video_frame))
            t = self.times.get(number) if number is not None else None
            return None if t is None else t.capture

    def frame_times(self, number: int) -> FrameTimes | None:
        with self._lock:
            return self.times.get(number)

    def subscribe(self, track: StereoVideoTrack) -> None:
        with self._lock:
            self._subscribers.append(track)

    def unsubscribe(self, track: StereoVideoTrack) -> None:
        with self._lock:
            if track in self._subscribers:
                self._subscribers.remove(track)


class RtpFrameIndex:
    """Which sent frame a presented frame's RTP timestamp names.

    The page reads the frame number from the picture the video element shows when its
    frame callback runs; with zero playout delay that can already be the next frame,
    while the callback's timing belongs to the one it names by RTP timestamp. The
    RTP timestamp is the frame's pts plus a random origin the sender keeps to itself:
    the origin is the offset most reports agree on.
    """

    VOTES_NEEDED = 3

    def __init__(self, keep: int = 600):
        self.keep = keep
        self._number_at: collections.OrderedDict[int, int] = collections.OrderedDict()  # pts -> number
        self._first_pts: collections.OrderedDict[int, int] = collections.OrderedDict()  # number -> pts
        self._votes: collections.Counter = collections.Counter()
        self.corrected = 0  # reports whose picture was a later frame than their timing

    def sent(self, number: int, pts: int) -> None:
        self._number_at[pts] = number
        self._first_pts.setdefault(number, pts)
        for m in (self._number_at, self._first_pts):
            while len(m) > self.keep:
                m.popitem(last=False)

    def frame_of(self, number: int, rtp_timestamp: int | None) -> int:
        """The frame a report describes: `number` as read from the picture, or the one
        its RTP timestamp names once the origin is known."""
        if rtp_timestamp is None:
            return number
        pts = self._first_pts.get(number)
        if pts is not None:
            self._votes[(rtp_timestamp - pts) % 2**32] += 1
            if len(self._votes) > 256:  # keep the leaders only
                self._votes = collections.Counter(dict(self._votes.most_common(8)))
        if not self._votes:
            return number
        origin, votes = self._votes.most_common(1)[0]
        named = self._number_at.get((rtp_timestamp - origin) % 2**32)
        if votes < self.VOTES_NEEDED or named is None:
            return number
        if named != number:
            self.corrected += 1
        return named


class FramePacer:
    """Which camera frames go at the stream's rate: a token bucket, so that a frame over
    the rate is dropped at once and none is ever held back for its turn (a held frame is
    a frame late: at a rung's 20 fps from a 30 fps camera, two of each three go, on time).
    A frame a little early (the camera's jitter) still goes: it may borrow part of a token."""

    BORROW = 0.3  # of a frame: how early a frame may come and still go
    # Tokens kept: over one frame, or a rate between the camera's and its half loses the
    # remainder at each frame (20 of 30 would come out as 15); under two, no burst.
    BURST = 1.5
    # A frame within this much of an interval after the one before it is dropped: sent,
    # it would wait for the encoder to finish the other (the sender fell behind once).
    SPACING = 0.5

    def __init__(self, fps: float):
        self.fps = float(fps)
        self._tokens = self.BURST
        self._last: float | None = None
        self._sent = -math.inf

    def admit(self, now: float) -> bool:
        """Whether the frame that arrived at `now` (s, monotonic) goes."""
        if self._last is not None:
            self._tokens = min(self.BURST, self._tokens + max(0.0, now - self._last) * self.fps)
        self._last = now
        if self._tokens < 1.0 - self.BORROW or now - self._sent < self.SPACING / self.fps:
            return False
        self._tokens -= 1.0
        self._sent = now
        return True


class StereoVideoTrack(MediaStreamTrack):
    """A video track that always sends the newest stereo frame, at most `max_fps`."""

    kind = "video"

    def __init__(self, source: FrameSource, max_fps: float = 30.0):
        super().__init__()
        self.source = source
        self.max_fps = max_fps
        self.pacer = FramePacer(max_fps)
        self.scale = 1.0  # of the full frame's width and height (the link adaptation's ladder)
        self._loop = asyncio.get_running_loop()
        self._event = asyncio.Event()
        self._last_number = -1
        self._last_pts = -1
        self._t0: float | None = None
        self.sent = 0
        self.skipped = 0  # camera frames that were never sent (the encoder or pacing was behind)
        self.rtp_index = RtpFrameIndex()
        source.subscribe(self)
        if source.latest() is not None:
            self._event.set()

    def notify(self) -> None:
        """Called on the camera thread when a new frame is ready."""
        if self._loop is None:
            return
        try:
            self._loop.call_soon_threadsafe(self._event.set)
        except RuntimeError:  # the loop has closed: the server is shutting down
            pass

    async def recv(self) -> VideoFrame:
        while True:
            if self.readyState != "live":
                from aiortc.mediastreams import MediaStreamError

                raise MediaStreamError
            await self._event.wait()
            self._event.clear()
            frame = self.source.latest()
            if frame is None or frame.number == self._last_number:
                continue
            if self.pacer.admit(time.monotonic()):  # over the stream's rate: dropped, never held
                break
        if self._last_number >= 0:
            self.skipped += max(0, frame.number - self._last_number - 1)
        self._last_number = frame.number
        if self._t0 is None:
            self._t0 = frame.capture_time
        pts = max(self._last_pts + 1, int(round((frame.capture_time - self._t0) * CLOCK_RATE)))
        self._last_pts = pts
        out = VideoFrame.from_ndarray(scaled_i420(frame.i420, self.scale), format="yuv420p")
        out.pts = pts
        out.time_base = TIME_BASE
        self.rtp_index.sent(frame.number, pts)
        self.source.mark_sent(frame.number, time.time(), out)
        self.sent += 1
        return out

    def set_quality(self, fps: float, scale: float) -> None:
        """Send at most `fps` frames a second, each `scale` of the full size."""
        self.pacer.fps = max(1.0, min(fps, self.max_fps))
        self.scale = float(scale)

    def stop(self) -> None:
        self.source.unsubscribe(self)
        super().stop()


def scaled_i420(i420: np.ndarray, scale: float) -> np.ndarray:
    """An I420 picture (H * 3 / 2 rows of W) at `scale` of its size, kept even, planes
    resized one by one; the marker scales with it (readers scale their layout back)."""
    if scale >= 1.0:
        return i420
    h, w = i420.shape[0] * 2 // 3, i420.shape[1]
    nw, nh = max(16, int(w * scale) // 4 * 4), max(16, int(h * scale) // 4 * 4)
    y = cv2.resize(i420[:h], (nw, nh), interpolation=cv2.INTER_AREA)
    u = i420[h : h + h // 4].reshape(h // 2, w // 2)
    v = i420[h + h // 4 :].reshape(h // 2, w // 2)
    u2 = cv2.resize(u, (nw // 2, nh // 2), interpolation=cv2.INTER_AREA).reshape(-1, nw)
    v2 = cv2.resize(v, (nw // 2, nh // 2), interpolation=cv2.INTER_AREA).reshape(-1, nw)
    return np.vstack([y, u2, v2])


class PlainAiortcTrack(VideoStreamTrack):
    """The comparison baseline: aiortc as its examples use it. Paced by
    `VideoStreamTrack.next_timestamp()` (30 fps on its own clock), the newest frame
    as RGB, converted by the encoder; default encoder settings."""

    def __init__(self, source: FrameSource):
        super().__init__()
        self.source = source
        self.sent = 0
        self.skipped = 0
        self.rtp_index = RtpFrameIndex()
        self._last_number = -1

    async def recv(self) -> VideoFrame:
        pts, time_base = await self.next_timestamp()
        frame = self.source.latest()
        while frame is None:
            await asyncio.sleep(0.01)
            frame = self.source.latest()
        assert frame.rgb is not None, "the plain track needs a source that keeps RGB"
        out = VideoFrame.from_ndarray(frame.rgb, format="rgb24")
        out.pts, out.time_base = pts, time_base
        self.rtp_index.sent(frame.number, pts)
        if frame.number != self._last_number:  # the same frame may go out twice: time it once
            self.source.mark_sent(frame.number, time.time(), out)
            if self._last_number >= 0:
                self.skipped += max(0, frame.number - self._last_number - 1)
            self._last_number = frame.number
        self.sent += 1
        return out

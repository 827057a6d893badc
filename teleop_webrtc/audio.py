"""Two-way audio: the robot's microphone to the headset, the operator's voice to the robot.

Audio has its own track in the same peer connection (Opus, 20 ms frames), paced by its
own sample clock, so it never waits for video or control and they never wait for it.
The microphone is asked for each 20 ms chunk when it is due; a microphone that fails
sends silence and is reported. The operator's voice comes back on the same audio
transceiver, only while push-to-talk is held (the page sends no packets otherwise), and
goes to the robot's speaker only from the page that holds control.
"""

from __future__ import annotations

import asyncio
import collections
import fractions
import logging
import time

import av
import numpy as np
from aiortc.mediastreams import MediaStreamError, MediaStreamTrack

from teleop_hardware.audio import CHUNK, SAMPLE_RATE, Microphone, Speaker, level_db

log = logging.getLogger(__name__)

HEARD_WITHIN = 0.3  # s: the operator is "heard" while voice arrived this recently
HEARD_LEVEL_DB = -50.0  # ... and louder than this
ONSET_AMPLITUDE = 3000  # of 32767: a sound starts here (-21 dB) ...
ONSET_AFTER_QUIET = 0.1  # s ... after at least this long below it


class MicrophoneTap:
    """Reads the microphone once every 20 ms on the event loop and hands each chunk to
    every page's track (a short queue each: a page that stops reading loses its oldest
    chunks, never holds the others, and never hears the past)."""

    QUEUE = 3  # chunks (60 ms): more would be a standing delay once a reader fell behind

    def __init__(self, microphone: Microphone | None):
        self.microphone = microphone
        self.queues: set[asyncio.Queue] = set()
        self.chunks = 0
        self.level_db = -120.0
        self.fault: str | None = None if microphone is not None else "no microphone on this robot"
        self._task: asyncio.Task | None = None

    def start(self) -> None:
        if self.microphone is not None:
            self.microphone.start()
        self._task = asyncio.ensure_future(self._run())

    def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
        if self.microphone is not None:
            self.microphone.stop()

    def subscribe(self) -> asyncio.Queue:
        q: asyncio.Queue = asyncio.Queue(self.QUEUE)
        self.queues.add(q)
        return q

    def unsubscribe(self, q: asyncio.Queue) -> None:
        self.queues.discard(q)

    def direction(self):
        return None if self.microphone is None else self.microphone.direction()

    async def _run(self) -> None:
        start, made = time.monotonic(), 0
        while True:
            wait = start + made / SAMPLE_RATE - time.monotonic()
            if wait > 0:
                await asyncio.sleep(wait)
            elif wait < -0.2:  # far behind (a stalled loop): go on from now, no burst
                start, made = time.monotonic(), 0
            samples = self._chunk()
            made += CHUNK
            self.chunks += 1
            if self.chunks % 5 == 0:
                self.level_db = level_db(samples)
            for q in list(self.queues):
                if q.full():
                    q.get_nowait()
                q.put_nowait(samples)

    def _chunk(self) -> np.ndarray:
        if self.microphone is None:
            return np.zeros(CHUNK, np.int16)
        try:
            samples = self.microphone.chunk(CHUNK)
            self.fault = self.microphone.fault()
            return samples
        except Exception as e:  # reported on the HUD; the stream goes on with silence
            if self.fault is None:
                log.error("microphone failed: %s", e)
            self.fault = f"microphone: {type(e).__name__}: {e}"
            return np.zeros(CHUNK, np.int16)


class MicrophoneTrack(MediaStreamTrack):
    """The robot's microphone as one page's WebRTC audio track (Opus is aiortc's encoder)."""

    kind = "audio"

    def __init__(self, tap: MicrophoneTap):
        super().__init__()
        self.tap = tap
        self._queue = tap.subscribe()
        self._pts = 0
        self.sent = 0
        self.skipped = 0  # chunks left out to catch up

    async def recv(self) -> av.AudioFrame:
        if self.readyState != "live":
            raise MediaStreamError
        samples = await self._queue.get()
        while self._queue.qsize() > 1:  # behind: the newest sound, not a growing delay
            samples = self._queue.get_nowait()
            self.skipped += 1
        frame = av.AudioFrame.from_ndarray(samples.reshape(1, -1), format="s16", layout="mono")
        frame.sample_rate = SAMPLE_RATE
        frame.pts = self._pts
        frame.time_base = fractions.Fraction(1, SAMPLE_RATE)
        self._pts += samples.size
        self.sent += 1
        return frame

    def stop(self) -> None:
        self.tap.unsubscribe(self._queue)
        super().stop()


class VoiceReceiver:
    """The operator's voice from one page: decoded, resampled to mono 48 kHz, handed to the
    speaker while that page holds control; level and arrival kept for the HUD."""

    def __init__(self, speaker: Speaker | None, may_speak):
        self.speaker = speaker
        self.may_speak = may_speak  # () -> bool: this page holds control
        self.frames = 0
        self.samples = 0
        self.refused = 0  # frames from a page that does not hold control
        self.last_at = -float("inf")
        self.level_db = -120.0
        self._resampler = av.AudioResampler(format="s16", layout="mono", rate=SAMPLE_RATE)
        # When a sound began after a quiet moment (wall clock), for mouth-to-ear figures.
        self.onsets: collections.deque = collections.deque(maxlen=1000)
        self._quiet_since: float | None = time.time()
        self.fault: str | None = None if speaker is not None else "no speaker on this robot"

    async def run(self, track) -> None:
        try:
            while True:
                frame = await track.recv()
                self._take(frame)
        except MediaStreamError:
            pass
        except asyncio.CancelledError:
            pass

    def _take(self, frame) -> None:
        self.frames += 1
        for out in self._resampler.resample(frame):
            samples = out.to_ndarray().reshape(-1).astype(np.int16)
            self.samples += samples.size
            self.level_db = level_db(samples)
            self.last_at = time.monotonic()
            self._onset(samples)
            if not self.may_speak():
                self.refused += 1
                continue
            if self.speaker is not None:
                try:
                    self.speaker.play(samples)
                    self.fault = self.speaker.fault()
                except Exception as e:
                    self.fault = f"speaker: {type(e).__name__}: {e}"

    def _onset(self, samples: np.ndarray) -> None:
        now = time.time()
        loud = np.nonzero(np.abs(samples.astype(np.int32)) > ONSET_AMPLITUDE)[0]
        if loud.size == 0:
            if self._quiet_since is None:
                self._quiet_since = now
            return
        if self._quiet_since is not None and now - self._quiet_since >= ONSET_AFTER_QUIET:
            self.onsets.append(now - (samples.size - loud[0]) / SAMPLE_RATE)
        self._quiet_since = None

    @property
    def heard(self) -> bool:
        """Voice arrived just now, loud enough, and went to the speaker."""
        return time.monotonic() - self.last_at < HEARD_WITHIN and self.level_db > HEARD_LEVEL_DB and self.may_speak()

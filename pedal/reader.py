"""Reads the pedal over pyserial on its own thread; survives the device vanishing.

`serial_for_url` opens a pty path, a real port or `loop://` alike. The latest sample
is published with its receive time; when the port fails the reader closes it and
reopens it with backoff until the device returns.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass

import serial

from pedal.protocol import BAUD_RATE, FrameParser, PedalHello, PedalSample

log = logging.getLogger(__name__)


@dataclass
class ReaderStats:
    """What the pedal reader has seen: frames, bad frames, reconnects, the last error."""

    frames: int = 0
    bad_frames: int = 0
    skipped_bytes: int = 0
    connects: int = 0
    disconnects: int = 0
    last_error: str = ""


class PedalReader:
    """A pyserial thread that keeps the newest pedal sample and reconnects when the device returns."""

    def __init__(
        self, url: str, baudrate: int = BAUD_RATE, min_backoff: float = 0.05, max_backoff: float = 1.0, on_sample=None
    ):
        self.url = url
        self.baudrate = baudrate
        self.min_backoff, self.max_backoff = min_backoff, max_backoff
        self.parser = FrameParser()
        self.stats = ReaderStats()
        self.hello: PedalHello | None = None
        self._latest: tuple[PedalSample, float] | None = None
        self._on_sample = on_sample
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._port = None
        self.connected = threading.Event()

    def start(self) -> PedalReader:
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="pedal-reader", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self._close()

    def latest(self) -> tuple[PedalSample | None, float]:
        """The newest sample and its age in seconds (inf when there is none)."""
        item = self._latest
        if item is None:
            return None, float("inf")
        return item[0], time.monotonic() - item[1]

    def _close(self) -> None:
        if self._port is not None:
            try:
                self._port.close()
            except Exception:
                pass
            self._port = None
        self.connected.clear()

    def _run(self) -> None:
        backoff = self.min_backoff
        while not self._stop.is_set():
            if self._port is None:
                try:
                    self._port = serial.serial_for_url(self.url, baudrate=self.baudrate, timeout=0.02)
                    self.parser.reset()
                    self.stats.connects += 1
                    self.connected.set()
                    backoff = self.min_backoff
                    log.info("pedal connected on %s", self.url)
                except (serial.SerialException, OSError, ValueError) as e:
                    self.stats.last_error = str(e)
                    self._stop.wait(backoff)
                    backoff = min(self.max_backoff, backoff * 2)
                    continue
            try:
                data = self._port.read(self._port.in_waiting or 1)
            except (serial.SerialException, OSError, TypeError) as e:
                self.stats.disconnects += 1
                self.stats.last_error = str(e)
                log.warning("pedal on %s lost: %s; reconnecting", self.url, e)
                self._close()
                continue
            if not data:
                continue
            now = time.monotonic()
            for msg in self.parser.feed(data):
                if isinstance(msg, PedalSample):
                    self._latest = (msg, now)
                    if self._on_sample is not None:
                        self._on_sample(msg, now)
                elif isinstance(msg, PedalHello):
                    self.hello = msg
            self.stats.frames = self.parser.frames
            self.stats.bad_frames = self.parser.bad_frames
            self.stats.skipped_bytes = self.parser.skipped_bytes

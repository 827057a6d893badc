"""A pedal on a pseudo-terminal, speaking the real protocol, so the stack runs without
hardware. A stable symlink to the pty (like a udev name) lets a restarted emulator
look like the same device coming back."""

from __future__ import annotations

import math
import os
import threading
import time
import tty
from pathlib import Path

from pedal.protocol import (
    FLAG_ENABLED,
    FLAG_PRESENT,
    PROTOCOL_VERSION,
    PedalHello,
    PedalSample,
    encode_hello,
    encode_sample,
)

FULL_LOAD = 40000  # raw toe + heel of a standing operator


def stance(forward: float, turn: float, present: bool = True) -> tuple[int, int, int, bool]:
    """Raw (toe, heel, rotation, present) for a lean in [-1, 1] and a turn in [-1, 1]."""
    f = max(-1.0, min(1.0, forward))
    toe = int(FULL_LOAD * (0.5 + 0.4 * f))
    return toe, FULL_LOAD - toe, int(20000 * max(-1.0, min(1.0, turn))), present


def profile_walk(t: float):
    """Stand, lean forward, turn while walking, back up, step off."""
    if t < 1.0:
        return stance(0.0, 0.0)
    if t < 4.0:
        return stance(1.0, 0.0)
    if t < 6.0:
        return stance(0.6, 0.7)
    if t < 8.0:
        return stance(-1.0, 0.0)
    if t < 9.0:
        return stance(0.0, 0.0)
    return stance(0.0, 0.0, present=False)


PROFILES = {
    "neutral": lambda t: stance(0.0, 0.0),
    "forward": lambda t: stance(1.0, 0.0),
    "walk": profile_walk,
    "sweep": lambda t: stance(math.sin(0.5 * t), math.sin(0.3 * t)),
}


def default_link() -> Path:
    """Where the emulator's stable symlink goes by default: a folder only this user can
    write ($XDG_RUNTIME_DIR, else ~/.cache/teleop), so nobody else can plant a link there."""
    base = os.environ.get("XDG_RUNTIME_DIR")
    folder = Path(base) if base and Path(base).is_dir() else Path.home() / ".cache" / "teleop"
    folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    return folder / "teleop-pedal"


class PedalEmulator:
    """A foot pedal on a pseudo-terminal, for tests and for driving without the hardware."""

    def __init__(self, profile=PROFILES["neutral"], rate_hz: float = 100.0, link: str | Path | None = None):
        self.profile = profile
        self.rate_hz = rate_hz
        self.link = Path(link) if link else None
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.device = os.ttyname(self._slave)
        if self.link is not None:
            tmp = self.link.with_name(self.link.name + ".tmp")
            tmp.unlink(missing_ok=True)
            tmp.symlink_to(self.device)
            os.replace(tmp, self.link)
        self.path = str(self.link or self.device)
        self.seq = 0
        self.sent_at: dict[int, float] = {}  # seq -> time.monotonic() at write (benchmarks)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._t0 = time.monotonic()
        self.override = None  # (toe, heel, rotation, present) set by the keyboard driver

    def _hello(self) -> None:
        self._write(encode_hello(PedalHello(PROTOCOL_VERSION, int(self.rate_hz), "teleop-pedal-emulator")))

    def start(self) -> PedalEmulator:
        self._hello()
        self._thread = threading.Thread(target=self._run, name="pedal-emulator", daemon=True)
        self._thread.start()
        return self

    def _write(self, data: bytes) -> None:
        try:
            os.write(self._master, data)
        except OSError:
            pass  # nobody reading and the buffer full: a real pedal drops bytes too

    def send(self, toe: int, heel: int, rotation: int, present: bool = True, enabled: bool = True) -> int:
        flags = (FLAG_PRESENT if present else 0) | (FLAG_ENABLED if enabled else 0)
        seq = self.seq & 0xFFFF
        self.sent_at[seq] = time.monotonic()
        self._write(encode_sample(PedalSample(seq, toe, heel, rotation, flags)))
        self.seq += 1
        return seq

    def send_raw(self, data: bytes) -> None:
        self._write(data)

    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        n = 0
        while not self._stop.is_set():
            t = time.monotonic() - self._t0
            toe, heel, rot, present = self.override or self.profile(t)
            self.send(toe, heel, rot, present)
            n += 1
            if n % int(self.rate_hz) == 0:
                self._hello()  # once a second, so a reader that connects late learns the device
            delay = self._t0 + n * period - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)

    def close(self) -> None:
        """Unplug: stop sending and close the pty."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass
        if self.link is not None and self.link.is_symlink() and os.readlink(self.link) == self.device:
            self.link.unlink()

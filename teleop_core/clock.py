"""The time a piece of logic runs on, passed in rather than read inside it: the system's
clocks in the server, a clock that moves only when told in tests and replays, so that a
safety timing (a heartbeat lost, a stop held) is shown without sleeping."""

from __future__ import annotations

import time
from typing import Protocol


class Clock(Protocol):
    """A monotonic clock for intervals and a wall clock for stamps, both in seconds."""

    def monotonic(self) -> float: ...

    def time(self) -> float: ...


class SystemClock:
    """The machine's own clocks."""

    def monotonic(self) -> float:
        return time.monotonic()

    def time(self) -> float:
        return time.time()


SYSTEM_CLOCK = SystemClock()


class ManualClock:
    """A clock that moves only when `advance` is called; its wall clock keeps a fixed
    offset from its monotonic one."""

    def __init__(self, start: float = 1000.0, wall_offset: float = 1.7e9) -> None:
        self.now = start
        self.wall_offset = wall_offset

    def monotonic(self) -> float:
        return self.now

    def time(self) -> float:
        return self.now + self.wall_offset

    def advance(self, seconds: float) -> float:
        if not seconds >= 0:
            raise ValueError(f"a clock moves forward only, not by {seconds}")
        self.now += seconds
        return self.now

"""A fixed-rate loop on absolute deadlines: no drift over minutes, lateness reported."""

from __future__ import annotations

import logging
import os
import threading
import time
from dataclasses import dataclass

from teleop_core.ratelog import RateLimitedLog

log = logging.getLogger(__name__)


@dataclass
class LoopStats:
    """How a real-time loop kept its rate: ticks, late ticks, resyncs, worst lateness."""

    ticks: int = 0
    late_ticks: int = 0  # ticks started more than one period after their deadline
    resyncs: int = 0  # times the loop fell so far behind that it skipped ahead
    max_lateness: float = 0.0


class RealTimeLoop:
    """Calls `tick()` every `period` seconds of wall time on its own thread.

    Deadlines are start + n * period, so rounding of sleeps never accumulates. A loop
    more than `resync_after` behind skips ahead (and says so) rather than racing.
    """

    def __init__(
        self,
        tick,
        period: float,
        name: str,
        resync_after: float = 0.1,
        keep_periods: int = 0,
        on_exit=None,
        warn: bool = True,
        realtime_priority: int | None = None,
    ):
        self._tick = tick
        self.realtime_priority = realtime_priority
        self.scheduling = "normal"  # what the thread got: "fifo N" where the OS allows it
        self._warn = warn
        self._on_exit = on_exit
        self.period = period
        self.name = name
        self.resync_after = resync_after
        self.stats = LoopStats()
        self.last_tick: float | None = None  # time.monotonic() of the last tick, for watchdogs
        self._failures = RateLimitedLog(log)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._keep = keep_periods
        self.periods: list[float] = []  # measured tick-to-tick times, kept when asked (benchmarks)

    def start(self) -> None:
        if self._thread is not None:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=self.name, daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def _take_realtime_priority(self) -> None:
        """SCHED_FIFO for this thread where the OS allows it (root or CAP_SYS_NICE): a
        periodic loop that sleeps between ticks then wakes on time on a busy CPU."""
        if self.realtime_priority is None:
            return
        try:
            os.sched_setscheduler(threading.get_native_id(), os.SCHED_FIFO, os.sched_param(self.realtime_priority))
            self.scheduling = f"fifo {self.realtime_priority}"
        except (OSError, AttributeError) as e:
            log.info("%s: no real-time priority (%s); running at normal priority", self.name, e)

    def _give_back_realtime_priority(self) -> None:
        """A FIFO loop that cannot keep its rate would take a core (and the GIL) from
        everything else; it goes back to normal priority, once and for good."""
        if not self.scheduling.startswith("fifo"):
            return
        try:
            os.sched_setscheduler(threading.get_native_id(), os.SCHED_OTHER, os.sched_param(0))
            log.warning("%s could not keep real time at %s: back to normal priority", self.name, self.scheduling)
            self.scheduling = "normal (gave up fifo)"
        except OSError:
            pass

    def _run(self) -> None:
        self._take_realtime_priority()
        start = time.perf_counter()
        n = 0
        last = start
        while not self._stop.is_set():
            deadline = start + n * self.period
            now = time.perf_counter()
            if deadline > now:
                time.sleep(deadline - now)
                now = time.perf_counter()
            lateness = now - deadline
            if lateness > self.resync_after:
                self.stats.resyncs += 1
                self._give_back_realtime_priority()
                if self._warn:
                    log.warning("%s fell %.0f ms behind real time; skipping ahead", self.name, lateness * 1e3)
                start, n = now, 0
                lateness = 0.0
            if lateness > self.period:
                self.stats.late_ticks += 1
            self.stats.max_lateness = max(self.stats.max_lateness, lateness)
            if self._keep and len(self.periods) < self._keep:
                self.periods.append(now - last)
            last = now
            try:
                self._tick()
            except Exception:  # a tick that raises must not kill the robot's clock
                self._failures.exception(self.name, "%s tick failed", self.name)
            self.last_tick = time.monotonic()
            self.stats.ticks += 1
            n += 1
        if self._on_exit is not None:
            self._on_exit()

"""The control station: a Zenoh router the robots join, the mission's merged state, the
allocation across robots, and the fleet's document for the console.

Restarted mid-mission it rebuilds its state from the robots: each robot's liveliness
token tells it the robot is there, and it asks the robot's log for everything since
what it has applied (nothing, after a restart). A robot whose changes come with a gap
is asked the same way; what comes twice is applied once.
"""

from __future__ import annotations

import logging
import threading
from pathlib import Path
from typing import Any

from teleop_core.clock import SYSTEM_CLOCK, Clock
from teleop_core.ratelog import RateLimitedLog
from teleop_fleet import wire
from teleop_fleet.fleet_state import FleetState
from teleop_fleet.zenoh_config import TlsFiles, station_config, zenoh_config

log = logging.getLogger(__name__)
rate_log = RateLimitedLog(log)
ALLOCATE_EVERY = 1.0  # s
QUERY_TIMEOUT = 5.0  # s for a robot's log to answer


class Station:
    """The router and the fleet's state, on threads of their own."""

    def __init__(
        self,
        listen: str | list[str],
        credentials: Path | None = None,
        tls: TlsFiles | None = None,
        offsets: dict[str, tuple] | None = None,
        clock: Clock = SYSTEM_CLOCK,
    ):
        self.config = station_config(listen, credentials, tls)
        self.clock = clock
        self.fleet = FleetState(offsets)
        self.lock = threading.RLock()
        self._stop = threading.Event()
        self._wanted: set[str] = set()  # robots whose log to ask for what is missing
        self._wake = threading.Event()
        self._session: Any = None
        self._keep: list[Any] = []
        self._threads: list[threading.Thread] = []
        self.queries = 0

    def start(self) -> Station:
        import zenoh

        self._session = s = zenoh.open(zenoh_config(self.config))
        prefix = wire.PREFIX
        self._keep = [
            s.declare_subscriber(f"{prefix}/*/changes", self._on_change),
            s.declare_subscriber(f"{prefix}/*/state", self._on_state),
            s.liveliness().declare_subscriber(f"{prefix}/*/alive", self._on_alive, history=True),
        ]
        for target, name in ((self._fill, "station-fill"), (self._allocate_loop, "station-allocate")):
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)
        return self

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        for t in self._threads:
            t.join(timeout=5)
        if self._session is not None:
            self._session.close()
            self._session = None

    # -- what the robots say ----------------------------------------------------------
    def _robot(self, sample) -> str | None:
        name = wire.robot_of(str(sample.key_expr))
        try:
            return wire.check_name(name or "")
        except ValueError:
            rate_log.warning("key", "station: a key outside the fleet's: %s", sample.key_expr)
            return None

    def _on_change(self, sample) -> None:
        name = self._robot(sample)
        if name is None:
            return
        try:
            entry = wire.decode(sample.payload.to_bytes())
            with self.lock:
                gap = self.fleet.on_change(name, entry, self.clock.time())
        except (ValueError, KeyError, TypeError) as e:
            rate_log.warning("change", "station: a change from %s that is not one: %s", name, e)
            return
        if gap:
            self._want(name)

    def _on_state(self, sample) -> None:
        name = self._robot(sample)
        if name is None:
            return
        try:
            state = wire.decode(sample.payload.to_bytes())
            with self.lock:
                rec = self.fleet.robot(name)
                behind = int(state.get("seq", 0)) > rec.receiver.applied and not rec.receiver.gap
                self.fleet.on_state(name, state, self.clock.monotonic())
        except (ValueError, KeyError, TypeError) as e:
            rate_log.warning("state", "station: a state from %s that is not one: %s", name, e)
            return
        if behind:  # its log is ahead of what came: changes lost on the way
            self._want(name)

    def _on_alive(self, sample) -> None:
        name = self._robot(sample)
        if name is None:
            return
        import zenoh

        alive = sample.kind == zenoh.SampleKind.PUT
        with self.lock:
            self.fleet.on_alive(name, alive)
        log.info("station: %s %s", name, "joined" if alive else "is gone")
        if alive:
            self._want(name)

    # -- filling gaps -----------------------------------------------------------------
    def _want(self, name: str) -> None:
        with self.lock:
            self._wanted.add(name)
        self._wake.set()

    def _fill(self) -> None:
        """Ask each robot that is behind for its log since what was applied."""
        while not self._stop.is_set():
            self._wake.wait(1.0)
            self._wake.clear()
            with self.lock:
                wanted, self._wanted = self._wanted, set()
            for name in wanted:
                try:
                    self._ask(name)
                except Exception as e:  # the robot gone again: it is asked when it is back
                    rate_log.warning("fill", "station: %s's log did not answer: %s", name, e)

    def _ask(self, name: str) -> None:
        with self.lock:
            since = self.fleet.robot(name).receiver.applied
        self.queries += 1
        replies = self._session.get(f"{wire.key(name, 'log')}?since={since}", timeout=QUERY_TIMEOUT)
        for reply in replies:
            if reply.ok is None:
                continue
            chunk = wire.decode(reply.ok.payload.to_bytes())
            with self.lock:
                for entry in chunk.get("entries", []):
                    self.fleet.on_change(name, entry, self.clock.time())

    # -- allocation ---------------------------------------------------------------------
    def _allocate_loop(self) -> None:
        while not self._stop.wait(ALLOCATE_EVERY):
            try:
                self.allocate()
            except Exception:
                rate_log.exception("allocate", "station: allocation failed")

    def allocate(self) -> dict[str, dict]:
        """Allocate now and tell each robot its part."""
        with self.lock:
            commands = self.fleet.allocate(self.clock.monotonic())
        for name, command in commands.items():
            if self._session is not None:
                self._session.put(wire.key(name, "cmd"), wire.encode(command))
        return commands

    def document(self) -> dict:
        with self.lock:
            return self.fleet.document(self.clock.monotonic())

    def stats(self) -> dict:
        with self.lock:
            return self.fleet.stats()

    def pin(self, robot: str, job: str) -> None:
        """A job given by hand (the console): kept for the robot while it offers it."""
        with self.lock:
            self.fleet.pin(robot, job, self.clock.monotonic())
        self.allocate()

    def ask(self, robot: str, ask: dict) -> dict:
        """A console's act, done by the robot (its own rules): its answer, or why none came."""
        with self.lock:
            rec = self.fleet.robots.get(robot)
            lost = rec is None or rec.lost(self.clock.monotonic())
        if lost or self._session is None:
            raise ValueError(f"no robot {robot!r} in reach of the station")
        replies = self._session.get(wire.key(robot, "ask"), payload=wire.encode(ask), timeout=QUERY_TIMEOUT)
        for reply in replies:
            if reply.ok is not None:
                return wire.decode(reply.ok.payload.to_bytes())
        raise ValueError(f"{robot} did not answer")

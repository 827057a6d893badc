"""The robot's side of the fleet: its server joins the station as a Zenoh client and
says what it knows; it takes allocations and levels from the station.

What it says goes into its numbered change log first (`wire.ChangeLog`), then on the
wire: with the station or the 4G link gone the robot goes on at its level with its own
graph, its log grows, and when the link returns the station asks for what it missed
(the `log` queryable). Its S-graph is read every period and sent as changes (a node new
or changed, a node gone), not whole.
"""

from __future__ import annotations

import logging
import secrets
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from teleop_core.clock import SYSTEM_CLOCK, Clock
from teleop_core.ratelog import RateLimitedLog
from teleop_fleet import wire
from teleop_fleet.zenoh_config import robot_config, zenoh_config

log = logging.getLogger(__name__)
rate_log = RateLimitedLog(log)
#: Changes a reply of the log carries at most (a large backlog goes in several).
REPLY_CHUNK = 200
#: The jobs on offer go with every this many states (their costs drift as the robot
#: moves), and at once when a job comes or goes: most of a state's bytes are its jobs.
JOBS_EVERY = 5


class FleetHost(Protocol):
    """What the link reads of the robot's server, and where it hands the station's commands."""

    def fleet_state(self) -> dict:
        """Pose (odometry frame), level, commander, link, battery, capabilities, the jobs its
        graph offers it ({target, kind, x, y, reward, cost, needs}) and its pending request."""
        ...

    def fleet_nodes(self) -> dict[str, dict]:
        """Its S-graph's nodes now: id -> {kind, x, y, label, status}."""
        ...

    def fleet_command(self, command: dict) -> None:
        """An allocation from the station: {job, leave, fleet, shared}."""
        ...

    def fleet_ask(self, ask: dict) -> dict:
        """A console's act through the station (a request declined, a level set), done
        by the robot's own rules: {"ok": bool, "reason": str}."""
        ...


@dataclass(frozen=True)
class FleetSettings:
    """`teleop serve --station ENDPOINT --robot-name NAME` (the password from the environment)."""

    endpoint: str
    name: str
    password: str | None = None
    ca: Path | None = None
    period: float = 0.5  # s between reads of the graph and states sent


class FleetLink:
    """The client session, the change log, the state sender and the command taker."""

    def __init__(self, host: FleetHost, settings: FleetSettings, clock: Clock = SYSTEM_CLOCK):
        self.host, self.settings, self.clock = host, settings, clock
        self.name = wire.check_name(settings.name)
        self.log = wire.ChangeLog()
        self.epoch = secrets.token_hex(4)  # a restarted robot's log is a new one
        self._sent: dict[str, dict] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._session: Any = None
        self._keep: list[Any] = []  # declared entities, kept alive
        self.commands: list[dict] = []
        self.connected = False
        self.peers: list[dict] = []  # the fleet's other robots, as the station last said
        self.bytes_sent = 0  # payloads put (changes and states), for the bench's bytes a minute
        self._states = 0
        self._job_targets: list[str] | None = None

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="fleet-link", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        if self._session is not None:
            self._session.close()
            self._session = None

    # -- the session ----------------------------------------------------------------
    def _open(self) -> bool:
        import zenoh

        s = self.settings
        try:
            session = zenoh.open(zenoh_config(robot_config(s.endpoint, self.name, s.password, s.ca)))
        except Exception as e:  # the station not there yet (or refusing us): try again
            rate_log.warning("open", "fleet: cannot reach the station at %s: %s", s.endpoint, e)
            return False
        self._keep = [
            session.liveliness().declare_token(wire.key(self.name, "alive")),
            session.declare_queryable(wire.key(self.name, "log"), self._on_log_query),
            session.declare_subscriber(wire.key(self.name, "cmd"), self._on_command),
            session.declare_queryable(wire.key(self.name, "ask"), self._on_ask),
        ]
        self._changes = session.declare_publisher(wire.key(self.name, "changes"))
        self._state = session.declare_publisher(wire.key(self.name, "state"))
        self._session = session
        self.connected = True
        log.info("fleet: %s joined the station at %s", self.name, s.endpoint)
        return True

    def _run(self) -> None:
        """Every period: the log grows whether or not the station is there (it is sent
        when it is); a station not there yet is tried again every 2 s."""
        next_try = -float("inf")
        while not self._stop.is_set():
            if self._session is None and self.clock.monotonic() >= next_try and not self._open():
                next_try = self.clock.monotonic() + 2.0
            try:
                self.tick()
            except Exception:
                rate_log.exception("tick", "fleet: a tick failed")
            self._stop.wait(self.settings.period)

    # -- what it says ---------------------------------------------------------------
    def tick(self) -> None:
        """Read the graph and the state; log and send what changed."""
        for entry in self._changes_since_last():
            if self._session is not None:
                self._put(self._changes, entry)
        if self._session is not None:
            state = self.host.fleet_state() | {"epoch": self.epoch, "seq": self.log.last, "t": self.clock.time()}
            targets = [j["target"] for j in state.get("jobs", ())]
            if targets == self._job_targets and self._states % JOBS_EVERY:
                state.pop("jobs", None)  # the station keeps the last ones it was sent
            else:
                self._job_targets = targets
            self._states += 1
            self._put(self._state, state)

    def _put(self, publisher, message: dict) -> None:
        payload = wire.encode(message)
        publisher.put(payload)
        self.bytes_sent += len(payload)

    def _changes_since_last(self) -> list[dict]:
        nodes = self.host.fleet_nodes()
        out = []
        t = round(self.clock.time(), 4)  # when the robot knew it: the station's lag is measured from here
        for nid, node in nodes.items():
            if self._sent.get(nid) != node:
                out.append(self.log.append({"epoch": self.epoch, "t": t, "kind": "node", "node": {"id": nid, **node}}))
        for nid in [n for n in self._sent if n not in nodes]:
            out.append(self.log.append({"epoch": self.epoch, "t": t, "kind": "gone", "id": nid}))
        self._sent = {k: dict(v) for k, v in nodes.items()}
        return out

    def _on_log_query(self, query) -> None:
        """The station asks for the changes since a number: in order, in chunks."""
        try:
            since = int(dict(p.split("=", 1) for p in str(query.parameters).split(";") if "=" in p).get("since", 0))
            entries = self.log.since(since)
            for i in range(0, max(1, len(entries)), REPLY_CHUNK):
                query.reply(query.key_expr, wire.encode({"epoch": self.epoch, "entries": entries[i : i + REPLY_CHUNK]}))
        except Exception as e:
            rate_log.warning("query", "fleet: a log query failed: %s", e)

    def _on_command(self, sample) -> None:
        try:
            command = wire.decode(sample.payload.to_bytes())
        except ValueError as e:
            rate_log.warning("cmd", "fleet: a command that is not one: %s", e)
            return
        self.commands.append(command)
        if "fleet" in command:
            self.peers = [dict(r) for r in command["fleet"] if r.get("name") != self.name]
        self.host.fleet_command(command)

    def _on_ask(self, query) -> None:
        """The station asks the robot to act for a console; the robot's answer goes back."""
        try:
            ask = wire.decode(query.payload.to_bytes() if query.payload is not None else b"")
            answer = self.host.fleet_ask(ask)
        except ValueError as e:
            answer = {"ok": False, "reason": f"not an ask: {e}"}
        except Exception as e:  # the robot's refusal is an answer; a failure is one too
            rate_log.exception("ask", "fleet: an ask failed")
            answer = {"ok": False, "reason": f"{type(e).__name__}: {e}"}
        try:
            query.reply(query.key_expr, wire.encode(answer))
        except Exception as e:
            rate_log.warning("ask-reply", "fleet: the answer to an ask did not go: %s", e)

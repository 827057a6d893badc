"""The server's side of the handover: the authority (sgraph_link) wired to the
control loop, the pages and, when built in, the S-graph autonomy on its own thread.

The control loop obeys `handover.commander`; the operator's page answers requests,
takes over and releases through the `control` channel; heartbeat loss and return
become authority events; every request and change is pushed to every page.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

from sgraph_link.authority import NOBODY, OPERATOR
from sgraph_link.handover import Handover
from sgraph_link.jobs import JobBoard
from sgraph_link.store import GraphStore
from sgraph_link.timeline import Timeline
from teleop_core.realtime import RealTimeLoop
from teleop_server.config import AUTONOMY_MODES
from teleop_server.hosts import AutonomyHost

log = logging.getLogger(__name__)

SNAPSHOT_TTL = 0.25  # s


class AutonomyLink:
    """The authority and the built-in autonomy, wired to the runtime's control loop and pages."""

    def __init__(
        self,
        runtime: AutonomyHost,
        mode: str = "builtin",
        timeline_path: Path | None = None,
        long_loss_after: float = 10.0,
        start_level: int | None = None,
        explore_mode: str = "fast",
        rate_hz: float = 20.0,
        link_ok=None,
    ):
        if mode not in ("builtin", "external"):
            raise ValueError(f"autonomy must be one of {AUTONOMY_MODES}")
        self.runtime = runtime
        self.mode = mode
        self.handover = Handover(Timeline(timeline_path), long_loss_after=long_loss_after)
        self.autonomy = None
        self._thread = None
        # What an external S-graph system keeps here (mode "external"): its graph (in a
        # worker process, the screens' view of it here) and the jobs consoles choose for it.
        self.store = GraphStore()
        self.jobs = JobBoard(self.handover.timeline, self._on_job)
        if mode == "builtin":
            from sgraph_link.autonomy import Autonomy

            self.autonomy = Autonomy(runtime.robot, self.handover, mode=explore_mode, link_ok=link_ok)
            self._thread = RealTimeLoop(self._tick, 1.0 / rate_hz, "autonomy", resync_after=0.5, warn=False)
        self.start_level = start_level
        self._snapshot: tuple[float, dict] | None = None
        self.handover.listen(self._on_transition)
        runtime.control.set_commander(lambda: self.handover.commander)

    # -- lifecycle -------------------------------------------------------------------
    def start(self) -> None:
        if self.start_level is not None:
            self.handover.event("start_autonomy", "server", level=self.start_level)
        if self._thread is not None:
            self._thread.start()
        if self.autonomy is None:
            self.store.start()

    def stop(self) -> None:
        if self._thread is not None:
            self._thread.stop()
        self.store.close()
        self.handover.timeline.close()

    def _tick(self) -> None:
        if self.autonomy is not None:
            self.autonomy.tick()

    def tick_clock(self) -> None:
        """Without a built-in autonomy, the comms-loss clock still runs (wall time)."""
        if self.autonomy is None:
            self.handover.tick(time.monotonic())

    # -- from the control loop and the sessions ----------------------------------------
    def operator_lost(self, why: str) -> None:
        self.handover.event("operator_lost", why)

    def operator_back(self, why: str) -> None:
        self.handover.event("operator_back", why)

    def operator_joined(self, session) -> None:
        """An operator with control arrives: if the robot is simply holding, teleoperation first."""
        s = self.handover.state
        if s.link != "ok":
            self.operator_back(f"operator {session.name} connected")
            s = self.handover.state
        if s.commander == NOBODY and s.pending is None and not s.estopped and not s.returning:
            self.handover.event("take_over", f"operator {session.name}")

    def handle_operator_message(self, session, kind: str, body: dict) -> None:
        rt = self.runtime
        if not rt.arbiter.is_holder(session.id):
            session.send({"type": "error", "message": f"{kind}: take control first (you are watching)"})
            return
        h = self.handover
        if kind == "handover_answer":
            t = h.event(
                "accept" if body["answer"] == "accept" else "decline", f"operator {session.name}", id=body["request"]
            )
        elif kind == "release_to_autonomy":
            t = h.event("release", f"operator {session.name}", level=int(body["level"]))
        elif kind == "select_job":
            self.choose_job(str(body["job"]), 2, f"operator {session.name}")
            return
        else:
            raise ValueError(f"unknown authority message {kind}")
        if not t.accepted:
            session.send({"type": "error", "message": f"{kind}: {t.reason}"})

    def choose_job(self, target: str, level: int, by: str, behavior: str | None = None) -> None:
        """The built-in autonomy takes the job; an external system is sent it (and answers)."""
        if self.autonomy is not None:
            self.autonomy.select_job(target)
            return
        if not self.store.has(target):
            raise KeyError(f"no node {target!r} in the external S-graph")
        self.jobs.choose(target, level, by, time.time(), behavior)

    def _on_job(self, job: dict) -> None:
        self.runtime.broadcast({"type": "job", **job})

    def operator_commands(self) -> bool:
        return self.handover.commander == OPERATOR

    def take_over(self, session) -> None:
        t = self.handover.event("take_over", f"operator {session.name}")
        if not t.accepted:
            session.send({"type": "error", "message": f"take over: {t.reason}"})

    # -- to the pages ----------------------------------------------------------------
    def _on_transition(self, t, source) -> None:
        self._snapshot = None
        if t.event == "request_teleop":
            r = t.after.pending
            self.runtime.broadcast(
                {"type": "handover_request", "id": r.id, "reason": r.reason, "object": r.object, "node": r.node}
            )
        self.runtime.broadcast({"type": "authority", "event": t.event, "reason": t.reason} | self.snapshot())
        if t.before.commander == OPERATOR and t.after.commander != OPERATOR:
            self.runtime.robot.stop_base()  # the operator's last base command must not run on
        if t.after.commander == OPERATOR and t.before.commander != OPERATOR:
            self.runtime.stop_robot_behaviour("the operator took over")  # a door behaviour ends first

    def snapshot(self) -> dict:
        """The authority and the autonomy's intent for the HUD and the API; cached for
        SNAPSHOT_TTL so that many pages' telemetry never re-plans jobs for each."""
        cached = self._snapshot
        now = time.monotonic()
        if cached is not None and now - cached[0] < SNAPSHOT_TTL:
            return cached[1]
        snap = self._make_snapshot()
        self._snapshot = (now, snap)
        return snap

    def _make_snapshot(self) -> dict:
        s = self.handover.state
        out = {
            "commander": s.commander,
            "level": s.level,
            "estopped": s.estopped,
            "link": s.link,
            "returning": s.returning,
            "request": None
            if s.pending is None
            else {"id": s.pending.id, "reason": s.pending.reason, "object": s.pending.object},
        }
        if self.autonomy is not None:
            a = self.autonomy
            out["autonomy"] = a.status()
            if not s.estopped:  # what the operator can hand back to (level 2)
                out["jobs"] = a.offered_jobs()
        return out

"""The authority, live: one lock around the pure state machine, the mission timeline,
the comms-loss clock, and listeners (the server tells the pages; the autonomy reacts).

Operator, autonomy, an external S-graph system and the control loop all change
authority only through `event()`; every attempt, accepted or refused, is in the
timeline with its reason.
"""

from __future__ import annotations

import itertools
import logging
import threading
from collections.abc import Callable

from sgraph_link.authority import AUTONOMY, NOBODY, OPERATOR, Authority, AuthorityState, Transition
from sgraph_link.timeline import Timeline

log = logging.getLogger(__name__)


class Handover:
    """The authority state machine behind a lock, with the timeline, the loss clock and listeners."""

    def __init__(
        self, timeline: Timeline | None = None, long_loss_after: float = 10.0, initial: AuthorityState | None = None
    ):
        self.timeline = timeline or Timeline()
        self.long_loss_after = long_loss_after
        self._state = initial or AuthorityState()
        self._lock = threading.RLock()
        self._listeners: list[Callable[[Transition, str], None]] = []
        self._ids = itertools.count(1)
        self._lost_since: float | None = None
        self._clock = 0.0

    @property
    def state(self) -> AuthorityState:
        return self._state

    @property
    def commander(self) -> str:
        return self._state.commander

    def listen(self, fn: Callable[[Transition, str], None]) -> None:
        self._listeners.append(fn)

    def event(self, name: str, source: str, **args) -> Transition:
        with self._lock:
            t = Authority.handle(self._state, name, **args)
            self._state = t.after
            if name == "operator_lost" and t.accepted:
                self._lost_since = None  # started on the next tick, on the caller's clock
            if t.after.link == "ok":
                self._lost_since = None
            self.timeline.add(
                "authority",
                event=name,
                source=source,
                accepted=t.accepted,
                reason=t.reason,
                args={k: v for k, v in args.items()},
                commander=t.after.commander,
                level=t.after.level,
                robot_time=self._clock,
            )
        if t.accepted:
            log.info("authority: %s (%s) -> %s, level %d", name, t.reason, t.after.commander, t.after.level)
            for fn in list(self._listeners):
                try:
                    fn(t, source)
                except Exception:
                    log.exception("authority listener failed")
        return t

    def request_teleop(
        self, reason: str, object_id: str | None, node: str | None, source: str = "autonomy"
    ) -> Transition:
        return self.event(
            "request_teleop", source, id=f"r{next(self._ids)}", reason=reason, object=object_id, node=node
        )

    def tick(self, now: float) -> None:
        """Advance the comms-loss clock (`now` on any steady clock, seconds)."""
        self._clock = now
        s = self._state
        if s.link != "lost":
            self._lost_since = None
            return
        if self._lost_since is None:
            self._lost_since = now
        elif now - self._lost_since >= self.long_loss_after:
            self.event("long_loss", "watchdog")

    def snapshot(self) -> dict:
        s = self._state
        return s.to_dict() | {
            "operator": s.commander == OPERATOR,
            "autonomy": s.commander == AUTONOMY,
            "holding": s.commander == NOBODY,
        }

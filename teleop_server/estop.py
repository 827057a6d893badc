"""The e-stop latch: any page, the API or the console can stop the robot; each stop
holds until the endpoint that pressed it (or a supervisor) resets it, deliberately.

As with Spot's E-Stop, every endpoint owns its own stop: a second page cannot clear
the first page's stop, and the robot moves again only when no stop is left. Clearing
the last stop never resumes motion by itself: the control loop then waits for a fresh
grip and a base input seen at neutral.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

#: What a reset must carry: a deliberate confirmation, not a stray click.
RESET_CONFIRMATION = "reset"


@dataclass(frozen=True)
class Stop:
    """One endpoint's stop: who pressed it, when, why."""

    endpoint: str  # "page:<its id>", "api:<credential>"
    by: str  # a readable name for the HUD and the timeline
    reason: str
    time: float


class ResetRefused(PermissionError):
    """A reset that may not clear the stop: another endpoint's, or not confirmed."""


class EStopLatch:
    """The set of stops in force; the robot may move only while it is empty."""

    def __init__(self):
        self._lock = threading.Lock()
        self._stops: dict[str, Stop] = {}

    @property
    def engaged(self) -> bool:
        return bool(self._stops)

    def stops(self) -> list[Stop]:
        with self._lock:
            return list(self._stops.values())

    def press(self, endpoint: str, by: str, reason: str) -> bool:
        """Latch this endpoint's stop; True when it is new (a second press changes nothing)."""
        with self._lock:
            if endpoint in self._stops:
                return False
            self._stops[endpoint] = Stop(endpoint, by, reason, time.time())
            return True

    def reset(self, endpoint: str, confirm, supervisor: bool = False) -> list[Stop]:
        """Clear this endpoint's stop (a supervisor clears them all); returns what was
        cleared. Raises ResetRefused when it may not."""
        if confirm != RESET_CONFIRMATION:
            raise ResetRefused(f'a reset needs the confirmation "{RESET_CONFIRMATION}"')
        with self._lock:
            if not self._stops:
                raise ResetRefused("no stop is in force")
            if supervisor:
                cleared = list(self._stops.values())
                self._stops.clear()
                return cleared
            if endpoint not in self._stops:
                owners = ", ".join(s.by for s in self._stops.values())
                raise ResetRefused(f"only the one who pressed STOP ({owners}) or a supervisor can reset it")
            return [self._stops.pop(endpoint)]

    def snapshot(self) -> dict:
        stops = self.stops()
        return {"engaged": bool(stops), "stops": [{"by": s.by, "reason": s.reason, "time": s.time} for s in stops]}

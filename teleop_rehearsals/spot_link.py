"""The rehearsal's robot as a real one is reached: the sim in its own process behind
the Spot API, the server on the Spot backend (the unmodified SDK) in this one.

What the operator sees of the lab (ground truth) and what the Situational-Graph system
perceives come over the sim's lab view: on a real Spot the perception is the S-graph
system's own, so the backend passes the autonomy nothing of its own here.
"""

from __future__ import annotations

import contextlib
import secrets
from pathlib import Path

from sim.lab_view import RemoteLabView
from sim.spot_api.process import SpotApiProcess
from teleop_spot.config import SpotConfig
from teleop_spot.robot import SpotRobot


class RehearsedSpot(SpotRobot):
    """The Spot backend, unchanged but for perception, which the sim stands in for."""

    def __init__(self, config: SpotConfig, username: str, password: str, lab: RemoteLabView):
        super().__init__(config, username, password)
        self.lab = lab

    def perceive(self):
        return self.lab.perceive()


@contextlib.contextmanager
def spot_in_its_own_process(work: Path, place: dict | None = None, estop_timeout: float = 5.0):
    """Start `teleop sim spot-api` in `work` (a private folder), place the mission's
    objects, and yield (robot, lab): the Spot backend to hand the server, not yet
    connected, and the lab's ground truth."""
    creds = {"SPOT_USERNAME": "officer", "SPOT_PASSWORD": secrets.token_urlsafe(12)}
    api = SpotApiProcess(work, creds, lab_view=work / "lab.sock")
    lab = None
    try:
        lab = RemoteLabView(work / "lab.sock")
        for name, position in (place or {}).items():
            lab.place_object(name, position)
        config = SpotConfig(hostname="127.0.0.1", port=api.port, ca=api.ca, estop_timeout=estop_timeout)
        yield RehearsedSpot(config, creds["SPOT_USERNAME"], creds["SPOT_PASSWORD"], lab), lab
    finally:
        if lab is not None:
            lab.close()
        api.stop()

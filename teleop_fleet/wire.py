"""What goes between a robot and the station over Zenoh: the keys, and the robot's
numbered change log that makes a dropped link lose nothing and double nothing.

Keys (all under `teleop/fleet/<robot>/`): `changes` (each S-graph change, request and
authority change, numbered from 1 by the robot), `state` (its pose, level, commander,
link and battery, newest wins), `log` (a queryable: the changes since a number, for
whoever missed them), `alive` (a liveliness token: the station knows at once that the
robot's session is gone), `cmd` (from the station: allocations, what other robots
found) and `ask` (a queryable: a console's act through the station, a request declined
or a level set, answered by the robot's own rules). A robot's
credential may use its own keys only (the station's access control).
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field

PREFIX = "teleop/fleet"
NAME = re.compile(r"^[a-z][a-z0-9_-]{0,31}$")


def check_name(name: str) -> str:
    """A robot's name is part of its keys: lower-case letters, digits, - and _."""
    if not NAME.match(name):
        raise ValueError(f"a robot's name is 1-32 of a-z, 0-9, - and _, starting with a letter (not {name!r})")
    return name


def key(robot: str, what: str) -> str:
    return f"{PREFIX}/{robot}/{what}"


def robot_of(key_expr: str) -> str | None:
    """The robot a key belongs to, or None for one outside the fleet's keys."""
    parts = str(key_expr).split("/")
    return parts[2] if len(parts) >= 4 and "/".join(parts[:2]) == PREFIX else None


def encode(message: dict) -> bytes:
    return json.dumps(message, separators=(",", ":")).encode()


def decode(payload: bytes) -> dict:
    """A message, or a clear error for one that is not a JSON object."""
    message = json.loads(payload)
    if not isinstance(message, dict):
        raise ValueError("a fleet message is a JSON object")
    return message


class ChangeLog:
    """The robot's side: every change numbered and kept, so any of it can be sent again.
    Kept in memory for the mission (a change is a few hundred bytes; a mission some
    thousands of them)."""

    def __init__(self):
        self.entries: list[dict] = []

    def append(self, change: dict) -> dict:
        entry = {"seq": len(self.entries) + 1, **change}
        self.entries.append(entry)
        return entry

    def since(self, seq: int) -> list[dict]:
        """The changes after `seq`, in order."""
        return self.entries[max(0, int(seq)) :]

    @property
    def last(self) -> int:
        return len(self.entries)


@dataclass
class Receiver:
    """The station's side of one robot's log: changes applied once, in order. A change
    after a gap waits until the gap is filled (from the robot's log); one already
    applied is dropped. `epoch` tells a robot restarted (its log begun again) from one
    whose link came back."""

    epoch: str = ""
    applied: int = 0
    waiting: dict[int, dict] = field(default_factory=dict)
    duplicates: int = 0

    def offer(self, entry: dict) -> list[dict]:
        """The changes now in order to apply (this one, and any it unblocked)."""
        seq = int(entry["seq"])
        if seq <= self.applied or seq in self.waiting:
            self.duplicates += 1
            return []
        self.waiting[seq] = entry
        ready = []
        while self.applied + 1 in self.waiting:
            self.applied += 1
            ready.append(self.waiting.pop(self.applied))
        return ready

    @property
    def gap(self) -> bool:
        """Changes came after one that did not: ask the robot's log for what is missing."""
        return bool(self.waiting)

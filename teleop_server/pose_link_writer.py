"""The pose link's rule for a hand sample: the server's own (`ControlLoop.submit`), kept
where the sample is read, so that it reaches the control process's shared memory without
the server's interpreter.

A sample is handed on only from the session the gate names (the server's control loop
writes who holds control), never one older than the newest, never one later than the
fastest recent delivery by more than the server allows; its time mapped to this machine's
clock by the server's own rule over the same arrivals (the server is told each arrival,
so its mapping is this one). Whether the arm may move now is the control process's to
judge when it takes the sample (the gate's `operating`, read at that step): judged here
too, a sample read just before the gate opened would go the server's slower way.
"""

from __future__ import annotations

import math
import os

from ik.retarget import validate_sample
from teleop_control.shared import LINK_SEQ0, Blocks, write_sample
from teleop_server.control_loop import ARM_HAND, ClockMapper, arm_sample
from teleop_server.messages import PoseMessage


class LinkWriter:
    """Writes the pose link's samples into the control process's link block and wakes it."""

    def __init__(self, blocks: Blocks, wake: int | None, max_lateness: float):
        self.blocks = blocks
        self.wake = wake  # the control process's link wake pipe (write end, non-blocking)
        self.max_lateness = max_lateness
        self.mapper = ClockMapper()
        self.seq = LINK_SEQ0
        self._last_t: float | None = None

    def offer(self, session: str, msg: PoseMessage, arrival: float, arrival_mono: float) -> tuple[int, str | None]:
        """A pose from `session` that came at `arrival` (wall) / `arrival_mono`: its seq in
        the link block, or 0 and why not (None: a pose with no arm hand, nothing wrong)."""
        g = self.blocks.gate.read()
        if bytes(g["holder"]).decode() != session:
            return 0, "not in control"
        if self._last_t is not None and msg.t <= self._last_t:
            return 0, "stale (older than the newest)"
        _, lateness = self.mapper.map(msg.t / 1e3, arrival_mono)
        if lateness > self.max_lateness:
            return 0, "late"
        self._last_t = msg.t
        if ARM_HAND not in msg.hands:
            return 0, None  # taken, with nothing for the arm
        sample = arm_sample(msg, self.mapper.offset or 0.0)
        reason = validate_sample(sample)
        if reason is not None or not math.isfinite(sample.t):
            return 0, reason or "bad time"
        self.seq += 1
        write_sample(self.blocks.link, self.seq, sample, msg.t / 1e3, arrival)
        if self.wake is not None:
            try:
                os.write(self.wake, b"l")
            except (BlockingIOError, BrokenPipeError):  # a full pipe is a wake already
                pass
        return self.seq, None

"""One step of the control process: the gate, the newest sample, the arm's tick, the robot.

All of it on the time it is handed (`step(now, wall)`), so a test drives it on a clock
of its own. The arm moves only while the server's gate says the operator commands and
the server's heartbeat is fresh: a server gone silent, or a step that comes long after
the last (this process stopped or starved), holds the arm, and from there it moves only
on a fresh grip, as after any hold in the server. While the gate says quiet (the robot's
own behaviour has the arm) nothing is sent, and the process says so only once nothing
it sent before can still reach the robot.
"""

from __future__ import annotations

import json
import logging

import numpy as np

from ik.arm_teleop import ArmTeleop
from ik.retarget import ControllerSample
from teleop_control.shared import APPLIED_RING, Blocks
from teleop_hardware.arm_channel import ArmChannel

log = logging.getLogger(__name__)

SEND_EVERY = 0.01  # s: between samples the smoothed joints go at most at 100 Hz; a new sample's at once
MEASURED_EVERY = 0.1  # s between comparisons of the held arm with the robot's measured one


class ArmDriver:
    """The arm's loop body in the control process: reads the server's blocks, ticks the arm,
    sends to the robot, writes back what it did."""

    def __init__(
        self,
        arm: ArmTeleop,
        channel: ArmChannel,
        blocks: Blocks,
        server_timeout: float,
        gap: float,
        renewal_seen: int = 0,
    ):
        self.arm = arm
        self.channel = channel
        self.blocks = blocks
        self.server_timeout = server_timeout  # s without the server's heartbeat: hold
        self.gap = gap  # s between two steps past which this process was not running: hold
        self._hold = 0
        self._pause = 0
        self._sample = 0  # the newest seq seen from the server's block
        self._linked = 0  # and from the pose link's
        self._release_seen = -np.inf
        self._last: float | None = None
        self._sent_at = -np.inf
        self._measured_at = -np.inf
        self._alone = False  # the server's heartbeat is stale
        self._quiet = False
        self._quiet_n = 0  # the gate's quiet counter honoured
        self._renewal = renewal_seen  # the channel was opened with these already
        self._ring = np.zeros((APPLIED_RING, 2))  # (sample seq, sent at wall), the newest APPLIED_RING
        self._applied_n = 0
        self.ticks = 0
        self.holds = 0  # holds of this process's own (server silent, this process stalled)

    def step(self, now: float, wall: float) -> bool:
        """One pass at monotonic `now`; False once the server asks this process to stop."""
        g = self.blocks.gate.read()
        if g["stop"]:
            return False
        if int(g["hold"]) != self._hold:
            self._hold = int(g["hold"])
            self.arm.hold(float(g["hold_at"]))
        if int(g["pause"]) != self._pause:
            self._pause = int(g["pause"])
            self.arm.pause()
        if float(g["release_seen"]) > self._release_seen:
            self._release_seen = float(g["release_seen"])
            self.arm.release_seen(self._release_seen)
        alone = now - float(g["beat"]) > self.server_timeout
        stalled = self._last is not None and now - self._last > self.gap
        if (alone and not self._alone) or stalled:
            self.holds += 1
            log.warning("control process: %s: holding the arm", "the server is silent" if alone else "it stalled")
            self.arm.hold(now)
        self._alone = alone
        self._take_renewal(g)
        if bool(g["quiet"]) != self._quiet:
            self._quiet = bool(g["quiet"])
            self.arm.hold(now)  # after the robot's behaviour, the arm moves only on a fresh grip
        dt = None if self._last is None else now - self._last
        self._last = now
        fresh = self._take_sample(g, alone)
        if not self.arm.retarget.engaged and g["measured"] and now - self._measured_at >= MEASURED_EVERY:
            self._measured_at = now
            self.arm.follow_measured(np.asarray(g["arm_q"], float))
        cmd = self.arm.tick(now, dt)
        if self._quiet:
            fresh = None
        elif fresh is not None or now - self._sent_at >= SEND_EVERY:
            self.channel.send(cmd.q, cmd.gripper)
            self._sent_at = now
            if fresh is not None:
                self._note_applied(fresh, wall)
        if int(g["quiet_n"]) != self._quiet_n and not (self._quiet and self.channel.busy()):
            self._quiet_n = int(g["quiet_n"])
        self._publish(now, cmd)
        self.ticks += 1
        return True

    def _take_renewal(self, g) -> None:
        """The channel's renewed options, once each (a bad one is said and skipped)."""
        n = int(g["renewal_n"])
        if n == self._renewal:
            return
        self._renewal = n
        try:
            self.channel.renew(**json.loads(bytes(g["renewal"]).decode()))
        except Exception as e:
            log.error("control process: the channel's renewal was refused: %s: %s", type(e).__name__, e)

    def _take_sample(self, g, alone: bool) -> int | None:
        """The newest sample, if new, fed to the arm while the server lets it move; its seq.
        Two blocks bring samples (the server's, the pose link's): of those new since the
        last step, the newest (the arm itself refuses one older than a sample it took)."""
        s, link = self.blocks.sample.read(), self.blocks.link.read()
        seq, linked = int(s["seq"]), int(link["seq"])
        new = [r for r, fresh in ((s, seq != self._sample), (link, linked != self._linked)) if fresh]
        self._sample, self._linked = seq, linked
        if not new or alone or not g["operating"]:
            return None
        r = max(new, key=lambda r: float(r["t"]))
        sample = ControllerSample(
            t=float(r["t"]),
            position=tuple(float(v) for v in r["position"]),
            orientation=tuple(float(v) for v in r["orientation"]),
            grip=bool(r["grip"]),
            trigger=float(r["trigger"]),
        )
        return int(r["seq"]) if self.arm.feed(sample) is None else None

    def _note_applied(self, seq: int, wall: float) -> None:
        self._ring[self._applied_n % APPLIED_RING] = (seq, wall)
        self._applied_n += 1

    def _publish(self, now: float, cmd) -> None:
        intent = self.arm.intent
        self.blocks.arm.write(
            beat=now,
            ticks=self.ticks,
            q=cmd.q,
            gripper=cmd.gripper,
            gripper_target=self.arm.gripper_target,
            engaged=cmd.engaged,
            needs_release=self.arm.needs_release,
            gripper_follows=self.arm.gripper_follows,
            clamp=(cmd.clamp or "").encode()[:95],
            ik_q=intent.ik_q,
            target=np.eye(4) if intent.target is None else intent.target,
            has_target=intent.target is not None,
            jumps=sum(v for k, v in self.arm.rejected.items() if "jumped" in k),
            applied_n=self._applied_n,
            applied=self._ring,
            quiet_n=self._quiet_n,
        )

"""The server's side of the control process.

The server starts the process, hands it each hand sample the moment it arrives (a write
to shared memory and a semaphore's post, on the network thread: no wait for the server's
own loop) and the control loop's gate every tick, and reads back what the arm did. It
watches it: a process that exits or stops ticking is a fault, so the server holds the
robot (the base stops, the arm is told to stay where it is measured), and a new process
is started, from which the arm moves only on a fresh grip. A robot whose own behaviour
takes the arm asks it to go quiet first (`quiet`), and one whose commands of its own make
the channel's credentials stale hands newer ones (`renew`).
"""

from __future__ import annotations

import collections
import dataclasses
import json
import logging
import math
import os
import pickle
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from ik.arm_teleop import ArmCommand, ArmIntent
from ik.config import load as load_arm_config
from ik.retarget import ClutchRetargeter, ControllerSample, validate_sample
from teleop_control.child import ChildArgs
from teleop_control.shared import APPLIED_RING, HOLDER_CHARS, LINK_SEQ0, RENEWAL_CHARS, Blocks, write_sample
from teleop_core.clock import SYSTEM_CLOCK, Clock
from teleop_hardware.arm import ArmModel
from teleop_hardware.arm_channel import ArmChannelSpec

log = logging.getLogger(__name__)

SILENT_AFTER = 0.2  # s without the process's heartbeat (once it ticked): a fault
RESTART_AFTER = 1.0  # s after it went before a new one is started
START_TIMEOUT = 60.0  # s for the first process's first tick (it imports the IK)
QUIET_POLL = 0.002  # s between looks for the process's word that it went quiet


@dataclasses.dataclass(frozen=True)
class Applied:
    """One sample the process took: made (client wall), arrived, in shared memory and sent
    to the robot (server wall)."""

    created: float
    arrived: float
    applied: float
    offered: float


class ProcessArm:
    """The arm as the control loop sees it (`feed`, `tick`, `hold`, `pause`...), run in a
    process of its own that commands the robot's arm itself. Started with the control loop
    (`start`), once the robot is connected and its arm measured."""

    drives_robot = True  # the control loop sends the robot no arm command of its own

    def __init__(
        self,
        model: ArmModel,
        channel: Callable[[], ArmChannelSpec | None],
        rate_hz: float,
        sample_timeout: float,
        server_timeout: float,
        realtime_priority: int | None,
        clock: Clock = SYSTEM_CLOCK,
    ):
        self.config = dataclasses.replace(load_arm_config(arm=model), control_rate_hz=rate_hz)
        self.retarget = ClutchRetargeter(self.config.retarget, self.config.workspace)  # its definition, for the page
        self.clock = clock
        self.blocks = Blocks(model.dof)
        self._channel = channel  # asked anew at each start: a restarted process gets today's credentials
        self._args = ChildArgs(
            names=self.blocks.names,
            arm=model,
            channel=ArmChannelSpec(""),
            q0=(),
            gripper0=0.0,
            rate_hz=rate_hz,
            sample_timeout=sample_timeout,
            server_timeout=server_timeout,
            realtime_priority=realtime_priority,
        )
        self._wake: int | None = None  # the write end of the process's wake pipe
        # The pose link's wake pipe: one for the server's life, its read end handed to each
        # process, its write end to each pose link (both kept here, so either restarts).
        self.link_wake_read, self.link_wake = os.pipe()
        os.set_blocking(self.link_wake, False)
        self._wake_lock = threading.Lock()  # a poke never writes to an end closed (and its number reused)
        self._seq = 0
        self._hold = 0
        self._pause = 0
        self._counters = threading.Lock()  # a quiet or a renewal written in its counter's order
        self._quiet_n = 0
        self._renewal_n = 0
        self._pending: collections.OrderedDict[int, list[float]] = (
            collections.OrderedDict()
        )  # created, arrived, offered
        self._applied_read = 0
        self._linked_lock = threading.Lock()  # the pose link's word and the loop's read of the ring
        self._unmatched: collections.OrderedDict[int, float] = collections.OrderedDict()  # link seq -> sent
        self._late: list[Applied] = []
        self._newest: ControllerSample | None = None
        self._arm = self.blocks.arm.read()
        self.rejected: dict[str, int] = {}
        q0 = np.zeros(model.dof)
        self.intent = ArmIntent(False, None, q0, q0.copy(), None)
        self.process: Any = None
        self._gone_at: float | None = None

    # -- the process -------------------------------------------------------------------
    def start(self, q0, gripper0: float) -> None:
        """The first process, from the arm as measured now; back once it ticks."""
        q0 = np.asarray(q0, float)
        self.intent = ArmIntent(False, None, q0.copy(), q0.copy(), None)
        self._args = dataclasses.replace(self._args, gripper0=float(gripper0))
        self.blocks.gate.write(arm_q=q0, measured=1, gripper=gripper0, beat=self.clock.monotonic())
        self._start(q0)
        self._wait_first_tick()

    def _start(self, q0) -> None:
        self._applied_read = 0
        self._arm = self.blocks.arm.read()
        self.blocks.arm.write(beat=0.0, applied_n=0, ticks=0)  # a new process starts unheard
        renewal_n = self._renewal_n  # read before the spec: a renewal after it is newer still
        spec = self._channel()
        if spec is None:
            raise RuntimeError("the robot offers no channel to its arm now")
        args = dataclasses.replace(self._args, channel=spec, q0=tuple(float(v) for v in q0), renewal_n=renewal_n)
        read, write = os.pipe()
        os.set_blocking(write, False)
        with self._wake_lock:
            old, self._wake = self._wake, write
        if old is not None:
            os.close(old)
        link = self.link_wake_read
        self.process = subprocess.Popen(
            [sys.executable, "-m", "teleop_control.child", str(read), str(link)],
            stdin=subprocess.PIPE,
            pass_fds=(read, link),
        )
        os.close(read)
        assert self.process.stdin is not None
        self.process.stdin.write(pickle.dumps(args))
        self.process.stdin.close()
        self._gone_at = None
        log.info("control process %d started", self.process.pid)

    def _poke(self) -> None:
        """A byte on the wake pipe: the process steps now (a full pipe is already a wake)."""
        with self._wake_lock:
            try:
                if self._wake is not None:
                    os.write(self._wake, b"s")
            except (BlockingIOError, BrokenPipeError):
                pass

    def _wait_first_tick(self) -> None:
        deadline = time.monotonic() + START_TIMEOUT
        while self.blocks.arm.read()["ticks"] == 0:
            p = self.process
            if p is None or p.poll() is not None:
                raise RuntimeError(f"the control process exited at start (code {p.returncode if p else None})")
            if time.monotonic() > deadline:
                raise RuntimeError("the control process did not start ticking")
            time.sleep(0.05)  # the child imports the IK: its own pace

    @property
    def pid(self) -> int | None:
        return None if self.process is None else self.process.pid

    def fault(self) -> str | None:
        """Why the process cannot drive the arm now (None: it does)."""
        now = self.clock.monotonic()
        p = self.process
        if p is not None and p.poll() is not None:
            return f"the control process exited (code {p.returncode}); another starts"
        beat = float(self.blocks.arm.read()["beat"])
        if beat == 0.0:
            return "the control process is starting"
        if now - beat > SILENT_AFTER:
            return f"the control process has not ticked for {(now - beat) * 1e3:.0f} ms"
        return None

    def supervise(self) -> None:
        """The watchdog's round: a process gone for RESTART_AFTER is replaced; the new one
        starts held (its arm moves only on a fresh grip)."""
        p = self.process
        if p is None or p.poll() is None:
            return
        now = self.clock.monotonic()
        if self._gone_at is None:
            self._gone_at = now
            log.error("the control process exited (code %s): holding the robot", p.returncode)
        elif now - self._gone_at >= RESTART_AFTER:
            try:
                self._start(np.asarray(self.blocks.gate.read()["arm_q"], float))
            except Exception as e:  # the robot's channel not to be had now: the next round tries again
                self._gone_at = now
                log.error("the control process could not be started again: %s: %s", type(e).__name__, e)

    @property
    def down(self) -> bool:
        return self.fault() is not None

    def close(self) -> None:
        self.blocks.gate.write(stop=1)
        self._poke()
        if self.process is not None:
            try:
                self.process.wait(timeout=3)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(timeout=3)
        with self._wake_lock:
            old, self._wake = self._wake, None
        if old is not None:
            os.close(old)
        os.close(self.link_wake)
        os.close(self.link_wake_read)
        self.blocks.close()

    # -- what the control loop calls -----------------------------------------------------
    def offer(self, sample: ControllerSample, created: float, arrived: float) -> str | None:
        """A sample as it arrives (the network thread): to the process at once; why not, or None."""
        reason = validate_sample(sample)
        if reason is None and self._newest is not None and sample.t <= self._newest.t:
            reason = "stale (older than the newest sample)"
        if reason is not None:
            self.rejected[reason] = self.rejected.get(reason, 0) + 1
            return reason
        self._seq += 1
        times = self._pending[self._seq] = [created, arrived, math.nan]
        while len(self._pending) > 4 * APPLIED_RING:
            self._pending.popitem(last=False)
        write_sample(self.blocks.sample, self._seq, sample, created, arrived)
        times[2] = self.clock.time()  # in shared memory now, complete
        self._poke()
        self._newest = sample
        return None

    def feed(self, sample: ControllerSample) -> str | None:
        return self.offer(sample, math.nan, math.nan)

    def beat(self, now: float, operating: bool, measured_q, holder: str | None = None) -> None:
        """The control loop's tick: it runs, whether the operator's input may move the arm,
        whose samples the pose link may hand on, and where the robot's arm is (a new process
        starts from there, never from an old pose)."""
        who = (holder or "").encode()[:HOLDER_CHARS]
        q = np.asarray(measured_q, float)
        if q.shape == (self.config.arm.dof,) and np.all(np.isfinite(q)):
            self.blocks.gate.write(beat=now, operating=operating, holder=who, arm_q=q, measured=1)
        else:
            self.blocks.gate.write(beat=now, operating=operating, holder=who)

    def linked(self, seq: int, created: float, arrived: float, offered: float) -> None:
        """A sample the pose link wrote (its seq, the page's time, when it came and was in
        shared memory): for the figures of the samples taken, as the server's own are."""
        with self._linked_lock:
            wall = self._unmatched.pop(seq, None)
            if wall is not None:
                self._late.append(Applied(created, arrived, wall, offered))
                return
            self._pending[seq] = [created, arrived, offered]
            while len(self._pending) > 4 * APPLIED_RING:
                self._pending.popitem(last=False)

    def tick(self, now: float | None = None) -> ArmCommand:
        """What the process last commanded (it ticks by itself)."""
        a = self._arm = self.blocks.arm.read()
        clamp = bytes(a["clamp"]).decode() or None
        engaged = bool(a["engaged"])
        q = np.array(a["q"], float)
        target = np.array(a["target"], float) if a["has_target"] else None
        self.intent = ArmIntent(engaged, target, np.array(a["ik_q"], float), q, clamp)
        jumps = int(a["jumps"])
        if jumps:
            self.rejected["controller jumped faster than a hand moves (tracking glitch)"] = jumps
        return ArmCommand(q, float(a["gripper"]), engaged, clamp)

    def take_applied(self) -> list[Applied]:
        """The samples the process sent to the robot since the last call."""
        a = self._arm
        n = int(a["applied_n"])
        with self._linked_lock:
            out, self._late = self._late, []
            for k in range(max(self._applied_read, n - APPLIED_RING), n):
                seq, wall = int(a["applied"][k % APPLIED_RING][0]), float(a["applied"][k % APPLIED_RING][1])
                times = self._pending.pop(seq, None)
                if times is not None and math.isfinite(times[0]):
                    # Its time in shared memory may not be noted yet (taken between the write and the note).
                    out.append(Applied(times[0], times[1], wall, times[2]))
                elif times is None and seq >= LINK_SEQ0:  # the pose link's word of it is still on its way
                    self._unmatched[seq] = wall
                    while len(self._unmatched) > APPLIED_RING:
                        self._unmatched.popitem(last=False)
        self._applied_read = n
        return out

    def hold(self, now: float | None = None) -> None:
        self._hold += 1
        self._newest = None
        self.blocks.gate.write(hold=self._hold, hold_at=math.inf if now is None else now)

    def pause(self) -> None:
        self._pause += 1
        self._newest = None
        self.blocks.gate.write(pause=self._pause)

    def release_seen(self, t: float) -> None:
        self.blocks.gate.write(release_seen=t)

    # -- what the robot asks (`teleop_hardware.arm_channel.ArmElsewhere`) ----------------
    def quiet(self, on: bool, timeout: float) -> bool:
        """Send nothing (`on`) or again. True once the process says nothing of its own can
        still reach the robot, or when there is no process to send (a new one starts
        quiet); False when that is not confirmed in `timeout` (a process stopped, say)."""
        with self._counters:
            self._quiet_n += 1
            n = self._quiet_n
            self.blocks.gate.write(quiet=int(on), quiet_n=n)
        self._poke()
        if not on:
            return True
        deadline = self.clock.monotonic() + timeout
        while int(self.blocks.arm.read()["quiet_n"]) < n:
            p = self.process
            if p is None or p.poll() is not None:
                return True
            if self.clock.monotonic() > deadline:
                return False
            time.sleep(QUIET_POLL)  # the process's own step: it answers within one
        return True

    def renew(self, options: dict[str, Any]) -> None:
        """New values for the channel's options, taken by the process at its next step."""
        text = json.dumps(options).encode()
        if len(text) > RENEWAL_CHARS:
            raise ValueError(f"a renewal of {len(text)} bytes does not fit the gate ({RENEWAL_CHARS})")
        with self._counters:
            self._renewal_n += 1
            self.blocks.gate.write(renewal=text, renewal_n=self._renewal_n)
        self._poke()

    def follow_measured(self, q, tol: float = 0.05) -> bool:
        """Nothing to do here: the measured arm goes to the process with every `beat`, and the
        process follows it itself while the clutch is out."""
        return False

    @property
    def needs_release(self) -> bool:
        return bool(self._arm["needs_release"])

    @property
    def gripper_follows(self) -> bool:
        return bool(self._arm["gripper_follows"])

    @property
    def gripper_target(self) -> float:
        return float(self._arm["gripper_target"])

    @property
    def newest_sample(self) -> ControllerSample | None:
        return self._newest

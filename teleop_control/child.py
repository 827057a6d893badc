"""The control process itself (`python -m teleop_control.child`, its arguments pickled
on stdin): attach the server's blocks, open the robot's arm on a connection of its own,
and run the driver on the control rate's grid, woken early by a byte on the wake pipe
for each new sample so that none waits for the next tick."""

from __future__ import annotations

import dataclasses
import logging
import os
import pickle
import select
import sys
import threading
import time
from dataclasses import dataclass

from ik.arm_teleop import ArmTeleop
from ik.config import load as load_arm_config
from teleop_control.driver import ArmDriver
from teleop_control.shared import Blocks
from teleop_core.collector import settle
from teleop_core.ratelog import RateLimitedLog
from teleop_hardware.arm import ArmModel
from teleop_hardware.arm_channel import ArmChannelSpec, open_arm_channel

log = logging.getLogger(__name__)
rate_log = RateLimitedLog(log)

GAP = 0.1  # s between two steps past which the process was not running (stopped, starved): hold
OWN_SHARE = 0.5  # of a core: a real-time process whose own steps take more goes back to normal priority


@dataclass(frozen=True)
class ChildArgs:
    """What the server hands its control process (plain data, pickled across the spawn)."""

    names: tuple[str, ...]
    arm: ArmModel
    channel: ArmChannelSpec
    q0: tuple[float, ...]
    gripper0: float
    rate_hz: float
    sample_timeout: float
    server_timeout: float
    realtime_priority: int | None
    renewal_n: int = 0  # the gate's renewals the channel's options already include


def _schedule(policy: int, level: int) -> None:
    """Every thread of the process at one policy: a channel's own threads (its I/O, its
    client library's) take the interpreter's lock too, and one preempted at a lower
    priority while it holds it would stall the loop. Threads started later inherit it."""
    for t in threading.enumerate():
        if t.native_id is not None:
            os.sched_setscheduler(t.native_id, policy, os.sched_param(level))


def set_priority(level: int | None) -> str:
    """Every thread of this process at SCHED_FIFO `level` where the OS allows it, else (or
    for None) at normal priority; which one it got, in words."""
    if level is None:
        _schedule(os.SCHED_OTHER, 0)
        return "normal"
    try:
        _schedule(os.SCHED_FIFO, level)
        return f"fifo {level}"
    except (OSError, AttributeError) as e:
        log.info("control process: no real-time priority (%s)", e)
        _schedule(os.SCHED_OTHER, 0)
        return "normal"


def main(args: ChildArgs, wake: int, link_wake: int | None = None) -> None:
    """The process's body: until the server says stop or goes away. `wake`: the pipe's
    read end, a byte on it for each new sample, and its end the server's (no thread of
    its own watches for that: a thread is one more to take the interpreter's lock).
    `link_wake`: the pose link's pipe, a byte for each sample it wrote (the server keeps
    its write end for the next link, so the server is watched on `wake` alone)."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    blocks = Blocks(args.arm.dof, args.names)
    config = dataclasses.replace(load_arm_config(arm=args.arm), control_rate_hz=args.rate_hz)
    arm = ArmTeleop(config, q0=list(args.q0), gripper0=args.gripper0, sample_timeout=args.sample_timeout)
    channel = open_arm_channel(args.channel)
    driver = ArmDriver(arm, channel, blocks, args.server_timeout, GAP, renewal_seen=args.renewal_n)
    settle()  # what start-up built is never walked by the collector again: no long pause mid-motion
    scheduling = set_priority(args.realtime_priority)
    log.info("control process %d at %s, %.0f Hz", os.getpid(), scheduling, args.rate_hz)
    period = 1.0 / args.rate_hz
    deadline = time.monotonic()
    window, busy, took = deadline, 0.0, 0.0
    watched = [wake] if link_wake is None else [wake, link_wake]
    try:
        while True:
            wait = deadline - time.monotonic()
            ready = select.select(watched, [], [], wait)[0] if wait > 0 else []
            woken = bool(ready)
            if wake in ready and not os.read(wake, 4096):
                break  # the server closed its end: it is gone
            if link_wake in ready:
                _drain(link_wake)
            # Several samples meanwhile: one step takes the newest.
            now = time.monotonic()
            if now - deadline > GAP:
                rate_log.warning(
                    "late",
                    "a step began %.0f ms late (the one before took %.1f ms)",
                    (now - deadline) * 1e3,
                    took * 1e3,
                )
            if not driver.step(now, time.time()):
                break
            took = time.monotonic() - now
            busy += took
            if now - window >= 1.0:
                # Real time is given back only when this process's own steps would take half a
                # core: a stall from outside (a preemption, the machine throttled) is no reason.
                if busy > OWN_SHARE * (now - window) and scheduling.startswith("fifo"):
                    _schedule(os.SCHED_OTHER, 0)
                    scheduling = "normal (gave up fifo)"
                    log.warning(
                        "control process: its steps took %.0f %% of a core: back to normal priority",
                        100 * busy / (now - window),
                    )
                window, busy = now, 0.0
            deadline = now + period if woken or now > deadline + period else deadline + period
    finally:
        channel.close()
        blocks.close()


def _drain(fd: int) -> None:
    """The wake bytes waiting on `fd` (the step that follows takes the newest sample)."""
    try:
        os.read(fd, 4096)
    except BlockingIOError:  # taken already
        pass


if __name__ == "__main__":
    fds = [int(a) for a in sys.argv[1:]]
    for fd in fds:
        os.set_blocking(fd, False)
    main(pickle.load(sys.stdin.buffer), fds[0], fds[1] if len(fds) > 1 else None)

"""Shared memory between the server and its control process.

Four blocks, each written by one process: the newest hand sample (the server's network
thread, as it arrives), the newest one the pose link read (`teleop_server.pose_link`: the
operator's samples on a peer connection of their own, in a process of its own), the gate
(the server's control loop: may the arm move, the holds, the robot's measured joints,
the server's heartbeat, who holds control; the robot backend's threads: quiet, a
renewal; a block's writes are serialised in its process) and the arm's side (the control
process: what it commanded, its heartbeat, when each sample reached the robot). Each block keeps
its newest complete record readable while the next is written (`SeqBlock`). Neither side
ever waits for the other, and a side that dies leaves the other a block that only goes
stale.
"""

from __future__ import annotations

import numpy as np

from teleop_core.seqlock import SeqBlock

APPLIED_RING = 256  # the arm side's record of samples taken, read by the server each tick
CLAMP_CHARS = 96
HOLDER_CHARS = 32  # a session's id: whose samples the pose link may hand on
LINK_SEQ0 = 1 << 40  # the pose link's samples are numbered from here: never one of the server's
RENEWAL_CHARS = 4096  # a channel's renewed options, as JSON (a lease, a login token)


def sample_dtype() -> np.dtype:
    """The newest hand sample, on the server's clock, with when it was made and came."""
    return np.dtype(
        [
            ("seq", "u8"),
            ("t", "f8"),
            ("position", "f8", 3),
            ("orientation", "f8", 4),
            ("grip", "u1"),
            ("trigger", "f8"),
            ("created", "f8"),
            ("arrived", "f8"),
        ]
    )


def write_sample(block: SeqBlock, seq: int, sample, created: float, arrived: float) -> None:
    """A hand sample (`ik.retarget.ControllerSample`) into a sample block, under `seq`."""
    block.write(
        seq=seq,
        t=sample.t,
        position=sample.position,
        orientation=sample.orientation,
        grip=sample.grip,
        trigger=sample.trigger,
        created=created,
        arrived=arrived,
    )


def gate_dtype(dof: int) -> np.dtype:
    """What the server's control loop allows: its heartbeat, whether the arm may move, the
    holds and pauses it ordered (counters, each with its time), the robot's measured arm,
    the session whose samples the pose link may hand on; whether the process must send
    nothing (the robot's own behaviour has the arm) and the channel's newest renewal, each
    with a counter the process acknowledges."""
    return np.dtype(
        [
            ("beat", "f8"),
            ("operating", "u1"),
            ("hold", "u8"),
            ("hold_at", "f8"),
            ("pause", "u8"),
            ("release_seen", "f8"),
            ("arm_q", "f8", dof),
            ("measured", "u1"),
            ("gripper", "f8"),
            ("stop", "u1"),
            ("holder", f"S{HOLDER_CHARS}"),
            ("quiet", "u1"),
            ("quiet_n", "u8"),
            ("renewal", f"S{RENEWAL_CHARS}"),
            ("renewal_n", "u8"),
        ]
    )


def arm_dtype(dof: int) -> np.dtype:
    """What the control process did: its heartbeat, the command it sent, its clutch, the
    intent for the ghost, a ring of (sample seq, sent at wall time) per sample taken, and
    the gate's quiet counter it has honoured (nothing of its own left on the way)."""
    return np.dtype(
        [
            ("beat", "f8"),
            ("ticks", "u8"),
            ("q", "f8", dof),
            ("gripper", "f8"),
            ("gripper_target", "f8"),
            ("engaged", "u1"),
            ("needs_release", "u1"),
            ("gripper_follows", "u1"),
            ("clamp", f"S{CLAMP_CHARS}"),
            ("ik_q", "f8", dof),
            ("target", "f8", (4, 4)),
            ("has_target", "u1"),
            ("jumps", "u8"),
            ("applied_n", "u8"),
            ("applied", "f8", (APPLIED_RING, 2)),
            ("quiet_n", "u8"),
        ]
    )


class Blocks:
    """The four blocks of one control process, made by the server and attached by name in
    the child and the pose link."""

    def __init__(self, dof: int, names: tuple[str, ...] | None = None):
        n = names or (None, None, None, None)
        self.sample = SeqBlock(sample_dtype(), n[0])
        self.gate = SeqBlock(gate_dtype(dof), n[1])
        self.arm = SeqBlock(arm_dtype(dof), n[2])
        self.link = SeqBlock(sample_dtype(), n[3])

    @property
    def names(self) -> tuple[str, ...]:
        return (self.sample.name, self.gate.name, self.arm.name, self.link.name)

    def close(self) -> None:
        for b in (self.sample, self.gate, self.arm, self.link):
            b.close()

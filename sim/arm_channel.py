"""The in-process sim's arm, commanded from another process (`--control-process`).

The sim runs inside the server's process, so the control process cannot reach it over a
connection of its own as it reaches a robot outside (DDS, the Spot API). Instead the sim
keeps an inbox in shared memory (`SimArmInbox`): the control process's channel
(`SimArmChannel`) writes each command there, numbered, and the sim's physics step takes
a new one as the arm's target, so the command never waits for the server's interpreter
on its way in. The newest command wins by when it came: the server's own (a brake while
the process is down) replaces the target as it does now, and only a newer command from
the process replaces it again.
"""

from __future__ import annotations

import numpy as np

from teleop_core.seqlock import SeqBlock

DOF = 6


def inbox_dtype() -> np.dtype:
    """One arm command: its number (0: none yet), the joints, the gripper's opening."""
    return np.dtype([("n", "u8"), ("q", "f8", DOF), ("gripper", "f8")])


class SimArmInbox:
    """The sim's side: made with the robot, read at each physics step."""

    def __init__(self):
        self.block = SeqBlock(inbox_dtype())
        self.name = self.block.name
        self._taken = 0

    def take(self) -> tuple[np.ndarray, float] | None:
        """The newest command if it is new since the last take, else None."""
        r = self.block.read()
        n = int(r["n"])
        if n == self._taken:
            return None
        self._taken = n
        q, gripper = np.array(r["q"], float), float(r["gripper"])
        if not (np.all(np.isfinite(q)) and np.isfinite(gripper)):
            return None  # never moves the arm; the process's own checks make this unreachable
        return q, gripper

    def close(self) -> None:
        self.block.close()


class SimArmChannel:
    """The control process's side (`teleop_hardware.arm_channel.ArmChannel`): each command
    written to the sim's inbox at once; nothing is ever on its way once written."""

    def __init__(self, name: str):
        self.block = SeqBlock(inbox_dtype(), name)
        self._n = int(self.block.read()["n"])  # a new process numbers on from the last one's

    def send(self, q, gripper: float) -> None:
        self._n += 1
        self.block.write(n=self._n, q=np.asarray(q, float), gripper=float(gripper))

    def busy(self) -> bool:
        return False

    def renew(self, **options) -> None:
        """Nothing to renew: the inbox is the sim's for its life."""

    def close(self) -> None:
        self.block.close()

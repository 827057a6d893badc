"""The arm's preview for the page: where the arm is being taken and where it is.

The headset page draws a ghost of the gripper ahead of the video. It predicts the clutch
itself from the controller, the moment the hand moves, and corrects that prediction with
this message: the IK's answer to the newest sample it took (so a workspace clamp, a joint
limit or a hold shows at once) and the measured arm (so the ghost fades once the arm,
and then the picture, has caught up). Sent unreliably at the pose rate: newest wins.
"""

from __future__ import annotations

import collections
import threading
import time

import numpy as np

from ik.config import ArmConfig
from ik.solver import ArmIK

#: The ghost and the arm disagree, for the HUD, beyond this (m).
DISAGREE_M = 0.03
#: The IK's answer counts as stuck (a limit, not still converging) once it has moved less
#: than this (m) over STUCK_S while short of the target.
STUCK_M, STUCK_S = 0.01, 0.25


def _pose(t: np.ndarray) -> dict:
    return {"p": [round(float(v), 5) for v in t[:3, 3]], "r": [round(float(v), 5) for v in t[:3, :3].ravel()]}


class ArmPreview:
    """Builds the preview message from the arm's intent and the robot's measured joints."""

    def __init__(self, config: ArmConfig):
        self._fk = ArmIK(config)  # its own model: the control loop's IK is never disturbed
        self._lock = threading.Lock()
        self._goals: collections.deque = collections.deque()  # (monotonic s, goal point)

    def message(self, control, state) -> dict:
        arm = control.arm
        intent = arm.intent
        with self._lock:
            goal = self._fk.tool_pose(intent.ik_q)
            commanded = self._fk.tool_pose(intent.command_q)[:3, 3]
            measured = self._fk.tool_pose(state.arm_q)
        target = intent.target
        now = time.monotonic()
        self._goals.append((now, goal[:3, 3].copy()))
        while self._goals and self._goals[0][0] < now - STUCK_S:
            self._goals.popleft()
        settled = now - self._goals[0][0] >= 0.8 * STUCK_S and np.linalg.norm(goal[:3, 3] - self._goals[0][1]) < STUCK_M
        return {
            "type": "arm_pose",
            "t": control.arm_sample_page_t,
            "engaged": intent.engaged,
            "target": None if target is None else [round(float(v), 5) for v in target[:3, 3]],
            "clamp": intent.clamp,  # the target was moved onto the workspace's edge (why), or None
            "goal": _pose(goal),
            "measured": _pose(measured),
            "gripper": round(float(arm.gripper_target), 3),
            "settled": bool(settled),  # the IK's answer has stopped moving: where the arm stops
            "why": self.why(intent, goal[:3, 3], commanded, measured[:3, 3], control.hold_reason, bool(settled)),
        }

    @staticmethod
    def why(intent, goal, commanded, measured, hold, settled: bool) -> str | None:
        """Why the arm will not be where the hand asks, or None when it will (or is on its
        way: an IK still converging, or an arm still following, says nothing)."""
        if not intent.engaged:
            return f"holding ({hold})" if hold else None
        if intent.clamp:
            return f"stopped at the workspace edge ({intent.clamp})"
        if not settled:
            return None
        if intent.target is not None and np.linalg.norm(intent.target[:3, 3] - goal) > DISAGREE_M:
            return "stopped at a joint limit (the arm cannot reach the hand's target)"
        if np.linalg.norm(commanded - measured) > DISAGREE_M:
            return "blocked: the arm is not where it was sent"
        return None

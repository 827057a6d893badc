"""Clutch retargeting: the controller's motion since the grip was pressed moves the tool.

While the grip is held, the tool point follows the controller's displacement (and
rotation) since the press, converted from WebXR into the robot's body frame, scaled,
and kept inside the workspace. Engaging captures both poses, so it never moves the arm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ik.rotations import XR_TO_ROBOT, exp_so3, log_so3, quat_to_matrix, rot_z
from teleop_hardware.input_device import ControllerSample


def validate_sample(s: ControllerSample) -> str | None:
    """Why a sample is unusable, or None."""
    p = np.asarray(s.position, float)
    q = np.asarray(s.orientation, float)
    if p.shape != (3,) or q.shape != (4,):
        return "pose has the wrong shape"
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(q)) and np.isfinite(s.t) and np.isfinite(s.trigger)):
        return "pose is not finite"
    if np.linalg.norm(p) > 20.0:
        return "controller position is absurd (over 20 m from the origin)"
    n = np.linalg.norm(q)
    if not 0.5 < n < 1.5:
        return "orientation is not a unit quaternion"
    return None


@dataclass
class Workspace:
    """Where the tool may go: a reach sphere around the shoulder, a floor, a keep-out box around the body."""

    shoulder: np.ndarray
    reach: float
    floor_z: float
    keepout_min: np.ndarray
    keepout_max: np.ndarray

    @classmethod
    def from_config(cls, ws: dict) -> Workspace:
        return cls(
            np.asarray(ws["shoulder"], float),
            float(ws["reach"]),
            float(ws["floor_z"]),
            np.asarray(ws["body_keepout_min"], float),
            np.asarray(ws["body_keepout_max"], float),
        )

    def clamp(self, p: np.ndarray) -> tuple[np.ndarray, str | None]:
        """The nearest allowed tool position, and why it was moved (None if it was not)."""
        p = np.array(p, float)
        reason = None
        d = p - self.shoulder
        dist = np.linalg.norm(d)
        if dist > self.reach:
            p = self.shoulder + d * (self.reach / dist)
            reason = "beyond reach"
        if p[2] < self.floor_z:
            p[2] = self.floor_z
            reason = "below the floor limit"
        if np.all(p > self.keepout_min) and np.all(p < self.keepout_max):
            # Inside the body's box: leave through the nearest face.
            to_min, to_max = p - self.keepout_min, self.keepout_max - p
            axis_lo, axis_hi = int(np.argmin(to_min)), int(np.argmin(to_max))
            if to_min[axis_lo] < to_max[axis_hi]:
                p[axis_lo] = self.keepout_min[axis_lo]
            else:
                p[axis_hi] = self.keepout_max[axis_hi]
            reason = "inside the body keep-out"
        return p, reason


class ClutchRetargeter:
    """Grip-held relative control: the controller's motion since the press moves the tool."""

    def __init__(self, retarget: dict, workspace: dict):
        self.translation_scale = float(retarget["translation_scale"])
        self.rotation_scale = float(retarget["rotation_scale"])
        self.frame = rot_z(np.deg2rad(float(retarget["yaw_offset_deg"]))) @ XR_TO_ROBOT
        self.workspace = Workspace.from_config(workspace)
        self.engaged = False
        self._hand0_p = None
        self._hand0_r = None
        self._tool0 = None
        self.last_clamp: str | None = None

    def definition(self) -> dict:
        """This mapping's numbers, for a page that predicts it: one definition, both sides."""
        ws = self.workspace
        return {
            "frame": self.frame.tolist(),
            "translation_scale": self.translation_scale,
            "rotation_scale": self.rotation_scale,
            "workspace": {
                "shoulder": ws.shoulder.tolist(),
                "reach": ws.reach,
                "floor_z": ws.floor_z,
                "keepout_min": ws.keepout_min.tolist(),
                "keepout_max": ws.keepout_max.tolist(),
            },
        }

    def hand_pose(self, s: ControllerSample) -> tuple[np.ndarray, np.ndarray]:
        """The controller pose expressed in robot-aligned axes."""
        p = self.frame @ np.asarray(s.position, float)
        r = self.frame @ quat_to_matrix(s.orientation) @ self.frame.T
        return p, r

    def engage(self, s: ControllerSample, tool_pose: np.ndarray) -> None:
        self._hand0_p, self._hand0_r = self.hand_pose(s)
        self._tool0 = np.array(tool_pose, float)
        self.engaged = True

    def release(self) -> None:
        self.engaged = False

    def target(self, s: ControllerSample) -> np.ndarray:
        """Tool target (4x4, body frame) for a sample while engaged."""
        p, r = self.hand_pose(s)
        dp = (p - self._hand0_p) * self.translation_scale
        dr = exp_so3(log_so3(r @ self._hand0_r.T) * self.rotation_scale)
        t = np.eye(4)
        t[:3, 3], self.last_clamp = self.workspace.clamp(self._tool0[:3, 3] + dp)
        t[:3, :3] = dr @ self._tool0[:3, :3]
        return t

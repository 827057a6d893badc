"""The robot description: one URDF for the simulation and the IK, plus the named poses."""

from __future__ import annotations

from pathlib import Path

import numpy as np

URDF_PATH = Path(__file__).resolve().parent / "assets" / "spot_arm.urdf"

ARM_JOINTS = ("arm_sh0", "arm_sh1", "arm_el0", "arm_el1", "arm_wr0", "arm_wr1")
GRIPPER_JOINT = "arm_f1x"
#: Gripper joint angle when fully open; 0 is closed.
GRIPPER_OPEN_ANGLE = -1.57
TOOL_FRAME = "arm_tool"
BODY_LINK = "body"

LEGS = ("fl", "fr", "hl", "hr")
LEG_STANDING = {"hx": 0.0, "hy": 1.04, "kn": -1.8}
STANDING_HEIGHT = 0.46

ARM_STOW = np.array([0.0, -3.14, 3.06, 0.0, 0.0, 0.0])
#: A ready pose: gripper in front of the body at about shoulder height.
ARM_READY = np.array([0.0, -1.0, 2.0, 0.0, -1.0, 0.0])


def leg_joint_names() -> list[str]:
    return [f"{leg}_{j}" for leg in LEGS for j in ("hx", "hy", "kn")]


def gripper_angle(opening: float) -> float:
    """Map an opening in [0, 1] (0 closed, 1 open) to the finger joint angle."""
    return float(np.clip(opening, 0.0, 1.0)) * GRIPPER_OPEN_ANGLE


def gripper_opening(angle: float) -> float:
    return float(np.clip(angle / GRIPPER_OPEN_ANGLE, 0.0, 1.0))

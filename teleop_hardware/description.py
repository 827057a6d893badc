"""The robot description: one URDF for the simulation and the IK, plus the named poses."""

from __future__ import annotations

import functools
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


#: The stereo pair's midpoint on the body (m, body frame), at the base of the arm, and its
#: tilt (positive down); the sim's rig is built there and a real pair is mounted there.
CAMERA_MOUNT = (0.47, 0.0, 0.19)
CAMERA_PITCH_DEG = 0.0
#: Markers on the wrist's two sides (m, tool frame), where the cameras behind the arm see
#: them: the sim paints them, a real gripper can carry stickers there, so a picture
#: shows where the gripper is.
GRIPPER_MARKERS = ((-0.10, 0.052, 0.0), (-0.10, -0.052, 0.0))
GRIPPER_MARKER_RADIUS = 0.012


def leg_joint_names() -> list[str]:
    return [f"{leg}_{j}" for leg in LEGS for j in ("hx", "hy", "kn")]


def gripper_angle(opening: float) -> float:
    """Map an opening in [0, 1] (0 closed, 1 open) to the finger joint angle."""
    return float(np.clip(opening, 0.0, 1.0)) * GRIPPER_OPEN_ANGLE


def gripper_opening(angle: float) -> float:
    return float(np.clip(angle / GRIPPER_OPEN_ANGLE, 0.0, 1.0))


@functools.cache
def gripper_shape() -> dict:
    """The gripper as the URDF draws it, in the tool frame: the fixed jaw's box, the finger's
    hinge and box (turned about the hinge's y axis by the finger's angle), the markers."""
    import xml.etree.ElementTree as ET

    root = ET.parse(URDF_PATH).getroot()

    def xyz(el) -> np.ndarray:
        return np.array([float(v) for v in el.get("xyz", "0 0 0").split()])

    joints = {j.get("name"): j for j in root.iter("joint")}
    links = {link.get("name"): link for link in root.iter("link")}
    tool_in_wrist = xyz(joints["arm_tool_joint"].find("origin"))
    hinge = xyz(joints[GRIPPER_JOINT].find("origin")) - tool_in_wrist

    def box(link: str, visual: str, offset) -> dict:
        v = next(v for v in links[link].iter("visual") if v.get("name") == visual)
        geometry = v.find("geometry/box")
        if geometry is None:
            raise ValueError(f"{visual} in {URDF_PATH.name} is not a box")
        size = [float(x) for x in geometry.get("size", "").split()]
        return {"centre": (xyz(v.find("origin")) + offset).tolist(), "size": size}

    return {
        "fixed_jaw": box("arm_link_wr1", "arm_jaw_fixed_visual", -tool_in_wrist),
        "finger": box("arm_link_fngr", "arm_jaw_finger_visual", 0.0),
        "finger_hinge": hinge.tolist(),
        "finger_open_angle": GRIPPER_OPEN_ANGLE,
        "markers": [list(m) for m in GRIPPER_MARKERS],
        "marker_radius": GRIPPER_MARKER_RADIUS,
    }

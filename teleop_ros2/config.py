"""What the ROS 2 robot backend is told: its DDS domain, the robot's topics and joints.

The defaults follow the common ROS 2 conventions (`cmd_vel`, `odom`, `joint_states`,
ros2_control's `<controller>/joint_trajectory`, `robot_description`); a robot that
differs names its own in a TOML file (`--robot-option config=robot.toml`), whose keys
are these fields.
"""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any


@dataclass(frozen=True)
class Ros2Config:
    """`teleop serve --robot ros2 --robot-option config=robot.toml` (or each field as an option)."""

    config: str = ""  # a TOML file with the fields below; options given beside it win
    domain_id: int = 0
    loopback: bool = False  # keep DDS on 127.0.0.1 (a robot, or its sim, on this machine)
    cmd_vel: str = "cmd_vel"
    twist_stamped: bool = False  # geometry_msgs/TwistStamped on cmd_vel (Jazzy's default)
    odom: str = "odom"
    joint_states: str = "joint_states"
    arm_trajectory: str = "arm_controller/joint_trajectory"
    arm_joints: tuple[str, ...] = ()  # the arm's joints in order; none: the robot has no arm
    # Whose IK drives the arm: "urdf" (built from the robot's URDF: its chain, ranges and
    # speeds), or "spot" (the Spot arm's, for a Spot behind a ROS 2 driver).
    arm_ik: str = "urdf"
    arm_body_frame: str = "base_link"  # the link the arm's targets are in (the base's)
    arm_tool_frame: str = ""  # the tool's link; none: the chain's end below the last arm joint
    # Where the tool may not go, in arm_body_frame (the URDF does not say where the floor
    # or the body is): a floor (nan: none) and a box around the body (min xyz, max xyz).
    arm_floor_z: float = float("nan")
    arm_keepout: tuple[float, ...] = ()
    arm_stow: tuple[float, ...] = ()  # poses (rad) for the IK's posture; none: each joint's zero
    arm_ready: tuple[float, ...] = ()
    gripper_command: str = ""  # a forward command controller's topic (std_msgs/Float64MultiArray)
    gripper_joint: str = ""  # the gripper's joint in joint_states, for its measured opening
    gripper_closed: float = 0.0  # its command (and the joint's position), closed and open
    gripper_open: float = 1.0
    robot_description: str = "robot_description"
    command_rate_hz: float = 20.0  # cmd_vel is sent again at this rate while a command lasts
    state_timeout: float = 0.5  # s without odom or joint_states: the robot is silent, and holds
    arm_lookahead: float = 0.1  # s: each trajectory reaches the newest target in this time

    def __post_init__(self):
        if not 1.0 <= self.command_rate_hz <= 200.0:
            raise ValueError("command_rate_hz must be within 1..200")
        if self.arm_ik not in ("urdf", "spot"):
            raise ValueError(f"arm_ik is 'urdf' or 'spot' (got {self.arm_ik!r})")
        if self.arm_ik == "spot" and len(self.arm_joints) != 6:
            raise ValueError("the Spot arm's IK drives six joints: name them in arm_joints")
        if self.arm_keepout and len(self.arm_keepout) != 6:
            raise ValueError("arm_keepout is six numbers: the box's min x, y, z and max x, y, z")
        for name in ("arm_stow", "arm_ready"):
            if getattr(self, name) and len(getattr(self, name)) != len(self.arm_joints):
                raise ValueError(f"{name} has one angle per arm joint ({len(self.arm_joints)})")

    @classmethod
    def load(cls, options: Ros2Config) -> Ros2Config:
        """The options, over the TOML file they name (if any)."""
        if not options.config:
            return options
        path = Path(options.config)
        try:
            data = tomllib.loads(path.read_text())
        except (OSError, tomllib.TOMLDecodeError) as e:
            raise ValueError(f"cannot read the ROS 2 robot's configuration {path}: {e}") from e
        fields = {f.name: f for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - set(fields))
        if unknown:
            raise ValueError(f"{path}: no such setting {', '.join(unknown)} (it takes: {', '.join(sorted(fields))})")
        given = {f: getattr(options, f) for f in fields if getattr(options, f) != fields[f].default}
        merged: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()} | given
        return cls(**merged)

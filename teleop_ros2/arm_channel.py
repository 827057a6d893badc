"""The ROS 2 robot's arm from another process: its own DDS participant on the robot's
domain, writing the same one-point joint trajectories and gripper commands the backend
writes (`Ros2Robot.arm_channel()` names this class and its configuration)."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from teleop_hardware.robot import arm_target_changed
from teleop_ros2.config import Ros2Config


def _messages() -> Any:
    """The DDS message types (their sequence fields take lists; typed loosely here)."""
    from teleop_dds import messages

    return messages


def trajectory(config: Ros2Config, q: np.ndarray):
    """A one-point JointTrajectory reaching `q` in the configured look-ahead."""
    m = _messages()

    point = m.JointTrajectoryPoint(positions=q.tolist(), time_from_start=m.Duration.of(config.arm_lookahead))
    return m.JointTrajectory(m.Header(), list(config.arm_joints), [point])


def gripper_command(config: Ros2Config, opening: float):
    """The forward-command controller's message for an opening in 0..1."""
    m = _messages()

    return m.Float64MultiArray(data=[config.gripper_closed + opening * (config.gripper_open - config.gripper_closed)])


class Ros2ArmChannel:
    """Writes the arm's trajectory when the joints change and the gripper when it does."""

    def __init__(self, **options):
        from teleop_dds import messages as m
        from teleop_dds.domain import RELIABLE, DdsSettings, Node

        self.config = c = Ros2Config(**options)
        if not c.arm_joints:
            raise ValueError("this ROS 2 robot has no arm to command")
        self.node: Any = Node(DdsSettings(c.domain_id, c.loopback))
        self._trajectory = self.node.writer(c.arm_trajectory, m.JointTrajectory, RELIABLE)
        self._gripper = self.node.writer(c.gripper_command, m.Float64MultiArray) if c.gripper_command else None
        self._q: np.ndarray | None = None
        self._opening: float | None = None
        self.sent = {"trajectories": 0, "gripper": 0}

    @classmethod
    def options(cls, config: Ros2Config) -> dict:
        """The channel's options for a robot configured so (plain data, for another process)."""
        return dataclasses.asdict(dataclasses.replace(config, config=""))

    def send(self, q: np.ndarray, gripper: float) -> None:
        q = np.asarray(q, float)
        if arm_target_changed(q, self._q):
            self._trajectory.write(trajectory(self.config, q))
            self._q = q.copy()
            self.sent["trajectories"] += 1
        if self._gripper is not None and gripper != self._opening:
            self._gripper.write(gripper_command(self.config, gripper))
            self._opening = gripper
            self.sent["gripper"] += 1

    def busy(self) -> bool:
        return False  # a DDS write is on its way when it returns

    def renew(self, **options) -> None:
        """Nothing here changes while the robot runs."""

    def close(self) -> None:
        self.node = None

"""The robot interface the server drives: the same calls for the MuJoCo Spot and a real one.

It follows Spot's API where it matters: the base takes a body-frame velocity that
expires by itself, the arm takes joint position targets.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class LensModel:
    """An equidistant fisheye (r = f * theta) for one eye, in pixels of that eye's image."""

    fov_deg: float
    width: int
    height: int
    cx: float
    cy: float
    radius: float  # image radius that corresponds to fov/2

    @property
    def focal(self) -> float:
        """f in r = f * theta (pixels per radian)."""
        return self.radius / np.deg2rad(self.fov_deg / 2.0)

    def to_dict(self) -> dict:
        return {
            "model": "equidistant",
            "fov_deg": self.fov_deg,
            "width": self.width,
            "height": self.height,
            "cx": self.cx,
            "cy": self.cy,
            "radius": self.radius,
            "focal": self.focal,
        }


@dataclass(frozen=True)
class StereoFrame:
    """One side-by-side stereo capture (left | right), RGB uint8, H x 2W x 3."""

    image: np.ndarray
    frame_number: int
    capture_time: float  # time.time() at capture, seconds
    sim_time: float
    lens: LensModel  # per eye; both eyes share the model
    baseline: float


@dataclass(frozen=True)
class RobotState:
    time: float  # robot clock (sim time), seconds
    base_pose: np.ndarray  # x, y, yaw in the world (odometry) frame
    base_height: float
    base_velocity: np.ndarray  # v_x, v_y, yaw rate in the body frame, as executed
    arm_q: np.ndarray  # six arm joints
    arm_dq: np.ndarray
    gripper_opening: float  # 0 closed .. 1 open


@dataclass(frozen=True)
class DetectedObject:
    id: str
    label: str
    position: np.ndarray  # world frame
    extra: dict = field(default_factory=dict)  # e.g. a door's {"open": bool}


@dataclass(frozen=True)
class LocalGrid:
    """A local occupancy grid around the robot, world-aligned: cell (r, c) covers
    x in [x0 + c * res, ...), y in [y0 + r * res, ...); -1 unknown, 0 free, 100 occupied."""

    x0: float
    y0: float
    resolution: float
    cells: np.ndarray  # int8


@dataclass(frozen=True)
class PerceptionEvent:
    """What the robot perceived at one instant: for the Situational Graph."""

    time: float  # robot clock
    pose: np.ndarray  # x, y, yaw of the base when perceived
    objects: list  # DetectedObject
    grid: LocalGrid


class Robot(abc.ABC):
    """What the teleop server and the autonomy may ask of a robot."""

    @abc.abstractmethod
    def start(self) -> None: ...

    @abc.abstractmethod
    def stop(self) -> None: ...

    @abc.abstractmethod
    def command_base(self, v_x: float, v_y: float, yaw_rate: float, timeout: float | None = None) -> None:
        """Body-frame velocity; after `timeout` seconds without a new command the base stops."""

    @abc.abstractmethod
    def stop_base(self) -> None: ...

    @abc.abstractmethod
    def command_arm(self, q: np.ndarray) -> None:
        """Joint position targets for the six arm joints (radians)."""

    @abc.abstractmethod
    def command_gripper(self, opening: float) -> None:
        """Gripper opening in [0, 1]: 0 closed, 1 fully open."""

    @abc.abstractmethod
    def state(self) -> RobotState: ...

    @abc.abstractmethod
    def latest_frame(self) -> StereoFrame | None:
        """The newest stereo frame (latest wins; never a queue)."""

    @abc.abstractmethod
    def perceive(self) -> PerceptionEvent:
        """Objects in view and the local occupancy grid, now (the autonomy calls it at its rate)."""

    @abc.abstractmethod
    def open_door(self, door_id: str) -> None:
        """Open a door the robot stands at (Spot's door behaviour; scripted in sim)."""

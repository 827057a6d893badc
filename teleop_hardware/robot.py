"""The robot contract the server and the autonomy drive: the same calls for the MuJoCo Spot and a real one.

It follows Spot's API where it matters: the base takes a body-frame velocity that
expires by itself, the arm takes joint position targets.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field

import numpy as np

from teleop_hardware.arm import ArmModel, spot_arm
from teleop_hardware.arm_channel import ArmChannelSpec, ArmElsewhere


@dataclass(frozen=True)
class RobotState:
    """A snapshot of the robot: clock, base pose and velocity, arm joints, gripper."""

    time: float  # robot clock (sim time), seconds
    base_pose: np.ndarray  # x, y, yaw in the world (odometry) frame
    base_height: float
    base_velocity: np.ndarray  # v_x, v_y, yaw rate in the body frame, as executed
    arm_q: np.ndarray  # the arm's joints (the Spot's six)
    arm_dq: np.ndarray
    gripper_opening: float  # 0 closed .. 1 open


@dataclass(frozen=True)
class DetectedObject:
    """An object a detector reported: id, label and where it is."""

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


@dataclass(frozen=True)
class ArmTiming:
    """When arm commands reached the actuators and when the arm set off (wall clock, s):
    the start of motion-to-photon. Empty where a backend cannot tell."""

    applied: list = field(default_factory=list)  # (called, in the actuators)
    onsets: list = field(default_factory=list)  # times the arm began to move after resting


@dataclass(frozen=True)
class LeaseStatus:
    """Who may command the robot's body, on a robot shared with other users (a handler's
    tablet): ours, another client's by its name, or nobody's (owner None, not ours)."""

    ours: bool
    owner: str | None  # the holder's client name; ours when `ours`
    lost: str = ""  # why a lease the server held stopped being its own

    def snapshot(self) -> dict:
        return {"ours": self.ours, "owner": self.owner, "lost": self.lost or None}


@dataclass(frozen=True)
class Capabilities:
    """What a robot can do, so that the server, the autonomy and the page offer only that
    (a base without an arm takes no arm command; a robot without doors is never sent to one)."""

    arm: bool = True
    gripper: bool = True
    doors: bool = True

    def snapshot(self) -> dict:
        return {"arm": self.arm, "gripper": self.gripper, "doors": self.doors}


#: rad: an arm target this close to the last one is the same wish (nothing new to send).
SAME_ARM_TARGET = 1e-4


def checked_arm_target(q, joints: int = 6) -> np.ndarray:
    """A backend's arm target as given: `joints` finite angles, or a clear error."""
    q = np.asarray(q, dtype=float)
    if q.shape != (joints,) or not np.all(np.isfinite(q)):
        raise ValueError(f"arm target must be {joints} finite joint angles, got {q!r}")
    return q


def checked_opening(opening) -> float:
    """A gripper opening in [0, 1] (clipped), or a clear error for one that is not finite."""
    opening = float(opening)
    if not np.isfinite(opening):
        raise ValueError(f"gripper opening must be finite, got {opening}")
    return float(np.clip(opening, 0.0, 1.0))


def arm_target_changed(new: np.ndarray, old: np.ndarray | None) -> bool:
    return old is None or float(np.abs(new - old).max()) > SAME_ARM_TARGET


class Robot(abc.ABC):
    """What the teleop server and the autonomy may ask of a robot."""

    def capabilities(self) -> Capabilities:
        """What this robot can do (the Spot with arm: all of it)."""
        return Capabilities()

    def arm_model(self) -> ArmModel | None:
        """The arm the IK drives (its chain, limits, poses; the Spot's unless a backend
        reads its own from the robot's URDF), or None for a robot without one."""
        return spot_arm() if self.capabilities().arm else None

    def arm_channel(self) -> ArmChannelSpec | None:
        """How another process may command this arm on its own connection to the robot
        (the control process), or None where only the server's process can."""
        return None

    def arm_commanded_elsewhere(self, q: np.ndarray) -> None:
        """The joints another process sent this arm through `arm_channel()`, for a backend
        that checks its arm follows what it was sent. By default nothing to do."""

    def attach_arm_elsewhere(self, elsewhere: ArmElsewhere | None) -> None:
        """The process commanding the arm through `arm_channel()` (None: none now), for a
        backend whose own behaviours or commands must first quiet it or renew its channel.
        By default nothing to do."""

    @abc.abstractmethod
    def start(self) -> None:
        """Start the robot's own loops (physics, state streaming, leases)."""

    @abc.abstractmethod
    def stop(self) -> None:
        """Stop its loops; the base stops."""

    def close(self) -> None:
        """Release everything the backend holds (renderers, leases, connections)."""
        self.stop()

    @abc.abstractmethod
    def command_base(self, v_x: float, v_y: float, yaw_rate: float, timeout: float | None = None) -> None:
        """Body-frame velocity; after `timeout` seconds without a new command the base stops."""

    @abc.abstractmethod
    def stop_base(self) -> None:
        """Stop the base now (it decelerates within its limits)."""

    @abc.abstractmethod
    def command_arm(self, q: np.ndarray) -> None:
        """Joint position targets for the six arm joints (radians)."""

    @abc.abstractmethod
    def command_gripper(self, opening: float) -> None:
        """Gripper opening in [0, 1]: 0 closed, 1 fully open."""

    @abc.abstractmethod
    def state(self) -> RobotState:
        """The newest state, a copy (safe from any thread)."""

    @abc.abstractmethod
    def perceive(self) -> PerceptionEvent:
        """Objects in view and the local occupancy grid, now (the autonomy calls it at its rate)."""

    @abc.abstractmethod
    def open_door(self, door_id: str, position=None) -> None:
        """Start opening a door the robot stands at (Spot's door behaviour; scripted in
        sim). `position`: where the S-graph has the door's opening (world x, y, z), for a
        robot that must be shown it; `door_progress` tells how it goes."""

    def door_progress(self, door_id: str) -> str:
        """Since the last `open_door`: "opening", "open", or "failed: why". A robot whose
        doors open in a known time says "open" at once and the behaviour waits that time."""
        return "open"

    def set_power(self, on: bool) -> None:
        """Power on and stand (True), or sit and power off (False): an explicit operator
        action, never implicit at start. A robot that is always ready ignores it."""

    def estop(self, engaged: bool) -> None:
        """The server's e-stop latched (True) or reset (False), for a robot with an e-stop
        of its own to follow; the server has stopped the base and braked the arm already."""

    def lease(self) -> LeaseStatus | None:
        """Who holds the robot's lease now; None for a robot that is the server's alone."""
        return None

    def take_lease(self, from_owner: str | None) -> None:
        """The operator's confirmed action: take the lease from `from_owner` (the holder the
        operator was shown), or acquire it when free. Never called by the server itself."""
        raise ValueError("this robot has no lease to take")

    def stop_behaviour(self, why: str) -> None:
        """End a behaviour the robot runs by itself (Spot's door behaviour) before anyone
        commands it: the operator's take-over. A robot without such behaviours ignores it."""

    def fault(self) -> str | None:
        """What is wrong with the robot's own loops or link now (None: nothing), for the
        server's watchdog: a backend whose loop has stopped says so here."""
        return None

    def arm_timing(self) -> ArmTiming:
        """Arm command and motion timings for the latency benchmark (none by default)."""
        return ArmTiming()

"""The input-device contract: what drives the base (a foot pedal, the headset's
thumbstick, a gamepad) and the arm's controller samples, each with its age and
whether the device is there at all. The control loop asks its devices in priority
order and takes the first that has something to say.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass


@dataclass(frozen=True)
class BaseReading:
    """What a base device asks for now: body-frame forward speed and yaw rate."""

    v_x: float  # m/s
    yaw_rate: float  # rad/s
    age: float  # s since the device's newest sample
    source: str  # the device's name, for the HUD


@dataclass(frozen=True)
class ControllerSample:
    """One hand controller reading, in WebXR (local-floor) coordinates."""

    t: float  # seconds, on the sender's clock mapped to the server's
    position: tuple  # x, y, z
    orientation: tuple  # quaternion x, y, z, w
    grip: bool = False  # clutch held
    trigger: float = 0.0  # 0 released .. 1 pressed: closes the gripper


class InputDevice(abc.ABC):
    """A device that can drive the base. `base_velocity` never raises: a device that is
    absent or has nothing fresh returns None, and the next device in line is asked."""

    name = "input"

    def start(self) -> None:
        """Start reading (its own thread, if it needs one)."""

    def stop(self) -> None:
        """Stop reading and release the device."""

    @abc.abstractmethod
    def present(self) -> bool:
        """Connected and delivering."""

    @abc.abstractmethod
    def base_velocity(self, now: float) -> BaseReading | None:
        """The base command it asks for at `now` (time.monotonic()), or None to pass.

        A present device whose input went stale asks for zero, not None: a pedal that
        stops talking must stop the robot, not hand the base to the thumbstick."""

    def used(self) -> list[tuple[int, float]]:
        """(sample number, monotonic time) when each new sample was first used: for the
        latency benchmark. Empty where the device does not number its samples."""
        return []

    def raw_reading(self) -> dict | None:
        """The device's newest raw input as it reported it (for the mission record), or
        None where it has none of its own."""
        return None

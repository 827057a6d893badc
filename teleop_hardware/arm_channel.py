"""How a process other than the server's commands a robot's arm.

The control process (`teleop_control`) runs the IK and the smoothing outside the server's
interpreter and sends the arm's joints to the robot itself, without a hop through the
server. A robot that can be reached so says how (`Robot.arm_channel()`): a class by name
and plain options, which the other process imports and opens on its own connection to
the robot (the in-process sim: an inbox in shared memory its physics step reads).
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np


@dataclass(frozen=True)
class ArmChannelSpec:
    """What another process needs to reach the arm: `factory` ("module:Class") called with
    `options`; both plain data, so the spec crosses a process boundary as it is."""

    factory: str
    options: dict[str, Any] = field(default_factory=dict)


class ArmChannel(Protocol):
    """The arm's commands from another process: joints and the gripper, newest wins."""

    def send(self, q: np.ndarray, gripper: float) -> None:
        """Joint targets (radians, already smoothed and in range) and the gripper's opening (0..1).
        Never waits on the robot: a channel whose sends take time sends the newest on its own."""

    def busy(self) -> bool:
        """True while a command handed to `send` may still reach the robot."""

    def renew(self, **options: Any) -> None:
        """New values for some of the options it was opened with (a newer lease, say)."""

    def close(self) -> None:
        """Let go of the connection to the robot."""


class ArmElsewhere(Protocol):
    """What a robot asks of the process that commands its arm on such a channel: to go
    quiet while the robot's own behaviour (a door) has the arm, and to take a renewal."""

    def quiet(self, on: bool, timeout: float) -> bool:
        """Send nothing from now (`on`) or again; True once it is so, False if not confirmed in time."""

    def renew(self, options: dict[str, Any]) -> None:
        """Hand the channel new option values (the robot's lease after a command of its own)."""


def open_arm_channel(spec: ArmChannelSpec) -> ArmChannel:
    """The channel the spec names, opened now (its module imported only here)."""
    module, _, attr = spec.factory.partition(":")
    if not module or not attr:
        raise ValueError(f"an arm channel is named 'module:Class' (got {spec.factory!r})")
    return getattr(importlib.import_module(module), attr)(**spec.options)

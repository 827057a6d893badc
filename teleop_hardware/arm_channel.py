"""How a process other than the server's commands a robot's arm.

The control process (`teleop_control`) runs the IK and the smoothing outside the server's
interpreter and sends the arm's joints to the robot itself, without a hop through the
server. A robot that can be reached so says how (`Robot.arm_channel()`): a class by name
and plain options, which the other process imports and opens on its own connection to
the robot. A robot that lives inside the server's process (the in-process sim) has none.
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
        """Joint targets (radians, already smoothed and in range) and the gripper's opening (0..1)."""

    def close(self) -> None:
        """Let go of the connection to the robot."""


def open_arm_channel(spec: ArmChannelSpec) -> ArmChannel:
    """The channel the spec names, opened now (its module imported only here)."""
    module, _, attr = spec.factory.partition(":")
    if not module or not attr:
        raise ValueError(f"an arm channel is named 'module:Class' (got {spec.factory!r})")
    return getattr(importlib.import_module(module), attr)(**spec.options)

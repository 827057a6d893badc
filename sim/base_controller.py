"""Spot-like base velocity control: body-frame command, acceleration limits, expiry.

Pure and clocked by the caller (the physics thread), so it is exact in sim time and
testable without a simulator.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class BaseLimits:
    """Spot-like limits of the base: speeds, accelerations, command expiry."""

    max_linear: float = 1.6  # m/s, Spot's top walking speed
    max_lateral: float = 0.8
    max_yaw_rate: float = 1.5  # rad/s
    linear_accel: float = 1.5  # m/s^2
    yaw_accel: float = 3.0  # rad/s^2
    default_timeout: float = 0.6  # s; a command older than this means stop


class BaseController:
    """Integrates a commanded body velocity into the planar pose target of the base."""

    def __init__(self, pose=(0.0, 0.0, 0.0), limits: BaseLimits = BaseLimits()):
        self.limits = limits
        self._lock = threading.Lock()
        self._command = np.zeros(3)
        self._expires_at = -math.inf
        self.velocity = np.zeros(3)  # executed body-frame velocity
        self.pose = np.array(pose, dtype=float)  # x, y, yaw target in the world

    def command(self, v_x: float, v_y: float, yaw_rate: float, now: float, timeout: float | None = None) -> None:
        cmd = np.array([v_x, v_y, yaw_rate], dtype=float)
        if not np.all(np.isfinite(cmd)):
            raise ValueError(f"base command must be finite, got {cmd.tolist()}")
        lim = self.limits
        cmd = np.clip(
            cmd,
            [-lim.max_linear, -lim.max_lateral, -lim.max_yaw_rate],
            [lim.max_linear, lim.max_lateral, lim.max_yaw_rate],
        )
        timeout = lim.default_timeout if timeout is None else float(timeout)
        with self._lock:
            self._command = cmd
            self._expires_at = now + max(0.0, timeout)

    def stop(self) -> None:
        with self._lock:
            self._command = np.zeros(3)
            self._expires_at = -math.inf

    def active_command(self, now: float) -> np.ndarray:
        with self._lock:
            return self._command.copy() if now < self._expires_at else np.zeros(3)

    def step(self, now: float, dt: float) -> np.ndarray:
        """Advance by dt; returns the planar pose target (x, y, yaw)."""
        target = self.active_command(now)
        lim = self.limits
        max_dv = np.array([lim.linear_accel, lim.linear_accel, lim.yaw_accel]) * dt
        self.velocity += np.clip(target - self.velocity, -max_dv, max_dv)
        vx, vy, wz = self.velocity
        yaw = self.pose[2]
        c, s = math.cos(yaw), math.sin(yaw)
        self.pose += np.array([c * vx - s * vy, s * vx + c * vy, wz]) * dt
        return self.pose

    def hold_at(self, pose) -> None:
        """Re-anchor the target at the measured pose (after a collision stalled the base)."""
        self.pose = np.array(pose, dtype=float)

"""Limits and tuning for arm teleoperation, read from `limits.toml` (or a given file),
for the Spot's arm or, from its URDF, an arm of another make."""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from teleop_hardware.arm import ArmModel, spot_arm

DEFAULT_PATH = Path(__file__).resolve().parent / "limits.toml"


@dataclass(frozen=True)
class ArmConfig:
    """The arm and its limits and tuning: rates, joint limits, retargeting, IK weights."""

    control_rate_hz: float
    max_velocity: np.ndarray
    max_acceleration: np.ndarray
    max_jerk: np.ndarray
    limit_margin: float
    gripper: dict
    retarget: dict
    workspace: dict
    ik: dict
    arm: ArmModel

    @property
    def dt(self) -> float:
        return 1.0 / self.control_rate_hz


def _other_arm(arm: ArmModel, raw: dict) -> dict[str, np.ndarray]:
    """An arm of another make: its URDF's speeds, slowed and capped for teleoperation."""
    o = raw["other_arms"]
    velocity = np.minimum(arm.velocity() * float(o["velocity_fraction"]), float(o["max_velocity"]))
    acceleration = velocity * float(o["acceleration_per_velocity"])
    return {
        "max_velocity": velocity,
        "max_acceleration": acceleration,
        "max_jerk": acceleration * float(o["jerk_per_acceleration"]),
    }


def load(path: Path | str | None = None, arm: ArmModel | None = None) -> ArmConfig:
    """The tuning for `arm` (the Spot's when none is given)."""
    raw = tomllib.loads(Path(path or DEFAULT_PATH).read_text())
    arm = arm or spot_arm()
    j = raw["joints"]
    if arm.name == "spot_arm":
        arrays = {k: np.asarray(j[k], float) for k in ("max_velocity", "max_acceleration", "max_jerk")}
    else:
        arrays = _other_arm(arm, raw)
    for k, v in arrays.items():
        if v.shape != (arm.dof,) or np.any(v <= 0):
            raise ValueError(f"joints.{k} must be {arm.dof} positive numbers, got {v.tolist()}")
    return ArmConfig(
        control_rate_hz=float(raw["control_rate_hz"]),
        limit_margin=float(j["limit_margin"]),
        gripper=raw["gripper"],
        retarget=raw["retarget"],
        workspace=arm.workspace(),
        ik=raw["ik"],
        arm=arm,
        **arrays,
    )

"""Limits and tuning for arm teleoperation, read from `limits.toml` (or a given file)."""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

DEFAULT_PATH = Path(__file__).resolve().parent / "limits.toml"


@dataclass(frozen=True)
class ArmConfig:
    """The arm's limits and tuning from limits.toml: rates, joint limits, retargeting, IK weights."""

    control_rate_hz: float
    max_velocity: np.ndarray
    max_acceleration: np.ndarray
    max_jerk: np.ndarray
    limit_margin: float
    gripper: dict
    retarget: dict
    workspace: dict
    ik: dict

    @property
    def dt(self) -> float:
        return 1.0 / self.control_rate_hz


def load(path: Path | str | None = None) -> ArmConfig:
    raw = tomllib.loads(Path(path or DEFAULT_PATH).read_text())
    j = raw["joints"]
    arrays = {k: np.asarray(j[k], float) for k in ("max_velocity", "max_acceleration", "max_jerk")}
    for k, v in arrays.items():
        if v.shape != (6,) or np.any(v <= 0):
            raise ValueError(f"joints.{k} must be six positive numbers, got {j[k]}")
    return ArmConfig(
        control_rate_hz=float(raw["control_rate_hz"]),
        limit_margin=float(j["limit_margin"]),
        gripper=raw["gripper"],
        retarget=raw["retarget"],
        workspace=raw["workspace"],
        ik=raw["ik"],
        **arrays,
    )

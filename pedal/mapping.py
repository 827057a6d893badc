"""From the operator's feet to a body velocity: calibration, dead band, curve, limits.

Weight toward the toes drives forward, toward the heels backward; turning the feet
turns the robot. No operator on the plate, the pedal disabled, or no valid frame
within the timeout all mean zero velocity.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

from pedal.protocol import PedalSample


@dataclass(frozen=True)
class MappingConfig:
    """How the feet map to the base: dead band, response curve, speed limits, timeout."""

    dead_band: float = 0.08  # fraction of the calibrated range that gives no motion
    curve: float = 1.6  # response exponent: fine control near neutral
    max_forward: float = 1.0  # m/s
    max_backward: float = 0.5  # m/s
    max_yaw_rate: float = 1.0  # rad/s
    timeout: float = 0.2  # s without a valid frame means stop
    min_total_load: int = 2000  # below this (raw toe + heel) nobody stands on the plate


@dataclass(frozen=True)
class Calibration:
    """An operator's neutral stance and full ranges, in raw units."""

    operator: str
    balance_neutral: float  # (toe - heel) / (toe + heel) standing neutral
    balance_toes: float  # fully on the toes
    balance_heels: float  # fully on the heels
    rotation_neutral: float
    rotation_left: float  # fully turned left (positive raw)
    rotation_right: float

    def __post_init__(self):
        values = {k: v for k, v in asdict(self).items() if k != "operator"}
        bad = [
            k
            for k, v in values.items()
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v)
        ]
        if bad:
            raise ValueError(f"pedal calibration for {self.operator!r}: {', '.join(bad)} must be finite numbers")
        if not self.balance_heels < self.balance_neutral < self.balance_toes:
            raise ValueError(f"pedal calibration for {self.operator!r}: heels < neutral < toes does not hold")
        if not (-1.0 <= self.balance_heels and self.balance_toes <= 1.0):
            raise ValueError(f"pedal calibration for {self.operator!r}: a balance lies outside -1..1")
        if not self.rotation_right < self.rotation_neutral < self.rotation_left:
            raise ValueError(f"pedal calibration for {self.operator!r}: right < neutral < left does not hold")

    def save(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(asdict(self), indent=2) + "\n")

    @classmethod
    def load(cls, path: Path) -> Calibration:
        return cls(**json.loads(Path(path).read_text()))

    @classmethod
    def default(cls) -> Calibration:
        return cls("default", 0.0, 0.8, -0.8, 0.0, 20000.0, -20000.0)


def balance(s: PedalSample) -> float:
    total = s.toe + s.heel
    return 0.0 if total <= 0 else (s.toe - s.heel) / total


def _normalise(x: float, neutral: float, high: float, low: float) -> float:
    """-1 .. 1 from a calibrated range, asymmetric about neutral."""
    if x >= neutral:
        span = high - neutral
        return 0.0 if span <= 0 else min(1.0, (x - neutral) / span)
    span = neutral - low
    return 0.0 if span <= 0 else max(-1.0, (x - neutral) / span)


def shape(u: float, cfg: MappingConfig) -> float:
    """Dead band, then the response curve; keeps sign, maps [-1, 1] onto [-1, 1]."""
    if not math.isfinite(u):
        return 0.0
    a = abs(u)
    if a <= cfg.dead_band:
        return 0.0
    a = min(1.0, (a - cfg.dead_band) / (1.0 - cfg.dead_band))
    return math.copysign(a**cfg.curve, u)


def axes_to_velocity(forward: float, turn: float, cfg: MappingConfig) -> tuple[float, float]:
    """Shaped axes in [-1, 1] (forward +, left turn +) to (v_x, yaw_rate)."""
    f, r = shape(forward, cfg), shape(turn, cfg)
    v_x = f * (cfg.max_forward if f >= 0 else cfg.max_backward)
    return v_x, r * cfg.max_yaw_rate


def sample_to_velocity(s: PedalSample | None, age: float, cal: Calibration, cfg: MappingConfig) -> tuple[float, float]:
    """(v_x, yaw_rate) for the latest sample, zero whenever it must be."""
    if s is None or age > cfg.timeout or not s.present or not s.enabled or s.toe + s.heel < cfg.min_total_load:
        return 0.0, 0.0
    fwd = _normalise(balance(s), cal.balance_neutral, cal.balance_toes, cal.balance_heels)
    turn = _normalise(float(s.rotation), cal.rotation_neutral, cal.rotation_left, cal.rotation_right)
    return axes_to_velocity(fwd, turn, cfg)


def thumbstick_to_velocity(x: float, y: float, cfg: MappingConfig) -> tuple[float, float]:
    """The fallback without a pedal: WebXR thumbstick axes (x right, y down/back +)."""
    return axes_to_velocity(-float(y), -float(x), cfg)

"""The foot pedal as an input device: its reader, the operator's calibration and the
mapping, behind the input-device contract the control loop asks."""

from __future__ import annotations

import collections
import time
from dataclasses import dataclass, field

from pedal.calibration import calibration_path
from pedal.mapping import Calibration, MappingConfig, sample_to_velocity
from pedal.reader import PedalReader
from teleop_hardware.input_device import BaseReading, InputDevice


@dataclass(frozen=True)
class PedalConfig:
    """`teleop serve --pedal PORT`: the port and whose calibration to load."""

    port: str
    operator: str = "default"
    mapping: MappingConfig = field(default_factory=MappingConfig)


class PedalDevice(InputDevice):
    """A serial foot pedal: weight toward toes or heels and foot rotation drive the base."""

    name = "pedal"
    Config = PedalConfig

    def __init__(
        self, reader: PedalReader, calibration: Calibration | None = None, mapping: MappingConfig | None = None
    ):
        self.reader = reader
        self.calibration = calibration or Calibration.default()
        self.mapping = mapping or MappingConfig()
        self._seq = None
        self._used: collections.deque = collections.deque(maxlen=20000)

    @classmethod
    def from_config(cls, config: PedalConfig) -> PedalDevice:
        path = calibration_path(config.operator)
        calibration = Calibration.load(path) if path.exists() else Calibration.default()
        return cls(PedalReader(config.port), calibration, config.mapping)

    def start(self) -> None:
        self.reader.start()

    def stop(self) -> None:
        self.reader.stop()

    def present(self) -> bool:
        return self.reader.connected.is_set()

    def base_velocity(self, now: float) -> BaseReading | None:
        if not self.present():
            return None
        sample, age = self.reader.latest()
        v_x, yaw_rate = sample_to_velocity(sample, age, self.calibration, self.mapping)
        if sample is not None and sample.seq != self._seq:
            self._seq = sample.seq
            self._used.append((sample.seq, time.monotonic()))
        return BaseReading(v_x, yaw_rate, age, self.name)

    def used(self) -> list[tuple[int, float]]:
        return list(self._used)

    def raw_reading(self) -> dict | None:
        """Toe and heel load, foot rotation and switches as the pedal sent them, with the
        frame's age: what the operator's foot did, before calibration and mapping."""
        sample, age = self.reader.latest()
        if sample is None:
            return None
        return {
            "seq": sample.seq,
            "toe": sample.toe,
            "heel": sample.heel,
            "rotation": sample.rotation,
            "flags": sample.flags,
            "present": sample.present,
            "enabled": sample.enabled,
            "age_s": age,
            "connected": self.present(),
        }

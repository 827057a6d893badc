"""The headset's left thumbstick as an input device: the base's fallback when no
pedal (or other base device) is present. It is fed the operator's newest pose
message by the control loop and says nothing once that message is older than the
heartbeat timeout."""

from __future__ import annotations

import threading

from pedal.mapping import MappingConfig, thumbstick_to_velocity
from teleop_hardware.input_device import BaseReading, InputDevice
from teleop_server.messages import PoseMessage

#: The thumbstick of this hand drives the base.
BASE_HAND = "left"


class HeadsetThumbstick(InputDevice):
    """The operator's left thumbstick, through the pedal's dead band and curve."""

    name = "thumbstick"

    def __init__(self, mapping: MappingConfig, max_age: float):
        self.mapping = mapping
        self.max_age = max_age
        self._lock = threading.Lock()
        self._axes: tuple[float, float] | None = None
        self._arrival = -float("inf")

    def feed(self, msg: PoseMessage, arrival: float) -> None:
        """The operator's newest pose message (arrival on time.monotonic())."""
        hand = msg.hands.get(BASE_HAND)
        with self._lock:
            self._axes = None if hand is None else (hand.thumbstick[0], hand.thumbstick[1])
            self._arrival = arrival

    def clear(self) -> None:
        """Forget the last input (a new operator, or none)."""
        with self._lock:
            self._axes, self._arrival = None, -float("inf")

    def present(self) -> bool:
        return self._axes is not None

    def base_velocity(self, now: float) -> BaseReading | None:
        with self._lock:
            axes, age = self._axes, now - self._arrival
        if axes is None or age > self.max_age:
            return None
        v_x, yaw_rate = thumbstick_to_velocity(*axes, self.mapping)
        return BaseReading(v_x, yaw_rate, age, self.name)

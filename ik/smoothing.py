"""Jerk-limited streaming smoothing with ruckig: what the robot receives, every tick.

The IK's joint target may jump (a new clutch, a target clamped at the workspace edge);
ruckig turns each new target into a time-optimal motion under per-joint velocity,
acceleration and jerk limits, and stopping is jerk-limited too.
"""

from __future__ import annotations

import logging

import numpy as np
from ruckig import ControlInterface, InputParameter, OutputParameter, Result, Ruckig, RuckigError

log = logging.getLogger(__name__)


class JerkLimitedFilter:
    """Streaming ruckig: each new target becomes a jerk-limited motion from the current state."""

    def __init__(
        self, dt: float, max_velocity, max_acceleration, max_jerk, position=None, min_position=None, max_position=None
    ):
        self.dofs = len(np.atleast_1d(max_velocity))
        self._otg = Ruckig(self.dofs, dt)
        self._inp = InputParameter(self.dofs)
        self._out = OutputParameter(self.dofs)
        self._inp.max_velocity = list(np.atleast_1d(max_velocity).astype(float))
        self._inp.max_acceleration = list(np.atleast_1d(max_acceleration).astype(float))
        self._inp.max_jerk = list(np.atleast_1d(max_jerk).astype(float))
        self._lo = None if min_position is None else np.atleast_1d(min_position).astype(float)
        self._hi = None if max_position is None else np.atleast_1d(max_position).astype(float)
        self.reset(np.zeros(self.dofs) if position is None else position)

    @property
    def dt(self) -> float:
        return self._otg.delta_time

    @dt.setter
    def dt(self, dt: float) -> None:
        """The next ticks' step: a loop that ticks early on a new sample advances the motion
        by the time that really passed, never by a whole period."""
        self._otg.delta_time = float(dt)

    def reset(self, position) -> None:
        """Start at rest at `position` (no motion produced)."""
        p = list(np.atleast_1d(position).astype(float))
        self._inp.control_interface = ControlInterface.Position
        self._inp.current_position = p
        self._inp.current_velocity = [0.0] * self.dofs
        self._inp.current_acceleration = [0.0] * self.dofs
        self._inp.target_position = p
        self._inp.target_velocity = [0.0] * self.dofs
        self._inp.target_acceleration = [0.0] * self.dofs

    @property
    def position(self) -> np.ndarray:
        return np.array(self._inp.current_position)

    @property
    def velocity(self) -> np.ndarray:
        return np.array(self._inp.current_velocity)

    @property
    def acceleration(self) -> np.ndarray:
        return np.array(self._inp.current_acceleration)

    def update(self, target) -> np.ndarray:
        """Advance one tick toward `target` (reached at rest); returns the new position."""
        t = np.atleast_1d(target).astype(float)
        if self._lo is not None:
            t = np.clip(t, self._lo, self._hi)
        if np.all(np.isfinite(t)):
            self._inp.control_interface = ControlInterface.Position
            self._inp.target_position = list(t)
            self._inp.target_velocity = [0.0] * self.dofs
        try:
            result = self._otg.update(self._inp, self._out)
        except RuckigError:
            self._settle()
            return self.position
        if result not in (Result.Working, Result.Finished):
            # Ruckig could not plan (should not happen with valid limits): stop where we are.
            self._inp.target_position = list(self._inp.current_position)
            return self.position
        self._out.pass_to_input(self._inp)
        return self.position

    def stop(self) -> None:
        """Come to rest as fast as the limits allow, wherever that is (jerk-limited).

        Until the next `update` with a target, ticks continue the braking via `coast()`.
        """
        self._inp.control_interface = ControlInterface.Velocity
        self._inp.target_velocity = [0.0] * self.dofs
        self._inp.target_acceleration = [0.0] * self.dofs

    def coast(self) -> np.ndarray:
        """Advance one tick with no new target: hold the last one (or keep braking)."""
        try:
            result = self._otg.update(self._inp, self._out)
        except RuckigError:  # a numerical corner of the velocity interface: settle where we are
            self._settle()
            return self.position
        if result in (Result.Working, Result.Finished):
            self._out.pass_to_input(self._inp)
        return self.position

    def _settle(self) -> None:
        """Stop planning from the current motion: hold the current position (the last
        resort when ruckig cannot plan; the motion left is tiny by then)."""
        log.warning("ruckig could not plan; holding position")
        self._inp.control_interface = ControlInterface.Position
        self._inp.target_position = list(self._inp.current_position)
        self._inp.current_velocity = [0.0] * self.dofs
        self._inp.current_acceleration = [0.0] * self.dofs
        self._inp.target_velocity = [0.0] * self.dofs

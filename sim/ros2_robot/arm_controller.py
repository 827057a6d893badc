"""The sim's joint trajectory controller: what ros2_control's does with a trajectory on
its topic, so that the backend meets a controller's rules, not a lenient sim's.

A trajectory replaces the one running from now on. It is refused, and the arm holds
where it is, when its joint names are not the controller's joints, a point has the wrong
number of positions or one that is not finite, or a position outside a joint's range;
an empty trajectory stops the arm where it is. Between points the setpoint moves
linearly, each point reached at its `time_from_start`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Segment:
    """From `start` at `t0` through each (time, positions) of a trajectory."""

    t0: float
    start: np.ndarray
    points: tuple[tuple[float, np.ndarray], ...]


class TrajectoryController:
    """One arm's joints, their ranges, and the trajectory it follows."""

    def __init__(self, joints: tuple[str, ...], lower, upper, q0):
        self.joints = joints
        self.lower, self.upper = np.asarray(lower, float), np.asarray(upper, float)
        self._segment = Segment(0.0, np.asarray(q0, float), ())
        self.accepted = 0
        self.refused: dict[str, int] = {}

    def offer(self, names, points, now: float) -> str | None:
        """Take a trajectory (names, [(time_from_start s, positions)]); why it was refused, or None."""
        reason = self._check(list(names), points)
        if reason is not None:
            self.refused[reason] = self.refused.get(reason, 0) + 1
            return reason
        order = [list(names).index(j) for j in self.joints]
        here = self.setpoint(now)
        steps = tuple((now + max(float(t), 0.0), np.asarray(p, float)[order]) for t, p in points)
        self._segment = Segment(now, here, steps)
        self.accepted += 1
        return None

    def _check(self, names: list[str], points) -> str | None:
        if sorted(names) != sorted(self.joints):
            return f"joint names {names} are not the controller's {list(self.joints)}"
        for t, p in points:
            p = np.asarray(p, float)
            if p.shape != (len(self.joints),) or not np.all(np.isfinite(p)) or not np.isfinite(t):
                return "a point without one finite position per joint"
            order = [names.index(j) for j in self.joints]
            if np.any(p[order] < self.lower) or np.any(p[order] > self.upper):
                return "a point outside the joints' range"
        return None

    def setpoint(self, now: float) -> np.ndarray:
        """Where the arm is to be at `now`."""
        seg = self._segment
        t_prev, q_prev = seg.t0, seg.start
        for t, q in seg.points:
            if now < t:
                a = (now - t_prev) / (t - t_prev) if t > t_prev else 1.0
                return q_prev + (q - q_prev) * float(np.clip(a, 0.0, 1.0))
            t_prev, q_prev = t, q
        return q_prev.copy()

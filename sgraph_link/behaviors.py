"""The behaviors the autonomy executes in the sim: go to (a path follower over the
plan's places), open a door (Spot's door behavior, scripted), request teleoperation.

Each is ticked on the robot's clock and answers running, done or failed; none of
them blocks. A goTo that stops making progress fails, so the autonomy can move on.
"""

from __future__ import annotations

import math

import numpy as np

RUNNING, DONE, FAILED = "running", "done", "failed"


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


class GoTo:
    """Follows a planned path on the robot's clock and notices when the base stalls."""

    name = "goTo"

    def __init__(
        self,
        robot,
        waypoints,
        speed: float = 0.8,
        yaw_rate: float = 1.0,
        tolerance: float = 0.35,
        final_tolerance: float = 0.25,
        stall_time: float = 4.0,
        face=None,
    ):
        self.robot = robot
        self.waypoints = [tuple(map(float, w)) for w in waypoints]
        self.speed, self.max_yaw_rate = speed, yaw_rate
        self.tolerance, self.final_tolerance = tolerance, final_tolerance
        self.stall_time = stall_time
        self.face = face  # optional (x, y) to turn toward at the end
        self.i = 0
        self.failure = ""
        self._best = math.inf
        self._best_t = None
        self.travelled = 0.0
        self._last_xy = None

    def tick(self, now: float) -> str:
        st = self.robot.state()
        x, y, yaw = st.base_pose
        if self._last_xy is not None:
            self.travelled += math.hypot(x - self._last_xy[0], y - self._last_xy[1])
        self._last_xy = (x, y)
        if self.i >= len(self.waypoints):
            return self._turn_to_face(now, x, y, yaw)
        wx, wy = self.waypoints[self.i]
        d = math.hypot(wx - x, wy - y)
        last = self.i == len(self.waypoints) - 1
        if d <= (self.final_tolerance if last else self.tolerance):
            self.i += 1
            self._best, self._best_t = math.inf, None
            if self.i >= len(self.waypoints):
                self.robot.command_base(0.0, 0.0, 0.0, timeout=0.5)
                return self._turn_to_face(now, x, y, yaw)
            return RUNNING
        if self._best_t is None or d < self._best - 0.05:
            self._best, self._best_t = d, now
        elif now - self._best_t > self.stall_time:
            self.robot.stop_base()
            self.failure = (
                f"no progress for {self.stall_time:.0f} s at ({x:.2f}, {y:.2f}), "
                f"{d:.2f} m from waypoint {self.i + 1}/{len(self.waypoints)} ({wx:.2f}, {wy:.2f})"
            )
            return FAILED
        err = _wrap(math.atan2(wy - y, wx - x) - yaw)
        wz = float(np.clip(2.0 * err, -self.max_yaw_rate, self.max_yaw_rate))
        v = 0.0 if abs(err) > 0.5 else min(self.speed, 0.7 * d + 0.15) * math.cos(err)
        self.robot.command_base(v, 0.0, wz, timeout=0.5)
        return RUNNING

    def _turn_to_face(self, now, x, y, yaw) -> str:
        if self.face is None:
            return DONE
        err = _wrap(math.atan2(self.face[1] - y, self.face[0] - x) - yaw)
        if abs(err) < 0.08:
            self.robot.command_base(0.0, 0.0, 0.0, timeout=0.5)
            return DONE
        self.robot.command_base(0.0, 0.0, float(np.clip(2.0 * err, -self.max_yaw_rate, self.max_yaw_rate)), timeout=0.5)
        return RUNNING

    def cancel(self) -> None:
        self.robot.stop_base()


class OpenDoor:
    """Opens a door the robot stands at and waits until it has swung open: the robot's
    word for it (Spot's door feedback), and at least `duration` for the panel to swing."""

    name = "openDoor"

    def __init__(self, robot, door_id: str, position=None, duration: float = 2.5, timeout: float = 60.0):
        self.robot, self.door_id, self.position = robot, door_id, position
        self.duration, self.timeout = duration, timeout
        self._t0 = None
        self.failure = ""

    def tick(self, now: float) -> str:
        if self._t0 is None:
            self._t0 = now
            self.robot.stop_base()
            try:
                self.robot.open_door(self.door_id, self.position)
            except ValueError as e:
                self.failure = f"cannot open {self.door_id}: {e}"
                return FAILED
        progress = self.robot.door_progress(self.door_id)
        if progress.startswith("failed"):
            self.failure = f"{self.door_id}: {progress}"
            return FAILED
        if progress == "open" and now - self._t0 >= self.duration:
            return DONE
        if now - self._t0 > self.timeout:
            self.failure = f"{self.door_id} still not open after {self.timeout:.0f} s"
            return FAILED
        return RUNNING

    def cancel(self) -> None:
        pass


class RequestTeleop:
    """Asks for the operator and waits for the answer."""

    name = "requestTeleop"

    def __init__(self, ask):
        self.ask = ask  # callable: asks the operator (through the authority)
        self._asked = False

    def tick(self, now: float) -> str:
        if not self._asked:
            self._asked = True
            self.ask()
        return DONE

    def cancel(self) -> None:
        pass


class Sequence:
    """Behaviors one after the other; fails as soon as one fails."""

    def __init__(self, steps):
        self.steps = list(steps)
        self.i = 0

    @property
    def current(self):
        return self.steps[self.i] if self.i < len(self.steps) else None

    @property
    def failure(self) -> str:
        step = self.current
        return getattr(step, "failure", "") if step is not None else ""

    def tick(self, now: float) -> str:
        while self.i < len(self.steps):
            st = self.steps[self.i].tick(now)
            if st == RUNNING:
                return RUNNING
            if st == FAILED:
                return FAILED
            self.i += 1
        return DONE

    def cancel(self) -> None:
        if self.current is not None:
            self.current.cancel()

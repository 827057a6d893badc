"""The arm's control-loop API: controller samples in, smooth joint targets out, every tick.

feed() may be called from any thread at the headset's rate (latest wins); tick() is
called by the control loop at its fixed rate and never raises: a bad sample is
rejected with a reason and the arm holds.
"""

from __future__ import annotations

import logging
import math
import threading
from dataclasses import dataclass

import numpy as np

from ik.config import ArmConfig, load
from ik.retarget import ClutchRetargeter, ControllerSample, validate_sample
from ik.smoothing import JerkLimitedFilter
from ik.solver import ArmIK
from teleop_core.ratelog import RateLimitedLog

log = logging.getLogger(__name__)
rate_log = RateLimitedLog(log)
#: The trigger "takes" the gripper when its opening comes this close to the gripper's.
GRIPPER_PICKUP = 0.05
MIN_DT = 1e-4  # s: the shortest step a tick advances the motion by


@dataclass(frozen=True)
class ArmCommand:
    """One control tick's output for the robot: smoothed joint targets and gripper opening."""

    q: np.ndarray  # the arm's joint targets for the robot, already smoothed
    gripper: float  # opening 0 closed .. 1 open, smoothed
    engaged: bool
    clamp: str | None  # why the target was moved into the workspace, if it was


@dataclass(frozen=True)
class ArmIntent:
    """Where the arm is being taken, for a preview: the clutch's target, the IK's answer
    to it (joint limits applied) and the smoothed joints the robot was sent."""

    engaged: bool
    target: np.ndarray | None  # 4x4 tool target in the body frame (workspace-clamped), while engaged
    ik_q: np.ndarray  # the joints the IK gives for it: where the arm will stop
    command_q: np.ndarray  # the jerk-limited joints sent this tick
    clamp: str | None


class ArmTeleop:
    """Controller samples in, jerk-limited joint targets out: the arm's part of the control loop."""

    def __init__(self, config: ArmConfig | None = None, q0=None, gripper0: float = 0.0, sample_timeout: float = 0.3):
        self.config = config or load()
        cfg = self.config
        q0 = cfg.arm.stow if q0 is None else q0
        self.ik = ArmIK(cfg)
        lo = np.array([self.ik.robot.get_joint_limits(n)[0] for n in cfg.arm.joints])
        hi = np.array([self.ik.robot.get_joint_limits(n)[1] for n in cfg.arm.joints])
        self.joints = JerkLimitedFilter(
            cfg.dt, cfg.max_velocity, cfg.max_acceleration, cfg.max_jerk, position=q0, min_position=lo, max_position=hi
        )
        g = cfg.gripper
        self.gripper = JerkLimitedFilter(
            cfg.dt,
            g["max_velocity"],
            g["max_acceleration"],
            g["max_jerk"],
            position=[gripper0],
            min_position=[0.0],
            max_position=[1.0],
        )
        self.retarget = ClutchRetargeter(cfg.retarget, cfg.workspace)
        self.sample_timeout = sample_timeout
        self.max_hand_speed = float(cfg.retarget["max_hand_speed"])
        self._lock = threading.Lock()  # the newest sample, between feed() and tick()
        self._state = threading.RLock()  # the clutch and the filters, between tick() and hold()
        self._pending: ControllerSample | None = None
        self._last: ControllerSample | None = None
        self._gripper_target = float(gripper0)
        # Motion needs a fresh, deliberate input: after a start or any hold the grip must be
        # released before a press engages, and the trigger must come to the gripper's
        # opening before the gripper follows it.
        self.needs_release = True
        self._held_at = -math.inf  # the last hold, on the samples' clock
        self.gripper_follows = False
        self._last_desired: float | None = None
        self._target: np.ndarray | None = None
        self.rejected: dict[str, int] = {}
        self.ik.set_q(q0)
        q0 = np.asarray(q0, float)
        self.intent = ArmIntent(False, None, q0.copy(), q0.copy(), None)

    @property
    def newest_sample(self) -> ControllerSample | None:
        """The newest accepted controller sample (its `t` on the server's clock)."""
        with self._lock:
            return self._pending or self._last

    @property
    def gripper_target(self) -> float:
        """The opening the gripper is commanded to (0 closed .. 1 open)."""
        return self._gripper_target

    # -- input -----------------------------------------------------------------------
    def feed(self, sample: ControllerSample) -> str | None:
        """Offer a sample; returns why it was rejected, or None. Latest wins."""
        reason = validate_sample(sample)
        with self._lock:
            newest = self._pending or self._last
            if reason is None and newest is not None and sample.t <= newest.t:
                reason = "stale (older than the newest sample)"
            if reason is None and newest is not None and self.retarget.engaged:
                dt = sample.t - newest.t
                jump = np.linalg.norm(np.subtract(sample.position, newest.position))
                if jump > self.max_hand_speed * max(dt, 1e-3):
                    reason = "controller jumped faster than a hand moves (tracking glitch)"
            if reason is not None:
                self.rejected[reason] = self.rejected.get(reason, 0) + 1
                return reason
            self._pending = sample
        return None

    # -- control loop ----------------------------------------------------------------
    def tick(self, now: float | None = None, dt: float | None = None) -> ArmCommand:
        """One control tick; `now` on the samples' clock, for the staleness check. `dt`: the
        time since the previous tick where it is not the configured period (a loop that ticks
        at once on a new sample), so the motion keeps to its limits in real time."""
        step = self.config.dt if dt is None else min(max(dt, MIN_DT), self.config.dt)
        if step != self.joints.dt:
            self.joints.dt = self.gripper.dt = step
        with self._state:
            try:
                return self._tick(now)
            except Exception:  # never let the arm's loop die: hold instead
                rate_log.exception("tick", "arm tick failed; holding")
                self.hold()
                return ArmCommand(self.joints.coast(), float(self.gripper.coast()[0]), False, None)

    def _tick(self, now) -> ArmCommand:
        with self._lock:
            sample, self._pending = self._pending, None
            if sample is not None:
                self._last = sample
            current = self._last
        timed_out = current is None or (now is not None and now - current.t > self.sample_timeout)
        if current is not None and not current.grip and (not timed_out or current.t > self._held_at):
            # Released: from a timely sample, or a late one made after the last hold.
            self.needs_release = False
        if timed_out or not current.grip or self.needs_release:
            if self.retarget.engaged:
                self._release()
            q = self.joints.coast()
            goal = self.joints.position  # braking: it stops about where it is
        else:
            if not self.retarget.engaged:
                # Engaging: the target is where the tool is, so the arm holds exactly.
                self._engage(current)
                self._target = self.retarget.target(current)
                goal = self.joints.position
                q = self.joints.update(goal)
            else:
                if sample is not None:
                    self._target = self.retarget.target(current)
                # The IK keeps converging toward the latest target between samples.
                goal = self.ik.step(self._target)
                q = self.joints.update(goal)
        if current is not None and not timed_out:
            self._follow_trigger(1.0 - float(np.clip(current.trigger, 0.0, 1.0)))
        grip = float(self.gripper.update([self._gripper_target])[0])
        engaged = self.retarget.engaged
        clamp = self.retarget.last_clamp if engaged else None
        target = None if not engaged or self._target is None else self._target.copy()
        self.intent = ArmIntent(engaged, target, np.array(goal, float), np.array(q, float), clamp)
        return ArmCommand(q, grip, engaged, clamp)

    def _follow_trigger(self, desired: float) -> None:
        """The gripper keeps its opening until the trigger comes to it (or crosses it);
        from then on it follows the trigger."""
        if not self.gripper_follows:
            target, last = self._gripper_target, self._last_desired
            crossed = last is not None and (last - target) * (desired - target) <= 0
            self.gripper_follows = abs(desired - target) <= GRIPPER_PICKUP or crossed
            self._last_desired = desired
        if self.gripper_follows:
            self._gripper_target = desired

    def _engage(self, s: ControllerSample) -> None:
        q = self.joints.position
        self.ik.set_q(q)
        self.retarget.engage(s, self.ik.tool_pose())

    def _release(self) -> None:
        self.retarget.release()
        self._target = None
        self.joints.stop()  # freeze where the arm is, braking within the jerk limit

    def hold(self, now: float | None = None) -> None:
        """Disengage and bring the arm to rest where it is (operator lost, authority change);
        from here a press engages only after the grip was seen released. `now` (the
        samples' clock) lets a release shown by a sample made after it count even when
        that sample came too late to steer by; without it only a timely sample counts."""
        self._let_go(hold=True, now=now)

    def release_seen(self, t: float) -> None:
        """A sample too late to steer by showed the grip released at `t` (the samples'
        clock): after the last hold, the operator did let go, so the next press is fresh."""
        with self._state:
            if t > self._held_at:
                self.needs_release = False

    def pause(self) -> None:
        """Brake and let go of the clutch without asking for a new press: while the video
        is stale or the server too busy to read. A grip still held re-engages where the
        hand is then, so the hand's motion meanwhile is dropped, never caught up; the
        gripper goes on following the trigger."""
        self._let_go(hold=False)

    def _let_go(self, hold: bool, now: float | None = None) -> None:
        """Forget the newest sample, release the clutch, brake. After a hold a press must
        follow a release, and the gripper keeps its opening until the trigger comes to it."""
        with self._lock:
            self._pending = None
            self._last = None
        with self._state:
            if hold:
                self.needs_release = True
                self._held_at = math.inf if now is None else now
                self.gripper_follows = False
                self._last_desired = None
            if self.retarget.engaged:
                self.retarget.release()
            self._target = None
            self.joints.stop()

    def follow_measured(self, q, tol: float = 0.05) -> bool:
        """While the clutch is out: if the arm is not where the smoother holds it (a robot
        that started elsewhere, a reconnect, someone else moved it), take where it is as
        the start, at rest, so that neither holding nor the next engage drives it back."""
        q = np.asarray(q, dtype=float)
        with self._state:
            if self.retarget.engaged or q.shape != (self.config.arm.dof,) or not np.all(np.isfinite(q)):
                return False
            if np.abs(q - self.joints.position).max() <= tol:
                return False
            self.joints.reset(q)
            self.ik.set_q(q)
            return True

    def reset(self, q, gripper: float | None = None) -> None:
        """Take the robot's measured state as the start, at rest (after a handover)."""
        with self._state:
            self.hold()
            self.joints.reset(q)
            self.ik.set_q(q)
            if gripper is not None:
                self.gripper.reset([gripper])
                self._gripper_target = float(gripper)

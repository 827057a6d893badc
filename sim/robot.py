"""The simulated Spot with arm: the `Robot` backend on MuJoCo in real time.

Physics runs on its own thread at 500 Hz (its stereo camera, `sim.camera`, renders
this robot's state on another). Every call is thread-safe: commands are latched under
one lock and applied at the next physics step; state reads are copies.
"""

from __future__ import annotations

import collections
import logging
import math
import threading
import time
from dataclasses import dataclass

import mujoco
import numpy as np

from sim.arm_channel import SimArmInbox
from sim.base_controller import BaseController, BaseLimits
from sim.lab import ROBOT_START, LabObject
from sim.model import BASE_JOINTS, CameraRigConfig, SimModel, build, initial_state
from teleop_core.realtime import RealTimeLoop
from teleop_hardware import description as desc
from teleop_hardware.arm_channel import ArmChannelSpec
from teleop_hardware.robot import ArmTiming, Robot, RobotState

log = logging.getLogger(__name__)

#: The arm's own joint speed limits (rad/s, a little above the teleop's), as Spot's arm
#: controller has: when physics falls behind the wall clock, a target that ran ahead is
#: followed at these speeds in sim time, never jumped to (a jump knocks a bottle away).
ARM_SERVO_MAX_VELOCITY = np.array([1.8, 1.8, 2.4, 3.0, 3.0, 3.6])
#: Seconds without a physics step after which the robot reports a fault.
PHYSICS_SILENCE = 2.0
#: A base target this far from the measured pose means something blocks the base.
BASE_STALL_DISTANCE = 0.15


@dataclass(frozen=True)
class SimRobotConfig:
    """How `teleop serve --robot sim` starts the simulated Spot."""

    base_pose: tuple = ROBOT_START  # x, y, yaw in the lab
    arm: str = "ready"  # the named arm pose it starts in: ready or stow
    with_lab: bool = True


class SimRobot(Robot):
    """The MuJoCo Spot with arm in the mock drug lab, in real time."""

    Config = SimRobotConfig

    def __init__(
        self,
        rig: CameraRigConfig = CameraRigConfig(),
        base_pose=ROBOT_START,
        arm_q=desc.ARM_STOW,
        limits: BaseLimits = BaseLimits(),
        with_lab: bool = True,
        keep_periods: int = 0,
    ):
        self.sim: SimModel = build(rig, with_lab=with_lab)
        self.model = self.sim.model
        self.data = mujoco.MjData(self.model)
        initial_state(self.sim, self.data, base_pose=base_pose, arm_q=arm_q)
        self.lock = threading.RLock()
        self.base = BaseController(pose=base_pose, limits=limits)
        self._arm_target = np.array(arm_q, dtype=float)
        self._gripper_target = 0.0
        m = self.model
        self._arm_qadr = np.array([m.jnt_qposadr[m.joint(j).id] for j in desc.ARM_JOINTS])
        self._arm_dofadr = np.array([m.jnt_dofadr[m.joint(j).id] for j in desc.ARM_JOINTS])
        self._arm_act = np.array([m.actuator(f"{j}_pos").id for j in desc.ARM_JOINTS])
        self._grip_qadr = m.jnt_qposadr[m.joint(desc.GRIPPER_JOINT).id]
        self._grip_act = m.actuator(f"{desc.GRIPPER_JOINT}_pos").id
        self._base_qadr = np.array([m.jnt_qposadr[m.joint(j).id] for j in BASE_JOINTS])
        self._base_pos_act = np.array([m.actuator(f"{j}_pos").id for j in BASE_JOINTS])
        self._base_vel_act = np.array([m.actuator(f"{j}_vel").id for j in BASE_JOINTS])
        self._arm_range = m.jnt_range[[m.joint(j).id for j in desc.ARM_JOINTS]].copy()
        self.base_stalls = 0
        self._physics = RealTimeLoop(self._physics_tick, m.opt.timestep, "sim-physics", keep_periods=keep_periods)
        self._perception = None
        # Latency bookkeeping: when each arm command reached the actuators, when the arm set off.
        self.arm_applied: collections.deque = collections.deque(maxlen=20000)  # (called, in the actuators) wall
        self.arm_onsets: collections.deque = collections.deque(maxlen=1000)  # wall times the arm began to move
        self._arm_still_since: float | None = None
        self._arm_moving = False
        self._inbox: SimArmInbox | None = None  # the control process's commands, once it asks

    @classmethod
    def from_config(cls, config: SimRobotConfig) -> SimRobot:
        arm = {"ready": desc.ARM_READY, "stow": desc.ARM_STOW}
        if config.arm not in arm:
            raise ValueError(f"arm pose must be one of {', '.join(arm)}, got {config.arm!r}")
        return cls(base_pose=tuple(config.base_pose), arm_q=arm[config.arm], with_lab=config.with_lab)

    # -- lifecycle -------------------------------------------------------------------
    def start(self) -> None:
        self._physics.start()

    def stop(self) -> None:
        self._physics.stop()
        self.base.stop()

    def close(self) -> None:
        self.stop()
        if self._inbox is not None:
            self._inbox.close()
            self._inbox = None

    def arm_channel(self) -> ArmChannelSpec | None:
        """The control process's way to this arm: an inbox in shared memory the physics
        step reads (`sim.arm_channel`), made on the first ask."""
        with self.lock:
            if self._inbox is None:
                self._inbox = SimArmInbox()
            return ArmChannelSpec("sim.arm_channel:SimArmChannel", {"name": self._inbox.name})

    @property
    def physics_stats(self):
        return self._physics.stats

    # -- commands --------------------------------------------------------------------
    def command_base(self, v_x, v_y, yaw_rate, timeout=None) -> None:
        self.base.command(v_x, v_y, yaw_rate, now=self.data.time, timeout=timeout)

    def stop_base(self) -> None:
        self.base.stop()

    def command_arm(self, q) -> None:
        q = np.asarray(q, dtype=float)
        if q.shape != (6,) or not np.all(np.isfinite(q)):
            raise ValueError(f"arm target must be 6 finite joint angles, got {q!r}")
        with self.lock:
            self._arm_target = np.clip(q, self._arm_range[:, 0], self._arm_range[:, 1])
            self.data.ctrl[self._arm_act] = self._arm_step()  # the actuators have it now
            self.arm_applied.append((time.time(), time.time()))

    def command_gripper(self, opening) -> None:
        opening = float(opening)
        if not math.isfinite(opening):
            raise ValueError(f"gripper opening must be finite, got {opening}")
        with self.lock:
            self._gripper_target = desc.gripper_angle(opening)

    def perceive(self):
        if self._perception is None:
            from sim.perception import SimPerception

            self._perception = SimPerception(self)
        return self._perception.perceive()

    def open_door(self, door_id: str, position=None) -> None:
        from sim.lab import DOOR_OPEN_ANGLE

        self.set_door(door_id, DOOR_OPEN_ANGLE[door_id])

    def door_centre(self, door_id: str) -> np.ndarray:
        """The middle of a door's opening (its panel's closed place), where perception sees it."""
        m = self.model
        body = m.body(door_id).id
        panel = next(g for g in range(m.ngeom) if m.geom_bodyid[g] == body)
        with self.lock:
            hinge = self.data.xpos[body].copy()
        return np.array([hinge[0] + m.geom_pos[panel][0], hinge[1] + m.geom_pos[panel][1], 1.0])

    def door_angle(self, door_id: str) -> float:
        """A door's hinge angle now (0: closed)."""
        with self.lock:
            return float(self.data.qpos[self.model.jnt_qposadr[self.model.joint(f"{door_id}_hinge").id]])

    def set_door(self, name: str, angle: float) -> None:
        """Drive a lab door's hinge to `angle` (0 = closed)."""
        with self.lock:
            self.data.ctrl[self.model.actuator(f"{name}_motor").id] = angle

    # -- state -----------------------------------------------------------------------
    def state(self) -> RobotState:
        with self.lock:
            d = self.data
            pose = d.qpos[self._base_qadr].copy()
            return RobotState(
                time=float(d.time),
                base_pose=pose,
                base_height=float(d.xpos[1][2]),
                base_velocity=self.base.velocity.copy(),
                arm_q=d.qpos[self._arm_qadr].copy(),
                arm_dq=d.qvel[self._arm_dofadr].copy(),
                gripper_opening=desc.gripper_opening(d.qpos[self._grip_qadr]),
            )

    @property
    def objects(self) -> list[LabObject]:
        return list(self.sim.objects)

    def body_position(self, body: str) -> np.ndarray:
        with self.lock:
            return self.data.body(body).xpos.copy()

    def tool_position(self) -> np.ndarray:
        return self.body_position(desc.TOOL_FRAME)

    def place_object(self, body: str, pos, quat=(1, 0, 0, 0)) -> None:
        """Move a free object (a bottle) to a world pose, at rest."""
        with self.lock:
            m = self.model
            j = m.body(body).jntadr[0]
            qa, da = m.jnt_qposadr[j], m.jnt_dofadr[j]
            self.data.qpos[qa : qa + 3] = pos
            self.data.qpos[qa + 3 : qa + 7] = quat
            self.data.qvel[da : da + 6] = 0
            mujoco.mj_forward(m, self.data)

    # -- physics ---------------------------------------------------------------------
    def step(self, n: int = 1) -> None:
        """Advance physics by n steps on the caller's thread (tests, offline runs)."""
        if self._physics.running:
            raise RuntimeError("the physics thread is running; step() is for offline use")
        for _ in range(n):
            self._physics_tick()

    def run_for(self, seconds: float) -> None:
        self.step(int(round(seconds / self.model.opt.timestep)))

    def _physics_tick(self) -> None:
        m, d = self.model, self.data
        with self.lock:
            now, dt = d.time, m.opt.timestep
            measured = d.qpos[self._base_qadr]
            target = self.base.step(now, dt)
            if np.hypot(*(target[:2] - measured[:2])) > BASE_STALL_DISTANCE or abs(target[2] - measured[2]) > 0.3:
                self.base_stalls += 1
                self.base.hold_at(measured)
                self.base.velocity[:] = 0.0
                target = self.base.pose
            vx, vy, wz = self.base.velocity
            yaw = measured[2]
            c, s = math.cos(yaw), math.sin(yaw)
            d.ctrl[self._base_pos_act] = target
            d.ctrl[self._base_vel_act] = (c * vx - s * vy, s * vx + c * vy, wz)
            if self._inbox is not None:
                self._take_inbox()
            d.ctrl[self._arm_act] = self._arm_step()
            d.ctrl[self._grip_act] = self._gripper_target
            mujoco.mj_step(m, d)
            self._watch_arm_motion(d.qvel[self._arm_dofadr])

    def _take_inbox(self) -> None:
        """A new command from the control process: the arm's target from this step on (the
        caller holds the lock)."""
        got = self._inbox.take() if self._inbox is not None else None
        if got is not None:
            q, opening = got
            self._arm_target = np.clip(q, self._arm_range[:, 0], self._arm_range[:, 1])
            self._gripper_target = desc.gripper_angle(min(1.0, max(0.0, opening)))
            now = time.time()
            self.arm_applied.append((now, now))

    def _arm_step(self) -> np.ndarray:
        """The arm servos' set-point one physics step nearer the target, within the arm's
        own speed limits (the caller holds the lock)."""
        now = self.data.ctrl[self._arm_act]
        limit = ARM_SERVO_MAX_VELOCITY * self.model.opt.timestep
        return now + np.clip(self._arm_target - now, -limit, limit)

    def _watch_arm_motion(self, dq) -> None:
        """Record when the arm sets off after resting 0.2 s (motion-to-photon's start)."""
        speed = float(np.abs(dq).max())
        now = time.time()
        if speed < 0.01:
            if self._arm_still_since is None:
                self._arm_still_since = now
            if now - self._arm_still_since > 0.2:
                self._arm_moving = False
        else:
            self._arm_still_since = None
            if speed > 0.05 and not self._arm_moving:
                self._arm_moving = True
                self.arm_onsets.append(now)

    def fault(self) -> str | None:
        last = self._physics.last_tick
        if not self._physics.running:
            return "the physics loop is not running"
        if last is not None and time.monotonic() - last > PHYSICS_SILENCE:
            return f"no physics step for {time.monotonic() - last:.1f} s"
        return None

    def arm_timing(self) -> ArmTiming:
        return ArmTiming(list(self.arm_applied), list(self.arm_onsets))

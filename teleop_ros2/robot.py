"""Any ROS 2 robot as a robot backend: DDS on the wire (teleop_dds), no ROS installed.

The control loop calls this backend at 500 Hz and must never wait on the network: a
command only replaces the newest wish, and one I/O thread sends it (a new base velocity
at once and the same again at the command rate while it lasts, then zero once it ends,
so that a robot without a timeout of its own stops too; a new arm target as a one-point joint
trajectory when it comes, at most 100 Hz; the gripper on change) and reads the robot's
odometry and joint states. A robot silent for `state_timeout` is a fault: the server
holds, and the fault clears by itself when the robot speaks again (its participant
back on the network), the operator gripping afresh.
"""

from __future__ import annotations

import logging
import threading
import time
import xml.etree.ElementTree as ET
from typing import Any

import numpy as np

from teleop_core.ratelog import RateLimitedLog
from teleop_hardware.arm import ArmModel, arm_from_urdf, spot_arm
from teleop_hardware.arm_channel import ArmChannelSpec
from teleop_hardware.robot import (
    Capabilities,
    LocalGrid,
    PerceptionEvent,
    Robot,
    RobotState,
    arm_target_changed,
    checked_arm_target,
    checked_opening,
)
from teleop_ros2.arm_channel import Ros2ArmChannel, gripper_command, trajectory
from teleop_ros2.config import Ros2Config

log = logging.getLogger(__name__)
rate_log = RateLimitedLog(log)

ARM_RATE_HZ = 100.0
BASE_CHANGED = 1e-3  # m/s or rad/s: a velocity this close to the last one is the same wish
DESCRIPTION_WAIT = 3.0  # s at start for the robot's URDF and first joint states, where an arm needs them
#: The arm counts as not following its trajectories (its controller refused them, or it is
#: blocked) once it has stayed this far (rad) from the target sent for this long (s).
FOLLOW_TOLERANCE, FOLLOW_TIMEOUT = 0.3, 1.5
ZERO_REPEATS = 3  # a stopped base is told zero this many times (a sample may be lost)


class Ros2Robot(Robot):
    """A robot that speaks ROS 2: `cmd_vel`, `odom`, `joint_states`, a joint trajectory
    controller, a forward-command gripper, its URDF on `robot_description`."""

    Config = Ros2Config

    def __init__(self, config: Ros2Config):
        self.config = config
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._base: tuple[float, float, float, float] | None = None  # v_x, v_y, yaw rate, until (monotonic)
        self._zeros_owed = 0
        self._arm_q: np.ndarray | None = None
        self._arm_sent: np.ndarray | None = None  # the arm's newest target sent, by us or the control process
        self._arm_ours: np.ndarray | None = None  # the newest this backend sent itself
        self._base_sent: np.ndarray | None = None
        self._gripper: float | None = None
        self._gripper_sent: float | None = None
        n = len(config.arm_joints) or 6
        self._state = RobotState(0.0, np.zeros(3), 0.0, np.zeros(3), np.zeros(n), np.zeros(n), 0.0)
        self._heard = {"odom": -float("inf"), "joint_states": -float("inf")}
        self._started_at = -float("inf")
        self.description: str | None = None  # the robot's URDF, once read
        self._arm: ArmModel | None = None  # built from it at start
        self._off_since: float | None = None  # since when the arm has been away from its target
        self.node: Any = None
        self.sent = {"cmd_vel": 0, "trajectories": 0, "gripper": 0}

    @classmethod
    def from_config(cls, config: Ros2Config) -> Ros2Robot:
        return cls(Ros2Config.load(config))

    def capabilities(self) -> Capabilities:
        arm = bool(self.config.arm_joints)
        return Capabilities(arm=arm, gripper=arm and bool(self.config.gripper_command), doors=False)

    def arm_model(self) -> ArmModel | None:
        """The arm from the robot's URDF (read at start), or the Spot's for a Spot behind a driver."""
        if not self.config.arm_joints:
            return None
        if self.config.arm_ik == "spot":
            return spot_arm()
        self._connect()
        assert self._arm is not None  # read at connect, or it raised
        return self._arm

    def arm_channel(self) -> ArmChannelSpec | None:
        """The arm through a DDS participant of the other process's own (the control process)."""
        if not self.capabilities().arm:
            return None
        return ArmChannelSpec("teleop_ros2.arm_channel:Ros2ArmChannel", Ros2ArmChannel.options(self.config))

    def arm_commanded_elsewhere(self, q: np.ndarray) -> None:
        """What the control process sent: the arm is checked against it as against our own."""
        self._arm_sent = np.asarray(q, float).copy()

    # -- lifecycle -------------------------------------------------------------------
    def start(self) -> None:
        self._connect()
        self._thread = threading.Thread(target=self._run, name="ros2-robot", daemon=True)
        self._thread.start()

    def _connect(self) -> None:
        """Join the robot's domain and read its URDF and where its arm is, once: at start,
        or before it where the arm's model is asked for first (the control loop's arm
        starts from it)."""
        if self.node is not None:
            return
        from teleop_dds import messages as m
        from teleop_dds.domain import LATCHED, RELIABLE, SENSOR_DATA, DdsSettings, Node

        c = self.config
        self.node = node = Node(DdsSettings(c.domain_id, c.loopback))
        self._cmd_vel = node.writer(c.cmd_vel, m.TwistStamped if c.twist_stamped else m.Twist, RELIABLE)
        self._trajectory = node.writer(c.arm_trajectory, m.JointTrajectory, RELIABLE) if c.arm_joints else None
        self._gripper_writer = node.writer(c.gripper_command, m.Float64MultiArray) if c.gripper_command else None
        # Best-effort readers match a robot's reliable and best-effort writers alike.
        self._odom = node.reader(c.odom, m.Odometry, SENSOR_DATA)
        self._joints = node.reader(c.joint_states, m.JointState, SENSOR_DATA)
        self._description = node.reader(c.robot_description, m.String, LATCHED)
        self._started_at = time.monotonic()
        if c.arm_joints:
            self._arm = self._arm_from(self._wait_description())
            self._wait_joint_states()

    def stop(self) -> None:
        self.stop_base()
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=2)
            self._thread = None
        if self.node is not None:
            self._send_base(0.0, 0.0, 0.0)  # the last word: stand still

    # -- commands --------------------------------------------------------------------
    def command_base(self, v_x: float, v_y: float, yaw_rate: float, timeout: float | None = None) -> None:
        v = np.array([v_x, v_y, yaw_rate], dtype=float)
        if not np.all(np.isfinite(v)):
            raise ValueError(f"base command must be finite, got {v!r}")
        with self._lock:
            changed = self._base is None or np.abs(v - np.array(self._base[:3])).max() > BASE_CHANGED
            self._base = (*v.tolist(), time.monotonic() + (0.6 if timeout is None else timeout))
        if changed:  # a new velocity goes at once; the same one again at the command rate
            self._wake.set()

    def stop_base(self) -> None:
        with self._lock:
            self._base, self._zeros_owed = None, ZERO_REPEATS
        self._wake.set()

    def command_arm(self, q) -> None:
        if not self.capabilities().arm:
            raise ValueError("this robot has no arm: it takes no arm command")
        q = checked_arm_target(q, len(self.config.arm_joints))
        with self._lock:
            changed = arm_target_changed(q, self._arm_q)
            self._arm_q = q.copy()
        if changed:
            self._wake.set()

    def command_gripper(self, opening: float) -> None:
        opening = checked_opening(opening)
        with self._lock:
            self._gripper = opening
        self._wake.set()

    def state(self) -> RobotState:
        return self._state

    def perceive(self) -> PerceptionEvent:
        """Perception comes from the robot's own stack (the external S-graph system)."""
        s = self._state
        grid = LocalGrid(float(s.base_pose[0]), float(s.base_pose[1]), 0.1, np.full((1, 1), -1, np.int8))
        return PerceptionEvent(s.time, s.base_pose.copy(), [], grid)

    def open_door(self, door_id: str, position=None) -> None:
        raise ValueError("this robot has no door behaviour")

    def door_progress(self, door_id: str) -> str:
        return "failed: this robot has no door behaviour"

    def heard_at(self, what: str) -> float:
        """When the robot was last heard on `odom` or `joint_states` (monotonic; -inf: never)."""
        return self._heard[what]

    def fault(self) -> str | None:
        """The robot silent (its participant gone, or never heard): the server holds."""
        now = time.monotonic()
        if self.node is None:
            return "not started"
        wanted = ["odom"] + (["joint_states"] if self.config.arm_joints else [])
        for what in wanted:
            age = now - self._heard[what]
            if age > self.config.state_timeout:
                topic = getattr(self.config, what)
                if self._heard[what] == -float("inf"):
                    return f"waiting for the robot's {what} on {topic}"
                return f"the robot is silent: no {what} on {topic} for {age:.1f} s"
        return self._follow_fault(now) if self.config.arm_joints else None

    # -- the I/O thread ----------------------------------------------------------------
    def _run(self) -> None:
        period, arm_period = 1.0 / self.config.command_rate_hz, 1.0 / ARM_RATE_HZ
        last_base = -float("inf")
        while not self._stop.is_set():
            self._wake.wait(min(period, 0.02))
            self._wake.clear()
            try:
                self._read()
                now = time.monotonic()
                with self._lock:
                    base, zeros, arm, grip = self._base, self._zeros_owed, self._arm_q, self._gripper
                if base is not None and base[3] <= now:
                    with self._lock:  # the command ran out: stop, as the robot's own timeout would
                        self._base, self._zeros_owed = None, ZERO_REPEATS
                    base, zeros = None, ZERO_REPEATS
                sent = False
                if base is not None:
                    v = np.array(base[:3])
                    new = self._base_sent is None or np.abs(v - self._base_sent).max() > BASE_CHANGED
                    if new or now - last_base >= period:  # a new velocity at once, the same again each period
                        self._send_base(*base[:3])
                        last_base, self._base_sent, sent = now, v, True
                elif zeros:
                    moving = self._base_sent is not None and np.abs(self._base_sent).max() > BASE_CHANGED
                    if moving or now - last_base >= period:  # the first zero at once
                        self._send_base(0.0, 0.0, 0.0)
                        last_base, self._base_sent, sent = now, np.zeros(3), True
                        with self._lock:
                            self._zeros_owed = max(0, self._zeros_owed - 1)
                if arm is not None and arm_target_changed(arm, self._arm_ours):
                    self._send_arm(arm)
                    sent = True
                if sent:
                    self._stop.wait(arm_period)  # what comes next after the cap (100 Hz), coalesced
                if grip is not None and grip != self._gripper_sent:
                    self._send_gripper(grip)
            except Exception as e:  # a DDS error is the link's, never the server's: hold
                rate_log.warning("ros2-io", "ROS 2 robot: %s", e)

    def _send_base(self, v_x: float, v_y: float, yaw_rate: float) -> None:
        from teleop_dds import messages as m

        twist = m.Twist(m.Vector3(v_x, v_y, 0.0), m.Vector3(0.0, 0.0, yaw_rate))
        if self.config.twist_stamped:
            self._cmd_vel.write(m.TwistStamped(m.Header(m.Time.of(time.time()), "base_link"), twist))
        else:
            self._cmd_vel.write(twist)
        self.sent["cmd_vel"] += 1

    def _send_arm(self, q: np.ndarray) -> None:
        assert self._trajectory is not None  # an arm is configured
        self._trajectory.write(trajectory(self.config, q))
        self._arm_sent = self._arm_ours = q
        self.sent["trajectories"] += 1

    def _send_gripper(self, opening: float) -> None:
        if self._gripper_writer is not None:
            self._gripper_writer.write(gripper_command(self.config, opening))
            self.sent["gripper"] += 1
        self._gripper_sent = opening

    def _read(self) -> None:
        from teleop_dds.messages import JointState, Odometry, yaw_of

        s = self._state
        pose, vel, t = s.base_pose, s.base_velocity, s.time
        for odom in self._odom.take(16):
            if not isinstance(odom, Odometry):
                continue  # a writer's coming or going (the robot's participant gone), not a state
            p, tw = odom.pose.pose, odom.twist.twist
            pose = np.array([p.position.x, p.position.y, yaw_of(p.orientation)])
            vel = np.array([tw.linear.x, tw.linear.y, tw.angular.z])
            t = odom.header.stamp.seconds()
            self._heard["odom"] = time.monotonic()
        q, dq, grip = s.arm_q, s.arm_dq, s.gripper_opening
        for js in self._joints.take(16):
            if not isinstance(js, JointState):
                continue
            q, dq = self._joints_from(js, q, dq)
            grip = self._opening_from(js, grip)
            self._heard["joint_states"] = time.monotonic()
        self._state = RobotState(t, pose, 0.0, vel, q, dq, grip)
        sent = self._arm_sent
        if sent is None or float(np.abs(q - sent).max()) <= FOLLOW_TOLERANCE:
            self._off_since = None
        elif self._off_since is None:
            self._off_since = time.monotonic()

    def _opening_from(self, js, opening: float) -> float:
        c = self.config
        if not c.gripper_joint or c.gripper_joint not in js.name or c.gripper_open == c.gripper_closed:
            return opening
        i = list(js.name).index(c.gripper_joint)
        if i >= len(js.position) or not np.isfinite(js.position[i]):
            return opening
        return float(np.clip((js.position[i] - c.gripper_closed) / (c.gripper_open - c.gripper_closed), 0.0, 1.0))

    def _joints_from(self, js, q: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The arm's joints from one JointState (which may carry only some joints)."""
        q, dq = q.copy(), dq.copy()
        index = {name: i for i, name in enumerate(js.name)}
        for k, joint in enumerate(self.config.arm_joints):
            i = index.get(joint)
            if i is not None and i < len(js.position) and np.isfinite(js.position[i]):
                q[k] = js.position[i]
                if i < len(js.velocity) and np.isfinite(js.velocity[i]):
                    dq[k] = js.velocity[i]
        return q, dq

    def _wait_description(self) -> str:
        deadline = time.monotonic() + DESCRIPTION_WAIT
        while time.monotonic() < deadline:
            for sample in self._description.take(1):
                if not hasattr(sample, "data"):
                    continue
                self.description = sample.data
                return sample.data
            time.sleep(0.05)
        raise ValueError(
            f"no URDF on {self.config.robot_description} within {DESCRIPTION_WAIT:.0f} s: the arm's joints "
            "and limits come from it (is the robot's robot_state_publisher running, on this domain?)"
        )

    def _wait_joint_states(self) -> None:
        """The arm's measured joints before any command: the control loop starts from them,
        never from a guess the arm would be driven to."""
        deadline = time.monotonic() + DESCRIPTION_WAIT
        while time.monotonic() < deadline:
            self._read()
            if self._heard["joint_states"] > -float("inf"):
                return
            time.sleep(0.02)
        raise ValueError(
            f"no joint states on {self.config.joint_states} within {DESCRIPTION_WAIT:.0f} s: the arm starts "
            "from where it is (is the robot's joint_state_broadcaster running, on this domain?)"
        )

    def _arm_from(self, urdf: str) -> ArmModel:
        """The arm's chain, ranges and speeds from the URDF: a clear error at start for one
        that does not parse or has no chain to the tool, never a stray arm."""
        c = self.config
        try:
            ET.fromstring(urdf)
        except ET.ParseError as e:
            raise ValueError(f"the robot's URDF on {c.robot_description} does not parse: {e}") from e
        if c.arm_ik == "spot":
            joints = {j.get("name") for j in ET.fromstring(urdf).iter("joint")}
            missing = [j for j in c.arm_joints if j not in joints]
            if missing:
                raise ValueError(
                    f"the robot's URDF has no joint {', '.join(missing)} (arm_joints in its configuration)"
                )
            return spot_arm()
        keepout = (c.arm_keepout[:3], c.arm_keepout[3:]) if c.arm_keepout else None
        try:
            return arm_from_urdf(
                urdf,
                c.arm_joints,
                c.arm_tool_frame,
                c.arm_body_frame,
                floor_z=None if np.isnan(c.arm_floor_z) else c.arm_floor_z,
                keepout=keepout,
                stow=c.arm_stow or None,
                ready=c.arm_ready or None,
                name="ros2_arm",
            )
        except ValueError as e:
            raise ValueError(f"the robot's URDF on {c.robot_description}: {e} (arm_joints in its configuration)") from e

    def _follow_fault(self, now: float) -> str | None:
        """The arm away from the target it was sent for FOLLOW_TIMEOUT: its controller
        refused the trajectories (a range or a name it does not take) or it is blocked."""
        sent = self._arm_sent
        if sent is None or self._off_since is None or now - self._off_since < FOLLOW_TIMEOUT:
            return None
        off = float(np.abs(self._state.arm_q - sent).max())
        return f"the arm does not follow its trajectories on {self.config.arm_trajectory} ({off:.2f} rad away)"

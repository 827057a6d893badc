"""The wheeled base speaking ROS 2 as a real one does: `cmd_vel` in (with the robot's
own timeout: it stops when commands stop, whoever sent them), `odom`, `tf` and
`joint_states` out at 50 Hz, its URDF latched on `robot_description`.
"""

from __future__ import annotations

import collections
import math
import threading

import mujoco
import numpy as np

from sim.ros2_robot.model import PLANAR, TRACK, WHEEL_RADIUS, WHEELS, BaseLimits, build, urdf
from teleop_core.clock import SYSTEM_CLOCK, Clock
from teleop_core.realtime import RealTimeLoop
from teleop_dds import messages as m
from teleop_dds.domain import LATCHED, RELIABLE, DdsSettings, Node

PUBLISH_EVERY = 4  # physics steps (200 Hz) between state messages: 50 Hz


class WheeledBaseSim:
    """The MuJoCo wheeled base on a DDS domain, in real time."""

    def __init__(
        self,
        settings: DdsSettings,
        limits: BaseLimits = BaseLimits(),
        cmd_timeout: float = 0.5,
        start_pose=(0.0, 0.0, 0.0),
        clock: Clock = SYSTEM_CLOCK,
    ):
        self.settings, self.limits, self.cmd_timeout, self.clock = settings, limits, cmd_timeout, clock
        self.model = build()
        self.data = mujoco.MjData(self.model)
        for name, v in zip(PLANAR, start_pose):
            self.data.qpos[self.model.jnt_qposadr[self.model.joint(name).id]] = v
        self._cmd = (0.0, 0.0)
        self._cmd_at = -math.inf
        self._velocity = np.zeros(2)  # v_x, yaw rate as executed
        self._steps = 0
        # (wall, v_x, yaw rate, monotonic: the same clock as the server's on one machine)
        self.received: collections.deque = collections.deque(maxlen=10000)
        self.lock = threading.Lock()
        self.node: Node | None = None
        self._loop = RealTimeLoop(self._tick, self.model.opt.timestep, "ros2-sim")

    def start(self) -> WheeledBaseSim:
        self.node = node = Node(self.settings)
        self._cmd_vel = node.reader("cmd_vel", m.Twist, RELIABLE)
        self._odom = node.writer("odom", m.Odometry, RELIABLE)
        self._joints = node.writer("joint_states", m.JointState, RELIABLE)
        self._tf = node.writer("tf", m.TFMessage, RELIABLE)
        self._description = node.writer("robot_description", m.String, LATCHED)  # kept: a late joiner reads it
        self._description.write(m.String(urdf()))
        self._loop.start()
        return self

    def stop(self) -> None:
        self._loop.stop()

    def pose(self) -> np.ndarray:
        with self.lock:
            return np.array([self.data.qpos[self.model.jnt_qposadr[self.model.joint(n).id]] for n in PLANAR])

    def _tick(self) -> None:
        now = self.clock.monotonic()
        for twist in self._cmd_vel.take(16):
            if not isinstance(twist, m.Twist):
                continue  # a writer's coming or going, not a command
            v, w = twist.linear.x, twist.angular.z
            if math.isfinite(v) and math.isfinite(w):  # a garbled command is no command
                self._cmd, self._cmd_at = (v, w), now
                self.received.append((self.clock.time(), v, w, now))
        wanted = np.array(self._cmd if now - self._cmd_at <= self.cmd_timeout else (0.0, 0.0))
        lim = self.limits
        wanted = np.clip(wanted, [-lim.max_speed, -lim.max_turn], [lim.max_speed, lim.max_turn])
        dt = self.model.opt.timestep
        step = np.array([lim.max_accel, lim.max_turn_accel]) * dt
        self._velocity += np.clip(wanted - self._velocity, -step, step)
        v, w = self._velocity
        with self.lock:
            d = self.data
            yaw = d.qpos[self.model.jnt_qposadr[self.model.joint("base_yaw").id]]
            d.ctrl[:3] = [v * math.cos(yaw), v * math.sin(yaw), w]  # the planar joints' actuators first
            left, right = (v - w * TRACK / 2) / WHEEL_RADIUS, (v + w * TRACK / 2) / WHEEL_RADIUS
            d.ctrl[3:] = [left if "left" in n else right for n in WHEELS]
            mujoco.mj_step(self.model, d)
        self._steps += 1
        if self._steps % PUBLISH_EVERY == 0:
            self._publish()

    def _publish(self) -> None:
        x, y, yaw = self.pose()
        stamp = m.Time.of(self.clock.time())
        v, w = self._velocity
        odom = m.Odometry(m.Header(stamp, "odom"), "base_link")
        odom.pose.pose = m.Pose(m.Point(x, y, 0.0), m.quaternion_of_yaw(yaw))
        odom.twist.twist = m.Twist(m.Vector3(v, 0.0, 0.0), m.Vector3(0.0, 0.0, w))
        self._odom.write(odom)
        with self.lock:
            q = [float(self.data.qpos[self.model.jnt_qposadr[self.model.joint(n).id]]) for n in WHEELS]
            dq = [float(self.data.qvel[self.model.jnt_dofadr[self.model.joint(n).id]]) for n in WHEELS]
        self._joints.write(m.JointState(m.Header(stamp, ""), list(WHEELS), q, dq, []))
        tf = m.TransformStamped(m.Header(stamp, "odom"), "base_link")
        tf.transform = m.Transform(m.Vector3(x, y, 0.0), m.quaternion_of_yaw(yaw))
        self._tf.write(m.TFMessage([tf]))

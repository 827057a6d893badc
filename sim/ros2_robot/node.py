"""The robot of another make speaking ROS 2 as a real one does: `cmd_vel` in (with the
robot's own timeout: it stops when commands stop, whoever sent them), the arm's joint
trajectory controller and the gripper's forward command controller on their topics,
`odom`, `tf` and `joint_states` out at 50 Hz, its URDF latched on `robot_description`.
"""

from __future__ import annotations

import collections
import logging
import math
import threading

import mujoco
import numpy as np

from sim.ros2_robot import model as arm_model
from sim.ros2_robot.arm_controller import TrajectoryController
from sim.ros2_robot.model import PLANAR, TRACK, WHEEL_RADIUS, WHEELS, BaseLimits, build_world, urdf
from teleop_core.clock import SYSTEM_CLOCK, Clock
from teleop_core.ratelog import RateLimitedLog
from teleop_core.realtime import RealTimeLoop
from teleop_dds import messages as m
from teleop_dds.domain import LATCHED, RELIABLE, SENSOR_DATA, DdsSettings, Node
from teleop_hardware.robot import RobotState

log = logging.getLogger(__name__)
rate_log = RateLimitedLog(log)
PUBLISH_EVERY = 4  # physics steps (200 Hz) between state messages: 50 Hz
ARM_TRAJECTORY = "arm_controller/joint_trajectory"
STEREO_EYES = ("stereo/left", "stereo/right")  # each eye's image_raw/compressed and camera_info
GRIPPER_COMMAND = "gripper_controller/commands"


class WheeledBaseSim:
    """The MuJoCo wheeled base (with its arm, or without) on a DDS domain, in real time."""

    def __init__(
        self,
        settings: DdsSettings,
        limits: BaseLimits = BaseLimits(),
        cmd_timeout: float = 0.5,
        start_pose=(0.0, 0.0, 0.0),
        clock: Clock = SYSTEM_CLOCK,
        arm: bool = True,
        lab: bool = False,
        camera_fps: float = 0.0,
        eye_size: int = 320,
    ):
        self.settings, self.limits, self.cmd_timeout, self.clock = settings, limits, cmd_timeout, clock
        self.arm = arm
        self.sim = world = build_world(arm, lab, cameras=camera_fps > 0)  # the sim camera renders `sim`
        self.model, self.objects = world.model, world.objects  # the lab's labelled objects, for perception
        self.camera_fps, self.eye_size = camera_fps, eye_size
        self._camera_loop: RealTimeLoop | None = None
        self.data = mujoco.MjData(self.model)
        for door, angle in world.door_targets.items():
            self.data.qpos[self._qadr(f"{door}_hinge")] = angle
            self.data.ctrl[self.model.actuator(f"{door}_motor").id] = angle
        self._planar_act = [self.model.actuator(f"{n}_vel").id for n in PLANAR]
        self._wheel_act = [self.model.actuator(f"{n}_vel").id for n in WHEELS]
        self._perception = None
        self.images_sent = 0
        for name, v in zip(PLANAR, start_pose):
            self.data.qpos[self._qadr(name)] = v
        self.controller: TrajectoryController | None = None
        self._gripper = 0.0  # the finger's commanded angle
        if arm:
            joints = [self.model.joint(j) for j in arm_model.ARM_JOINTS]
            for j, v in zip(joints, arm_model.ARM_STOW):
                self.data.qpos[self._qadr(j.name)] = v
            ranges = np.array([j.range for j in joints])
            self.controller = TrajectoryController(arm_model.ARM_JOINTS, ranges[:, 0], ranges[:, 1], arm_model.ARM_STOW)
            self._arm_act = [self.model.actuator(f"{j}_pos").id for j in arm_model.ARM_JOINTS]
            self._grip_act = self.model.actuator(f"{arm_model.GRIPPER_JOINT}_pos").id
        self.joint_names = WHEELS + ((*arm_model.ARM_JOINTS, arm_model.GRIPPER_JOINT) if arm else ())
        self._cmd = (0.0, 0.0)
        self._cmd_at = -math.inf
        self._velocity = np.zeros(2)  # v_x, yaw rate as executed
        self._steps = 0
        # (wall, v_x, yaw rate, monotonic: the same clock as the server's on one machine)
        self.received: collections.deque = collections.deque(maxlen=10000)
        self.trajectories_at: collections.deque = collections.deque(maxlen=30000)  # (wall, monotonic) taken
        # (sim time, arm joints) at 50 Hz, for a check of the arm's speeds after the run
        self.arm_path: collections.deque = collections.deque(maxlen=30000)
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
        self._description.write(m.String(urdf(self.arm)))
        if self.camera_fps > 0:
            self._images = [
                node.writer(f"{e}/image_raw/compressed", m.CompressedImage, SENSOR_DATA) for e in STEREO_EYES
            ]
            self._infos = [node.writer(f"{e}/camera_info", m.CameraInfo, SENSOR_DATA) for e in STEREO_EYES]
            self._camera_loop = RealTimeLoop(
                self._publish_image, 1.0 / self.camera_fps, "ros2-sim-camera", on_exit=self._close_camera, warn=False
            )
            self._camera_loop.start()
        if self.arm:
            self._trajectory = node.reader(ARM_TRAJECTORY, m.JointTrajectory, RELIABLE)
            self._gripper_cmd = node.reader(GRIPPER_COMMAND, m.Float64MultiArray, RELIABLE)
        self._loop.start()
        return self

    def stop(self) -> None:
        if self._camera_loop is not None:
            self._camera_loop.stop()
        self._loop.stop()

    def _close_camera(self) -> None:
        if getattr(self, "_camera", None) is not None:
            self._camera.stop()  # its renderer's GL context, on the thread that made it

    def _publish_image(self) -> None:
        """Each eye as a JPEG with its `camera_info`, stamped with their capture (a stereo
        camera driver's topics); rendered on this loop's thread, its GL context's."""
        import cv2

        from sim.camera import SimStereoCamera

        if getattr(self, "_camera", None) is None:
            self._camera = SimStereoCamera(self, eye_size=self.eye_size)
        frame = self._camera.capture()
        s = frame.image.shape[0]
        stamp = m.Time.of(frame.capture_time)
        for k, (image, info) in enumerate(zip(self._images, self._infos)):
            ok, jpeg = cv2.imencode(".jpg", frame.image[:, k * s : (k + 1) * s, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 85])
            if not ok:
                return
            header = m.Header(stamp, f"stereo_{('left', 'right')[k]}_optical")
            image.write(m.CompressedImage(header, "jpeg", jpeg.tobytes()))
            info.write(camera_info(header, frame.lens, frame.baseline if k else 0.0))
        self.images_sent += 1

    def _qadr(self, joint: str) -> int:
        return int(self.model.jnt_qposadr[self.model.joint(joint).id])

    def pose(self) -> np.ndarray:
        with self.lock:
            return np.array([self.data.qpos[self._qadr(n)] for n in PLANAR])

    def report(self) -> dict:
        """What it got and did: cmd_vel with when, where the base went, the arm's path,
        the trajectories taken and refused."""
        c = self.controller
        return {
            "cmd_vel": list(self.received),
            "pose": self.pose().tolist(),
            "arm_path": [[t, *q] for t, q in self.arm_path],
            "trajectories": 0 if c is None else c.accepted,
            "trajectory_received": list(self.trajectories_at),
            "refused": {} if c is None else c.refused,
        }

    # -- the lab seen from outside (sim.lab_view): ground truth for a rehearsal ----------
    def body_position(self, body: str) -> np.ndarray:
        with self.lock:
            return self.data.body(body).xpos.copy()

    def tool_position(self) -> np.ndarray:
        return self.body_position(arm_model.TOOL_FRAME if self.arm else "base_link")

    def place_object(self, body: str, pos, quat=(1, 0, 0, 0)) -> None:
        """Move a free object (a bottle) to a world pose, at rest."""
        with self.lock:
            j = self.model.body(body).jntadr[0]
            qa, da = self.model.jnt_qposadr[j], self.model.jnt_dofadr[j]
            self.data.qpos[qa : qa + 3] = pos
            self.data.qpos[qa + 3 : qa + 7] = quat
            self.data.qvel[da : da + 6] = 0

    def state(self) -> RobotState:
        """Where it is, as the robot contract says it (the lab view's `state`)."""
        with self.lock:
            t = float(self.data.time)
            q = np.array([self.data.qpos[self._qadr(n)] for n in arm_model.ARM_JOINTS]) if self.arm else np.zeros(6)
        v, w = self._velocity
        return RobotState(t, self.pose(), WHEEL_RADIUS + 0.02, np.array([v, 0.0, w]), q, np.zeros_like(q), 0.0)

    def perceive(self):
        """What a detector and a lidar on it would report (the sim's, as the Spot's sim does):
        a rehearsal stands it in for the S-graph system's perception."""
        if self._perception is None:
            from sim.perception import SimPerception

            self._perception = SimPerception(self)
        return self._perception.perceive()

    def _take_arm(self, now: float) -> None:
        """The newest trajectories and gripper commands; a refused one is logged, the arm holds."""
        assert self.controller is not None
        for traj in self._trajectory.take(16):
            if not isinstance(traj, m.JointTrajectory):
                continue
            points = [
                (p.time_from_start.sec + p.time_from_start.nanosec * 1e-9, list(p.positions)) for p in traj.points
            ]
            reason = self.controller.offer(traj.joint_names, points, now)
            if reason is None:
                self.trajectories_at.append((self.clock.time(), now))
            else:
                rate_log.warning("refused", "arm_controller: trajectory refused: %s", reason)
        for cmd in self._gripper_cmd.take(16):
            if isinstance(cmd, m.Float64MultiArray) and len(cmd.data) == 1 and math.isfinite(cmd.data[0]):
                self._gripper = float(np.clip(cmd.data[0], arm_model.GRIPPER_OPEN, 0.0))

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
            yaw = d.qpos[self._qadr("base_yaw")]
            d.ctrl[self._planar_act] = [v * math.cos(yaw), v * math.sin(yaw), w]
            left, right = (v - w * TRACK / 2) / WHEEL_RADIUS, (v + w * TRACK / 2) / WHEEL_RADIUS
            d.ctrl[self._wheel_act] = [left if "left" in n else right for n in WHEELS]
            if self.controller is not None:
                self._take_arm(now)
                d.ctrl[self._arm_act] = self.controller.setpoint(now)
                d.ctrl[self._grip_act] = self._gripper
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
            q = [float(self.data.qpos[self._qadr(n)]) for n in self.joint_names]
            dq = [float(self.data.qvel[self.model.jnt_dofadr[self.model.joint(n).id]]) for n in self.joint_names]
        self._joints.write(m.JointState(m.Header(stamp, ""), list(self.joint_names), q, dq, []))
        if self.arm:
            self.arm_path.append((float(self.data.time), q[len(WHEELS) : len(WHEELS) + 6]))
        tf = m.TransformStamped(m.Header(stamp, "odom"), "base_link")
        tf.transform = m.Transform(m.Vector3(x, y, 0.0), m.quaternion_of_yaw(yaw))
        self._tf.write(m.TFMessage([tf]))


def camera_info(header, lens, baseline: float):
    """An eye's `sensor_msgs/CameraInfo`: the equidistant lens it renders (ROS's fisheye
    model, k1..k4), no rotation between the eyes, the right eye's `Tx = -fx * baseline`."""
    f, cx, cy = lens.focal, lens.cx, lens.cy
    d = [float(c) for c in (lens.distortion or ())][:4]
    return m.CameraInfo(
        header,
        int(lens.height),
        int(lens.width),
        "equidistant",
        d + [0.0] * (4 - len(d)),
        [f, 0.0, cx, 0.0, f, cy, 0.0, 0.0, 1.0],
        [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        [f, 0.0, cx, -f * baseline, 0.0, f, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
    )

"""The ROS 2 robot backend over DDS, at its real boundary: Cyclone DDS on loopback (each
test its own domain), the `cyclonedds` command line tools as an independent peer, and
`teleop sim ros2` (a wheeled base of another make) in its own process."""

import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest
from helpers import wait_for

from teleop_dds import messages as m
from teleop_dds.domain import LATCHED, LOOPBACK_CONFIG, RELIABLE, DdsSettings, Node
from teleop_ros2.config import Ros2Config
from teleop_ros2.robot import Ros2Robot

HEAD = {"p": [0.0, 1.6, 0.0], "q": [0.0, 0.0, 0.0, 1.0]}


async def hold_hand(c, seconds, p, grip, trigger=0.0):
    """The right hand held at `p` for `seconds`, sent as a headset sends it."""
    import asyncio

    from teleop_clients.python_client import hand

    end = time.monotonic() + seconds
    while time.monotonic() < end:
        c.send_pose(right=hand(p, grip=grip, trigger=trigger), head=HEAD)
        await asyncio.sleep(1 / 60)  # a headset sends at its frame rate: a real peer's pacing


ARM = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")
EYES = "stereo/left/image_raw/compressed,stereo/right/image_raw/compressed"  # teleop sim ros2's camera
URDF = "<robot name='arm'>" + "".join(f"<joint name='{j}' type='revolute'/>" for j in ARM) + "</robot>"


@pytest.fixture
def domain():
    """A domain id of this test's own (runs side by side never hear each other)."""
    return 100 + (os.getpid() * 7 + int(time.monotonic() * 1000)) % 120


TOOL = os.path.join(os.path.dirname(sys.executable), "cyclonedds")
CLI_ENV = dict(os.environ, CYCLONEDDS_URI=LOOPBACK_CONFIG)


def _cli(*args, seconds: float = 3.0) -> str:
    out = subprocess.run([TOOL, *args], capture_output=True, text=True, timeout=seconds + 20, env=CLI_ENV)
    return out.stdout + out.stderr


class RobotSide:
    """What a ROS 2 robot publishes: its URDF (latched), and joint states and odometry at
    50 Hz from a thread of its own while `speaking` (a robot's broadcasters)."""

    def __init__(self, domain: int, urdf: str | None = URDF, names=ARM, q=(0.0,) * 6):
        import threading

        self.node = Node(DdsSettings(domain, loopback=True))
        if urdf is not None:
            self.description = self.node.writer("robot_description", m.String, LATCHED)  # kept, for a late joiner
            self.description.write(m.String(urdf))
        self.joints = self.node.writer("joint_states", m.JointState, RELIABLE)
        self.odom_writer = self.node.writer("odom", m.Odometry, RELIABLE)
        self.names, self.q = list(names), list(q)
        self.odom = m.Odometry(m.Header(m.Time.of(12.5), "odom"), "base_link")
        self.speaking = threading.Event()
        self.speaking.set()
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._done.wait(0.02):  # the broadcasters' 50 Hz
            if self.speaking.is_set():
                self.joints.write(m.JointState(m.Header(), self.names, list(self.q), [], []))
                self.odom_writer.write(self.odom)

    def close(self) -> None:
        self._done.set()
        self._thread.join(timeout=2)


@pytest.fixture
def robot_side(domain):
    sides: list[RobotSide] = []

    def make(*args, **kwargs) -> RobotSide:
        sides.append(RobotSide(domain, *args, **kwargs))
        return sides[-1]

    yield make
    for side in sides:
        side.close()


def test_the_dds_tools_see_the_backends_commands_under_ros2s_names_and_types(domain, robot_side):
    robot_side()
    robot = Ros2Robot(Ros2Config(domain_id=domain, loopback=True, arm_joints=ARM, arm_ik="spot"))
    robot.start()
    try:
        end = time.monotonic() + 6
        listing = ""
        while time.monotonic() < end and "JointTrajectory_" not in listing:
            robot.command_base(0.4, 0.0, 0.1, timeout=5.0)
            robot.command_arm(np.linspace(0.1, 0.6, 6))
            listing = _cli("ls", "-i", str(domain), "-r", "2s", "--suppress-progress-bar", "--color", "none")
        assert "rt/cmd_vel" in listing and "geometry_msgs::msg::dds_::Twist_" in listing, listing
        assert "rt/arm_controller/joint_trajectory" in listing, listing
        assert "trajectory_msgs::msg::dds_::JointTrajectory_" in listing, listing
        assert "rt/joint_states" in listing and "sensor_msgs::msg::dds_::JointState_" in listing
        # The command itself, read by a peer of its own (it learns the type over the wire);
        # the tool takes seconds to start on a loaded machine: commands go on until it prints one.
        import threading

        sub = subprocess.Popen(
            [TOOL, "subscribe", "rt/cmd_vel", "-i", str(domain), "-r", "2s", "--suppress-progress-bar"],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=CLI_ENV,
        )
        lines: list[str] = []
        reader = threading.Thread(target=lambda: lines.extend(sub.stdout), daemon=True)
        reader.start()
        end = time.monotonic() + 60
        try:
            while time.monotonic() < end and not any("x=0.4" in ln.replace(" ", "") for ln in lines):
                robot.command_base(0.4, 0.0, 0.1, timeout=0.5)
                time.sleep(0.05)  # the control loop's pace, roughly: the subscriber gets a stream
        finally:
            sub.kill()
            sub.wait(timeout=10)
            reader.join(timeout=5)
        seen = "".join(lines)
        assert "Twist_(" in seen and "x=0.4" in seen.replace(" ", ""), seen
    finally:
        robot.stop()


def test_joint_states_published_by_hand_move_the_servers_view_and_silence_holds(domain, robot_side):
    q = [0.3, -0.2, 1.1, 0.0, 0.5, -0.4]
    # Any order, other joints beside.
    side = robot_side(names=list(reversed(ARM)) + ["a_wheel"], q=list(reversed(q)) + [9.0])
    side.odom.pose.pose = m.Pose(m.Point(1.0, 2.0, 0.0), m.quaternion_of_yaw(0.7))
    robot = Ros2Robot(Ros2Config(domain_id=domain, loopback=True, arm_joints=ARM, arm_ik="spot", state_timeout=0.4))
    robot.start()
    try:
        assert wait_for(lambda: robot.fault() is None, 5), robot.fault()
        assert np.allclose(robot.state().arm_q, q) and np.allclose(robot.state().base_pose, [1.0, 2.0, 0.7])
        # The robot falls silent (its participant gone): a fault, so the server holds ...
        side.speaking.clear()
        assert wait_for(lambda: robot.fault() is not None, 3)
        assert "silent" in robot.fault()
        # ... and it clears when the robot speaks again.
        side.speaking.set()
        assert wait_for(lambda: robot.fault() is None, 5)
        side.speaking.clear()
        written = time.monotonic()
        side.joints.write(m.JointState(m.Header(), list(ARM), [float("nan")] * 6, [], []))  # garbage: kept out
        assert wait_for(lambda: robot.heard_at("joint_states") > written, 5), "the backend read it"
        assert np.allclose(robot.state().arm_q, q)
    finally:
        robot.stop()


def test_a_urdf_that_does_not_parse_or_lacks_the_arm_is_a_clear_error_at_start(domain):
    from sim.ros2_robot import model

    chain = model.ARM_JOINTS
    for urdf, joints, options, why in (
        ("<robot name='x'><joint", ARM, {}, "does not parse"),
        ("<robot name='x'/>", ARM, {}, "has no joint"),
        (model.urdf(), chain[::-1], {}, "not the arm joints"),  # out of the chain's order
        (model.urdf(), chain, {"arm_body_frame": "tool0", "arm_tool_frame": "link1"}, "no chain"),
        (model.urdf(), chain, {"arm_tool_frame": "camera_link"}, "no link 'camera_link'"),
        (model.urdf().replace(' velocity="3.5"', ""), chain, {}, "no speed limit"),
    ):
        side = RobotSide(domain, urdf, names=joints, q=[0.0] * len(joints))
        robot = Ros2Robot(Ros2Config(domain_id=domain, loopback=True, arm_joints=joints, **options))
        try:
            with pytest.raises(ValueError, match=why):
                robot.start()
        finally:
            robot.stop()
            side.close()
        domain += 1  # each robot on a domain of its own: no URDF left latched from the last
    with pytest.raises(ValueError, match="six joints"):
        Ros2Config(arm_joints=ARM[:5], arm_ik="spot")


def test_a_base_without_an_arm_takes_no_arm_command(domain, tmp_path):
    config = tmp_path / "robot.toml"
    config.write_text(f'domain_id = {domain}\nloopback = true\ncmd_vel = "base/cmd_vel"\n')
    robot = Ros2Robot.from_config(Ros2Config(config=str(config)))
    assert robot.config.cmd_vel == "base/cmd_vel" and robot.config.domain_id == domain
    assert not robot.capabilities().arm and not robot.capabilities().doors
    with pytest.raises(ValueError, match="no arm command"):
        robot.command_arm(np.zeros(6))
    (tmp_path / "bad.toml").write_text("cmd_vell = 'x'\n")
    with pytest.raises(ValueError, match="no such setting cmd_vell"):
        Ros2Robot.from_config(Ros2Config(config=str(tmp_path / "bad.toml")))


def _start_sim(domain: int, out, *extra: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "teleop_server.cli", "sim", "ros2", "--domain-id", str(domain), "--loopback"]
    return subprocess.Popen([*cmd, "--exit-with-parent", "--received-out", str(out), *extra], stdout=subprocess.DEVNULL)


def test_the_server_drives_teleop_sim_ros2_the_base_moves_and_stops(domain, tmp_path):
    import asyncio

    from helpers import local_config, until

    from teleop_clients.python_client import TeleopClient, hand
    from teleop_server.serve import ServerThread

    sim = _start_sim(domain, tmp_path / "received.json")
    try:
        options = {"domain_id": domain, "loopback": True}
        cfg = local_config(eye_size=240, robot="ros2", robot_options=options, camera="test-pattern")
        with ServerThread(cfg) as srv:
            rt = srv.runtime

            async def drive(c, seconds, stick):
                end = time.monotonic() + seconds
                while time.monotonic() < end:
                    c.send_pose(right=hand([0.2, 1.2, -0.4]), left=hand([-0.2, 1.2, -0.4], axes=stick), head=HEAD)
                    await asyncio.sleep(1 / 60)  # a headset sends at its frame rate: a real peer's pacing

            async def body():
                c = TeleopClient(srv.url, cfg.token)
                await c.connect()
                out = {"frames": await until(lambda: len(c.frames) >= 5, 20)}
                await until(lambda: rt.robot.fault() is None, 10)
                await drive(c, 0.4, (0, 0, 0, 0.0))  # neutral first
                x0 = rt.robot.state().base_pose.copy()
                end = time.monotonic() + 10
                while time.monotonic() < end and np.hypot(*(rt.robot.state().base_pose[:2] - x0[:2])) <= 0.2:
                    await drive(c, 0.2, (0, 0, 0, 0.0 if rt.control.base_waiting else -1.0))
                out["moved"] = float(np.hypot(*(rt.robot.state().base_pose[:2] - x0[:2])))
                out["arm_sent"] = rt.robot.sent["trajectories"]
                await c.close()  # gone mid-drive, the stick still forward: the server holds
                out["stopped"] = await until(lambda: abs(rt.robot.state().base_velocity[0]) < 0.02, 5)
                return out

            out = asyncio.run(body())
    finally:
        sim.terminate()
        sim.wait(timeout=10)
    received = json.loads((tmp_path / "received.json").read_text())["cmd_vel"]
    assert out["frames"] and out["moved"] > 0.2, out
    assert out["stopped"], out
    assert out["arm_sent"] == 0, "a base without an arm is never sent a trajectory"
    # The backend's last word, once the operator was gone: stand still (not the robot's own
    # timeout alone).
    assert max(r[1] for r in received) > 0.1 and received[-1][1] == 0.0, received[-5:]


def _eyes(size: int = 320) -> tuple[np.ndarray, np.ndarray]:
    left = np.full((size, size, 3), 60, np.uint8)
    left[100:220, 100:220] = 250  # a bright square in the left eye only
    right = np.full((size, size, 3), 180, np.uint8)
    return left, right


def test_a_robots_image_topics_are_its_stereo_camera(domain):
    """Side by side as JPEG on one topic, or raw BGR on one topic per eye, paired by stamp;
    an image that does not decode is a fault, not a frame."""
    import cv2

    from teleop_ros2.camera import Ros2CameraConfig, Ros2StereoCamera

    node = Node(DdsSettings(domain, loopback=True))
    sbs = node.writer("stereo/image/compressed", m.CompressedImage, RELIABLE)
    eyes = [node.writer(f"{side}/image_raw", m.Image, RELIABLE) for side in ("left", "right")]
    one = Ros2StereoCamera(Ros2CameraConfig("stereo/image/compressed", domain, True, eye_size=240))
    two = Ros2StereoCamera(Ros2CameraConfig("left/image_raw,right/image_raw", domain, True, raw=True, eye_size=240))
    one.start()
    two.start()
    try:
        left, right = _eyes()
        jpeg = cv2.imencode(".jpg", np.hstack([left, right]))[1].tobytes()

        def publish():
            stamp = m.Time.of(time.time())
            sbs.write(m.CompressedImage(m.Header(stamp, "stereo"), "jpeg", jpeg))
            for w, img in zip(eyes, (left, right)):
                w.write(m.Image(m.Header(stamp, "eye"), 320, 320, "bgr8", 0, 960, img.tobytes()))

        for cam in (one, two):
            assert wait_for(lambda c=cam: (publish(), c.latest() is not None)[1], 10), cam.fault()
            frame = cam.latest()
            assert frame.image.shape == (240, 480, 3)
            l_eye, r_eye = frame.image[:, :240], frame.image[:, 240:]
            assert l_eye[120, 120].mean() > 200 and abs(r_eye.mean() - 180) < 10, "each eye where it belongs"
            assert abs(time.time() - frame.capture_time) < 2.0
        sbs.write(m.CompressedImage(m.Header(m.Time.of(time.time()), "stereo"), "jpeg", b"not a jpeg"))
        assert wait_for(lambda: one.fault() is not None and "does not decode" in one.fault(), 5), one.fault()
    finally:
        one.stop()
        two.stop()


def _disk_eye(size: int, centre: tuple[float, float]) -> np.ndarray:
    import cv2

    img = np.full((size, size, 3), 40, np.uint8)
    cv2.circle(img, (round(centre[0] * 16), round(centre[1] * 16)), 6 * 16, (255, 255, 255), -1, cv2.LINE_AA, 4)
    return img


def _bright_centroid(eye: np.ndarray) -> np.ndarray:
    v, u = np.nonzero(eye.mean(axis=2) > 150)
    return np.array([u.mean(), v.mean()])


def _info(k, model="equidistant", d=(0.0, 0.0, 0.0, 0.0), size=320, p03=0.0):
    fx, fy, cx, cy = k
    return m.CameraInfo(
        m.Header(m.Time.of(time.time()), "eye"),
        size,
        size,
        model,
        list(d),
        [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
        [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        [fx, 0.0, cx, p03, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
    )


def test_the_pairs_lenses_come_from_camera_info_and_a_model_it_cannot_take_is_a_fault(domain):
    """Each eye's optical axis off its image's centre (+30, -20 px) and a shorter focal
    length than the image circle's: with the pair's camera_info the axis lands on each
    ideal eye's centre; with camera_info=none it does not (so the check can fail); a
    plumb_bob camera_info is a fault that names it, not a frame on a wrong lens."""
    from teleop_ros2.camera import Ros2CameraConfig, Ros2StereoCamera

    node = Node(DdsSettings(domain, loopback=True))
    images = [node.writer(f"{side}/image_raw", m.Image, RELIABLE) for side in ("left", "right")]
    infos = [node.writer(f"{side}/camera_info", m.CameraInfo, RELIABLE) for side in ("left", "right")]
    axis = (160 + 30.0, 160 - 20.0)
    eye = _disk_eye(320, axis)
    k = (90.0, 90.0, *axis)
    cams = {
        option: Ros2StereoCamera(
            Ros2CameraConfig("left/image_raw,right/image_raw", domain, True, raw=True, eye_size=240, camera_info=option)
        )
        for option in ("auto", "none")
    }
    state = {"info": _info(k)}

    def publish():
        stamp = m.Time.of(time.time())
        for w, i in zip(images, infos):
            w.write(m.Image(m.Header(stamp, "eye"), 320, 320, "bgr8", 0, 960, eye.tobytes()))
            i.write(state["info"])

    for cam in cams.values():
        cam.start()
    try:
        for cam in cams.values():
            assert wait_for(lambda c=cam: (publish(), c.latest() is not None)[1], 10), cam.fault()
        centre = (240 - 1) / 2.0
        found = {}
        for option, cam in cams.items():
            frame = cam.latest()
            found[option] = [_bright_centroid(frame.image[:, j * 240 : (j + 1) * 240]) for j in (0, 1)]
        assert cams["auto"].calibration is not None and cams["auto"].calibration.left.principal_point == axis
        for c in found["auto"]:
            assert np.abs(c - centre).max() < 2.0, found
        for c in found["none"]:
            assert np.abs(c - centre).max() > 10.0, found
        state["info"] = _info(k, model="plumb_bob", d=(0.1, 0.01, 0.0, 0.0, 0.0))
        assert wait_for(lambda: (publish(), "plumb_bob" in (cams["auto"].fault() or ""))[1], 10), cams["auto"].fault()
        shown, other = cams["auto"].latest().frame_number, cams["none"].latest().frame_number
        assert wait_for(lambda: (publish(), cams["none"].latest().frame_number >= other + 3)[1], 10)
        assert cams["auto"].latest().frame_number == shown, "no frame on a lens it cannot take"
        state["info"] = _info(k)
        assert wait_for(lambda: (publish(), cams["auto"].fault() is None)[1], 10), cams["auto"].fault()
    finally:
        for cam in cams.values():
            cam.stop()


def test_camera_info_of_a_rectified_pair_gives_the_rotation_and_baseline_between_the_eyes():
    """The r and p that stereo rectification writes into each eye's camera_info (as ROS's
    camera_calibration does, from cv2.fisheye.stereoRectify) give back the pair's R and T."""
    import cv2

    from teleop_ros2.camera_info import info_topic, stereo_calibration

    K = np.array([[100.0, 0.0, 161.0], [0.0, 101.0, 158.0], [0.0, 0.0, 1.0]])
    D = np.array([0.02, -0.01, 0.003, -0.001])
    R = cv2.Rodrigues(np.array([0.01, -0.03, 0.02]))[0]
    T = np.array([-0.07, 0.002, -0.001])
    R1, R2, P1, P2, _ = cv2.fisheye.stereoRectify(K, D, K, D, (320, 320), R, T, cv2.CALIB_ZERO_DISPARITY)
    msgs = []
    for r, p in ((R1, P1), (R2, P2)):
        info = _info((K[0, 0], K[1, 1], K[0, 2], K[1, 2]), d=D)
        info.r, info.p = r.reshape(-1).tolist(), p.reshape(-1).tolist()
        msgs.append(info)
    cal = stereo_calibration(*msgs)
    assert np.abs(cal.R - R).max() < 1e-6, (cal.R, R)
    assert np.abs(cal.T - T).max() < 1e-6, (cal.T, T)
    assert np.allclose(cal.left.D, D) and cal.image_size == (320, 320)
    assert info_topic("stereo/left/image_raw/compressed") == "stereo/left/camera_info"
    assert info_topic("left/image_raw") == "left/camera_info" and info_topic("image") == "camera_info"


def test_the_headset_page_and_the_foot_pedal_drive_teleop_sim_ros2(domain, tmp_path):
    """The real page in headless Chromium holds control and the pedal on a pty drives the
    wheeled base through DDS: on the toes it moves, back at neutral it stops, and with
    the page gone the last word the robot hears is zero."""
    from helpers import local_config, relaxed_control

    from pedal.emulator import PedalEmulator, stance
    from teleop_clients.browser_operator import BrowserOperator
    from teleop_server.serve import ServerThread

    sim = _start_sim(domain, tmp_path / "received.json")
    lean = [0.0]  # at neutral until the page is in control: the base moves only after that
    emu = PedalEmulator(lambda t: stance(lean[0], 0.0), rate_hz=100, link=tmp_path / "pedal").start()
    try:
        cfg = local_config(
            eye_size=240,
            robot="ros2",
            robot_options={"domain_id": domain, "loopback": True},
            camera="test-pattern",
            inputs=[("pedal", {"port": str(tmp_path / "pedal")})],
            # The emulated headset shares the two cores: its heartbeats come late more often.
            control=relaxed_control(heartbeat_timeout=1.5),
            state_dir=tmp_path,
        )
        with ServerThread(cfg) as srv, BrowserOperator(log_path=tmp_path / "browser.log") as b:
            rt = srv.runtime
            b.open(url=f"{srv.url}/?token={cfg.token}", xr=False, width=640, height=360)
            b.wait_video(frames=5, timeout_ms=60000)
            assert wait_for(lambda: rt.control.live and rt.robot.fault() is None, 30), rt.control.hold_reason
            # The page offers only what the robot can do: no arm, so no ghost and no arm state.
            caps = b.eval(expr="teleop.capabilities")["value"]
            assert caps == {"arm": False, "gripper": False, "doors": False}, caps
            assert b.eval(expr="teleop.ghost.opacity")["value"] == 0
            x0 = rt.robot.state().base_pose.copy()
            lean[0] = 1.0  # on the toes
            moved = wait_for(lambda: np.hypot(*(rt.robot.state().base_pose[:2] - x0[:2])) > 0.3, 15)
            source = rt.control.base_source
            lean[0] = 0.0  # back to neutral
            stopped = wait_for(lambda: abs(rt.robot.state().base_velocity[0]) < 0.02, 5)
    finally:
        emu.close()
        sim.terminate()
        sim.wait(timeout=10)
    received = json.loads((tmp_path / "received.json").read_text())["cmd_vel"]
    assert moved and source == "pedal", (moved, source)
    assert stopped
    assert max(r[1] for r in received) > 0.3 and received[-1][1] == 0.0, received[-5:]


def _arm_options(domain: int) -> dict:
    """The backend's configuration for `teleop sim ros2`'s arm, as its robot.toml gives it."""
    import tomllib

    from sim.ros2_robot import model

    options = model.backend_options(domain)
    parsed = tomllib.loads(model.backend_toml(options))  # the file says the same
    assert {k: tuple(v) if isinstance(v, list) else v for k, v in parsed.items()} == options
    return options


def test_the_arm_of_another_make_follows_the_controller_through_its_own_ik(domain, tmp_path):
    """`teleop sim ros2`'s six-joint arm, known to the server only from the URDF on
    robot_description: a grip and a hand's motion move its tool as much through the
    robot's own joint trajectory controller, within the arm's own speeds; the ghost's
    message draws that arm; the trigger opens its gripper; a let-go holds it."""
    import asyncio

    from helpers import local_config, until

    from ik.config import load
    from ik.solver import ArmIK
    from teleop_clients.python_client import TeleopClient
    from teleop_server.serve import ServerThread

    sim = _start_sim(domain, tmp_path / "received.json")
    try:
        cfg = local_config(eye_size=240, robot="ros2", robot_options=_arm_options(domain), camera="test-pattern")
        with ServerThread(cfg) as srv:
            rt = srv.runtime
            arm_config = rt.control.arm.config
            fk = ArmIK(arm_config)

            def tool() -> np.ndarray:
                return fk.tool_pose(rt.robot.state().arm_q)[:3, 3]

            async def body():
                c = TeleopClient(srv.url, cfg.token)
                await c.connect()
                out: dict = {"frames": await until(lambda: len(c.frames) >= 5, 20)}
                out["welcome"] = next(e for e in c.events if e.get("type") == "welcome")
                await until(lambda: rt.robot.fault() is None, 10)
                p0 = np.array([0.2, 1.2, -0.4])
                await hold_hand(c, 0.5, p0, grip=0.0)  # released first: a press must be fresh
                await hold_hand(c, 0.3, p0, grip=1.0)
                out["engaged"] = rt.control.engaged
                start = tool()
                # Forward 15 cm and up 10 cm over 1.5 s (WebXR: forward is -z, up is +y).
                for k in range(90):
                    a = min(1.0, k / 80)
                    await hold_hand(c, 1 / 60, p0 + a * np.array([0.0, 0.10, -0.15]), grip=1.0)
                await hold_hand(c, 1.5, p0 + np.array([0.0, 0.10, -0.15]), grip=1.0)
                out["moved"] = tool() - start
                out["preview"] = rt.arm_preview.message(rt.control, rt.robot.state())
                out["tool"] = tool()
                # The trigger to the gripper's opening (closed), then let go: it opens.
                await hold_hand(c, 0.5, p0 + np.array([0.0, 0.10, -0.15]), grip=1.0, trigger=1.0)
                await hold_hand(c, 1.5, p0 + np.array([0.0, 0.10, -0.15]), grip=1.0, trigger=0.0)
                out["opening"] = rt.robot.state().gripper_opening
                # Let go of the grip and move the hand: the arm holds where it is.
                held = tool()
                await hold_hand(c, 1.0, p0, grip=0.0)
                out["held_drift"] = float(np.linalg.norm(tool() - held))
                out["sent"] = dict(rt.robot.sent)
                await c.close()
                return out

            out = asyncio.run(body())
    finally:
        sim.terminate()
        sim.wait(timeout=10)
    report = json.loads((tmp_path / "received.json").read_text())
    assert out["frames"] and out["engaged"], out
    assert out["welcome"]["arm"]["gripper"]["finger_open_angle"] == -0.8  # this arm's gripper, not the Spot's
    # The tool moved as the hand did (robot axes: forward is +x, up is +z), within 2 cm.
    assert np.linalg.norm(out["moved"] - [0.15, 0.0, 0.10]) < 0.02, out["moved"]
    # The ghost's message is this arm's forward kinematics of its measured joints.
    assert np.linalg.norm(np.array(out["preview"]["measured"]["p"]) - out["tool"]) < 0.01
    assert out["opening"] > 0.9, out["opening"]
    assert out["held_drift"] < 0.01, out["held_drift"]
    assert out["sent"]["trajectories"] > 50 and out["sent"]["gripper"] > 0 and not report["refused"], out["sent"]
    # Its joints, measured by the sim at 50 Hz, never faster than this arm's own limits (with
    # the servo's following), nor outside its ranges.
    path = np.array(report["arm_path"])
    t, q = path[:, 0], path[:, 1:]
    speed = np.abs(np.diff(q, axis=0)) / np.diff(t)[:, None]
    limit = load(arm=arm_config.arm).max_velocity
    assert np.all(speed.max(axis=0) <= limit * 1.1), (speed.max(axis=0), limit)
    assert speed.max() > 0.05, "the arm did move"
    assert np.all(q >= arm_config.arm.lower()) and np.all(q <= arm_config.arm.upper())


def test_the_robots_participant_gone_holds_and_on_its_return_the_arm_moves_only_on_a_fresh_grip(domain, tmp_path):
    """`teleop sim ros2` killed while the operator grips (its DDS participant gone without
    a word): a fault, the server holds. A new one on the same domain is heard again and the
    fault clears; the grip still held and the hand moving, its arm stays where it stands
    (no old target sent to it, no jump); released and gripped again, it follows."""
    import asyncio

    from helpers import local_config, until

    from ik.solver import ArmIK
    from teleop_clients.python_client import TeleopClient
    from teleop_server.serve import ServerThread

    sims = [_start_sim(domain, tmp_path / "first.json")]
    try:
        cfg = local_config(eye_size=240, robot="ros2", robot_options=_arm_options(domain), camera="test-pattern")
        with ServerThread(cfg) as srv:
            rt = srv.runtime
            fk = ArmIK(rt.control.arm.config)

            def tool() -> np.ndarray:
                return fk.tool_pose(rt.robot.state().arm_q)[:3, 3]

            async def move(c, p, dp, steps=60):
                for k in range(steps):
                    await hold_hand(c, 1 / 60, p + min(1.0, k / (steps - 10)) * dp, grip=1.0)
                await hold_hand(c, 1.0, p + dp, grip=1.0)

            async def body():
                c = TeleopClient(srv.url, cfg.token)
                await c.connect()
                await until(lambda: rt.robot.fault() is None, 20)
                p0, up = np.array([0.2, 1.2, -0.4]), np.array([0.0, 0.10, 0.0])
                await hold_hand(c, 0.5, p0, grip=0.0)
                await hold_hand(c, 0.3, p0, grip=1.0)
                start = tool()
                await move(c, p0, up)
                out: dict = {"first": tool() - start}
                sims[0].kill()  # gone without a word
                sims[0].wait(timeout=10)
                end = time.monotonic() + 5
                while time.monotonic() < end and rt.robot.fault() is None:
                    await hold_hand(c, 0.1, p0 + up, grip=1.0)
                out["fault"] = rt.robot.fault()
                sims.append(_start_sim(domain, tmp_path / "second.json"))
                end = time.monotonic() + 30
                while time.monotonic() < end and rt.robot.fault() is not None:
                    await hold_hand(c, 0.1, p0 + up, grip=1.0)
                out["cleared"] = rt.robot.fault() is None
                back = tool()
                await move(c, p0 + up, np.array([0.0, 0.0, -0.10]))  # grip held: nothing
                out["held"] = float(np.linalg.norm(tool() - back))
                out["engaged_held"] = rt.control.engaged
                await hold_hand(c, 0.5, p0, grip=0.0)
                await hold_hand(c, 0.3, p0, grip=1.0)
                again = tool()
                await move(c, p0, up)
                out["fresh"] = tool() - again
                await c.close()
                return out

            out = asyncio.run(body())
    finally:
        for sim in sims:
            sim.terminate()
            sim.wait(timeout=10)
    assert np.linalg.norm(out["first"] - [0.0, 0.0, 0.10]) < 0.02, out
    assert out["fault"] is not None and out["cleared"], out
    assert out["held"] < 0.01 and not out["engaged_held"], out
    assert np.linalg.norm(out["fresh"] - [0.0, 0.0, 0.10]) < 0.02, out


def test_trajectories_the_controller_refuses_are_a_fault_that_clears_when_the_arm_follows_again(domain):
    """A controller whose range is narrower than the URDF's (a mismatch a real robot can
    have) refuses the trajectory: the arm stays, and the backend says so (the server holds);
    sent where the arm is, it follows again and the fault clears."""
    from sim.ros2_robot import model
    from sim.ros2_robot.node import WheeledBaseSim

    sim = WheeledBaseSim(DdsSettings(domain, loopback=True)).start()
    assert sim.controller is not None
    sim.controller.upper[0] = 0.05  # joint1's controller stops at 0.05 rad; the URDF allows 3.05
    robot = Ros2Robot(Ros2Config(**_arm_options(domain)))
    robot.start()
    try:
        assert wait_for(lambda: robot.fault() is None, 5), robot.fault()
        q = np.array(model.ARM_STOW)
        target = q.copy()
        target[0] = 0.6  # beyond what a following arm lags by
        robot.command_arm(target)
        assert wait_for(lambda: robot.fault() is not None, 5)
        assert "does not follow its trajectories" in robot.fault(), robot.fault()
        assert "outside the joints' range" in " ".join(sim.controller.refused)
        assert abs(robot.state().arm_q[0] - q[0]) < 0.01, "the refused trajectory did not move it"
        robot.command_arm(q)  # where it is (what the server's hold sends)
        assert wait_for(lambda: robot.fault() is None, 5), robot.fault()
        inside = q.copy()
        inside[0] = 0.04
        robot.command_arm(inside)  # a trajectory it takes: it moves there
        assert wait_for(lambda: abs(robot.state().arm_q[0] - 0.04) < 0.005, 5), robot.state().arm_q
        assert robot.fault() is None
    finally:
        robot.stop()
        sim.stop()


def test_the_headset_page_drives_the_arm_of_another_make_and_draws_its_ghost(domain, tmp_path):
    """The real page (headless Chromium, IWER's emulated headset): the grip engages the
    ROS 2 sim's arm, the page's ghost takes that arm's gripper from the server and leads
    a controller step, and the arm's tool follows it through DDS."""
    from helpers import grip_until_engaged, local_config, relaxed_control

    from ik.solver import ArmIK
    from teleop_clients.browser_operator import BrowserOperator
    from teleop_server.serve import ServerThread

    hand0 = [0.2, 1.2, -0.4]
    sim = _start_sim(domain, tmp_path / "received.json")
    try:
        cfg = local_config(
            eye_size=240,
            robot="ros2",
            robot_options=_arm_options(domain),
            camera="test-pattern",
            control=relaxed_control(heartbeat_timeout=1.5),  # the emulated headset shares the two cores
            state_dir=tmp_path,
        )
        with ServerThread(cfg) as srv, BrowserOperator(log_path=tmp_path / "browser.log") as b:
            rt = srv.runtime
            fk = ArmIK(rt.control.arm.config)

            def tool() -> np.ndarray:
                return fk.tool_pose(rt.robot.state().arm_q)[:3, 3]

            b.open(url=f"{srv.url}/?token={cfg.token}")
            b.wait_video(frames=5, timeout_ms=60000)
            assert wait_for(lambda: rt.robot.fault() is None, 20), rt.robot.fault()
            caps = b.eval(expr="teleop.capabilities")["value"]
            assert caps == {"arm": True, "gripper": True, "doors": False}, caps
            b.enter_vr()
            b.controller(hand="right", position=hand0, quaternion=[0, 0, 0, 1])
            grip_until_engaged(b, srv)  # presses again until the server engages the arm
            shape = b.eval(expr="teleop.ghost.shape")["value"]
            start = tool()
            b.controller(hand="right", position=[hand0[0], hand0[1] + 0.1, hand0[2]])  # up 10 cm
            on = wait_for(lambda: b.eval(expr="teleop.ghost.on")["value"], 5, period=0.2)
            followed = wait_for(lambda: np.linalg.norm(tool() - start - [0.0, 0.0, 0.1]) < 0.02, 15)
            moved = tool() - start
    finally:
        sim.terminate()
        sim.wait(timeout=10)
    assert shape is not None and shape["finger_open_angle"] == -0.8, shape  # this arm's, not the Spot's
    assert on, "the ghost is drawn while the arm is engaged"
    assert followed, moved


def test_teleop_sim_ros2s_camera_topic_is_the_servers_stereo_camera(domain, tmp_path):
    """`teleop sim ros2 --lab --camera-fps`: its stereo fisheye pair rendered in the lab and
    published as a stereo camera driver does (each eye's JPEG and camera_info); the
    server's ROS 2 camera backend takes the lenses from camera_info and shows the pair to
    a client: the lab, not a blank picture."""
    import asyncio

    from helpers import local_config, until

    from teleop_clients.python_client import TeleopClient
    from teleop_server.serve import ServerThread

    sim = _start_sim(domain, tmp_path / "received.json", "--lab", "--no-arm", "--camera-fps", "4", "--eye-size", "240")
    try:
        cfg = local_config(
            eye_size=240,
            robot="ros2",
            robot_options={"domain_id": domain, "loopback": True},
            camera="ros2",  # --camera ros2:stereo/left/image_raw/compressed,stereo/right/image_raw/compressed
            camera_options={"source": EYES, "domain_id": domain, "loopback": True, "fps": 4.0},
        )
        with ServerThread(cfg) as srv:
            rt = srv.runtime

            async def body():
                c = TeleopClient(srv.url, cfg.token)
                await c.connect(timeout=60)
                got = await until(lambda: len(c.frames) >= 3, 60)
                await c.close()
                return got, None

            got, _ = asyncio.run(body())
            fault = rt.camera.fault()
            latest = rt.camera.latest()
            calibration = rt.camera.calibration
    finally:
        sim.terminate()
        sim.wait(timeout=10)
    assert got and fault is None, fault
    image = latest.image
    assert image.shape == (240, 480, 3)
    left, right = image[:, :240], image[:, 240:]
    assert left.std() > 10 and right.std() > 10, "each eye shows the lab"
    assert calibration is not None, "the lenses came from camera_info"
    assert calibration.image_size == (240, 240) and abs(calibration.baseline - 0.063) < 1e-6, calibration.to_dict()
    assert abs(calibration.left.focal - 120 / (np.pi / 2)) < 1e-6, calibration.to_dict()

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

ARM = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")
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


def _robot_side(domain: int, urdf: str | None = URDF) -> tuple[Node, object, object]:
    """What a ROS 2 robot publishes: its URDF (latched) and joint states."""
    node = Node(DdsSettings(domain, loopback=True))
    if urdf is not None:
        node.description = node.writer("robot_description", m.String, LATCHED)  # kept, for a late joiner
        node.description.write(m.String(urdf))
    joints = node.writer("joint_states", m.JointState, RELIABLE)
    odom = node.writer("odom", m.Odometry, RELIABLE)
    return node, joints, odom


def test_the_dds_tools_see_the_backends_commands_under_ros2s_names_and_types(domain):
    node, joints, odom = _robot_side(domain)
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


def test_joint_states_published_by_hand_move_the_servers_view_and_silence_holds(domain):
    node, joints, odom = _robot_side(domain)
    robot = Ros2Robot(Ros2Config(domain_id=domain, loopback=True, arm_joints=ARM, arm_ik="spot", state_timeout=0.4))
    robot.start()
    try:
        q = [0.3, -0.2, 1.1, 0.0, 0.5, -0.4]
        names = list(reversed(ARM)) + ["a_wheel"]  # any order, other joints beside
        odom_msg = m.Odometry(m.Header(m.Time.of(12.5), "odom"), "base_link")
        odom_msg.pose.pose = m.Pose(m.Point(1.0, 2.0, 0.0), m.quaternion_of_yaw(0.7))

        def publish():
            joints.write(m.JointState(m.Header(), names, list(reversed(q)) + [9.0], [], []))
            odom.write(odom_msg)

        assert wait_for(lambda: (publish(), robot.fault() is None)[1], 5), robot.fault()
        assert np.allclose(robot.state().arm_q, q) and np.allclose(robot.state().base_pose, [1.0, 2.0, 0.7])
        # The robot falls silent (its participant gone): a fault, so the server holds ...
        assert wait_for(lambda: robot.fault() is not None, 3)
        assert "silent" in robot.fault()
        # ... and it clears when the robot speaks again.
        assert wait_for(lambda: (publish(), robot.fault() is None)[1], 5)
        written = time.monotonic()
        joints.write(m.JointState(m.Header(), list(ARM), [float("nan")] * 6, [], []))  # garbage: kept out
        assert wait_for(lambda: robot.heard_at("joint_states") > written, 5), "the backend read it"
        assert np.allclose(robot.state().arm_q, q)
    finally:
        robot.stop()


def test_a_urdf_that_does_not_parse_or_lacks_the_arm_is_a_clear_error_at_start(domain):
    for urdf, why in (("<robot name='x'><joint", "does not parse"), ("<robot name='x'/>", "has no joint")):
        node, _, _ = _robot_side(domain, urdf)
        robot = Ros2Robot(Ros2Config(domain_id=domain, loopback=True, arm_joints=ARM, arm_ik="spot"))
        with pytest.raises(ValueError, match=why):
            robot.start()
        robot.stop()
        del node
        domain += 1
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


def _start_sim(domain: int, out) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "teleop_server.cli", "sim", "ros2", "--domain-id", str(domain), "--loopback"]
    return subprocess.Popen([*cmd, "--exit-with-parent", "--received-out", str(out)], stdout=subprocess.DEVNULL)


def test_the_server_drives_teleop_sim_ros2_the_base_moves_and_stops(domain, tmp_path):
    import asyncio

    from helpers import local_config, until

    from teleop_clients.python_client import TeleopClient, hand
    from teleop_server.serve import ServerThread

    sim = _start_sim(domain, tmp_path / "received.json")
    try:
        options = {"domain_id": domain, "loopback": True}
        cfg = local_config(eye_size=240, robot="ros2", robot_options=options, camera="test-pattern")
        head = {"p": [0.0, 1.6, 0.0], "q": [0.0, 0.0, 0.0, 1.0]}
        with ServerThread(cfg) as srv:
            rt = srv.runtime

            async def drive(c, seconds, stick):
                end = time.monotonic() + seconds
                while time.monotonic() < end:
                    c.send_pose(right=hand([0.2, 1.2, -0.4]), left=hand([-0.2, 1.2, -0.4], axes=stick), head=head)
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

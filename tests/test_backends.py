"""Adding hardware is one module plus a registry line: a throwaway robot, camera and
input device registered here carry the real server, video stream and control loop."""

import asyncio
import threading
import time
from dataclasses import dataclass

import numpy as np
import pytest
from helpers import local_config, until, wait_for

from teleop_clients.python_client import TeleopClient
from teleop_hardware import registry
from teleop_hardware.camera import LensModel, StereoCamera, StereoFrame
from teleop_hardware.input_device import BaseReading, InputDevice
from teleop_hardware.robot import LocalGrid, PerceptionEvent, Robot, RobotState
from teleop_server.serve import ServerThread

EYE = 240


@dataclass(frozen=True)
class ToyRobotConfig:
    """Where the toy robot starts."""

    x: float = 0.0


class ToyRobot(Robot):
    """A base that integrates its velocity command on the caller's clock; an arm that is where it is told."""

    Config = ToyRobotConfig

    def __init__(self, x: float):
        self.pose = np.array([x, 0.0, 0.0])
        self.q = np.zeros(6)
        self.gripper = 0.0
        self.velocity = np.zeros(3)
        self.expires = 0.0
        self.last = time.monotonic()
        self.lock = threading.Lock()
        self.started = self.closed = False

    @classmethod
    def from_config(cls, config):
        return cls(config.x)

    def start(self):
        self.started = True

    def stop(self):
        self.velocity[:] = 0

    def close(self):
        self.closed = True

    def _advance(self):
        now = time.monotonic()
        if now > self.expires:
            self.velocity[:] = 0
        self.pose[0] += self.velocity[0] * (now - self.last)
        self.last = now

    def command_base(self, v_x, v_y, yaw_rate, timeout=None):
        with self.lock:
            self._advance()
            self.velocity[:] = (v_x, v_y, yaw_rate)
            self.expires = time.monotonic() + (timeout or 0.6)

    def stop_base(self):
        with self.lock:
            self._advance()
            self.velocity[:] = 0

    def command_arm(self, q):
        self.q = np.asarray(q, float).copy()

    def command_gripper(self, opening):
        self.gripper = float(opening)

    def state(self):
        with self.lock:
            self._advance()
            return RobotState(
                time.monotonic(), self.pose.copy(), 0.5, self.velocity.copy(), self.q.copy(), np.zeros(6), self.gripper
            )

    def perceive(self):
        return PerceptionEvent(time.monotonic(), self.pose.copy(), [], LocalGrid(0, 0, 0.1, np.zeros((2, 2), np.int8)))

    def open_door(self, door_id, position=None):
        raise ValueError("the toy robot has no doors")


@dataclass(frozen=True)
class ToyCameraConfig:
    """The toy camera's rate and lens."""

    fps: float = 15.0
    k1: float = -0.01


class ToyCamera(StereoCamera):
    """Grey frames at a fixed rate from its own thread, with a distorted lens to carry."""

    Config = ToyCameraConfig

    def __init__(self, config):
        super().__init__()
        self.config = config
        self.lens = LensModel(180.0, EYE, EYE, (EYE - 1) / 2, (EYE - 1) / 2, EYE / 2, (config.k1, 0.0, 0.0, 0.0))
        self._latest = None
        self._stop = threading.Event()
        self._thread = None

    @classmethod
    def from_config(cls, config, robot=None):
        return cls(config)

    def start(self):
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def stop(self):
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2)

    def latest(self):
        return self._latest

    def _run(self):
        n = 0
        while not self._stop.wait(1 / self.config.fps):
            n += 1
            image = np.full((EYE, 2 * EYE, 3), 90, np.uint8)
            self._latest = StereoFrame(image, n, time.time(), time.monotonic(), self.lens, 0.063)
            self._publish(self._latest)


@dataclass(frozen=True)
class ToyStickConfig:
    """The speed the toy device asks for."""

    speed: float = 0.4


class ToyStick(InputDevice):
    """A device at neutral for its first half second of use, then asking for one forward speed."""

    name = "toy-stick"
    Config = ToyStickConfig

    def __init__(self, config):
        self.speed = config.speed
        self.first_use = None

    @classmethod
    def from_config(cls, config):
        return cls(config)

    def present(self):
        return True

    def base_velocity(self, now):
        self.first_use = self.first_use or now
        return BaseReading(self.speed if now - self.first_use > 0.5 else 0.0, 0.0, 0.0, self.name)


@pytest.fixture
def toy_backends():
    registry.register(registry.ROBOT, "toy", ToyRobot)
    registry.register(registry.CAMERA, "toy", ToyCamera)
    registry.register(registry.INPUT, "toy-stick", f"{__name__}:ToyStick")
    yield
    for kind, name in ((registry.ROBOT, "toy"), (registry.CAMERA, "toy"), (registry.INPUT, "toy-stick")):
        registry.unregister(kind, name)


def test_the_server_runs_on_a_registered_robot_camera_and_input_device(toy_backends):
    cfg = local_config(
        robot="toy",
        robot_options={"x": 1.0},
        camera="toy",
        camera_options={"fps": 20.0},
        inputs=[("toy-stick", {"speed": 0.5})],
    )
    with ServerThread(cfg) as srv:
        rt = srv.runtime
        assert isinstance(rt.robot, ToyRobot) and rt.robot.started
        assert isinstance(rt.camera, ToyCamera) and rt.camera.config.fps == 20.0

        async def body():
            c = TeleopClient(srv.url, cfg.token)
            await c.connect()
            try:
                assert c.video["lens"]["distortion"] == [-0.01, 0.0, 0.0, 0.0]
                assert c.video["lens"]["model"] == "kannala-brandt"
                assert await until(lambda: len(c.frames) >= 5, 20), "no video from the toy camera"
                # The operator holds control and is live: the toy device drives the base.
                assert await until(lambda: rt.control.base_source == "toy-stick", 5)
                assert await until(lambda: rt.robot.state().base_pose[0] > 1.05, 5)
                markers = [f[0] for f in c.frames]
            finally:
                await c.close()
            # The operator gone, the base stops: nobody is live to drive it.
            assert await until(lambda: rt.robot.state().base_velocity[0] == 0.0, 2)
            return markers

        markers = asyncio.run(body())
        assert markers == sorted(markers)  # the frame numbers the toy camera gave, in order
    assert rt.robot.closed


def test_an_unknown_backend_or_option_is_a_clear_error(toy_backends):
    with pytest.raises(ValueError, match="unknown robot backend 'nope'.*sim"):
        registry.create(registry.ROBOT, "nope")
    with pytest.raises(ValueError, match="ToyRobot has no option y .*takes: x"):
        registry.create(registry.ROBOT, "toy", {"y": 1})
    assert "toy" in registry.names(registry.CAMERA) and "sim" in registry.names(registry.CAMERA)


def test_the_test_pattern_sweeps_its_bar_round_the_image_circle():
    """The bar is where the angle says (0.1 rad a frame, 0.3 rad wide), inside the circle only."""
    from teleop_cameras.test_pattern import TestPatternCamera, TestPatternConfig

    camera = TestPatternCamera(TestPatternConfig(eye_size=200, fps=200))
    camera.start()
    try:
        wait_for(lambda: camera.latest() is not None and camera.latest().frame_number >= 70, 20)
        frame = camera.latest()
    finally:
        camera.stop()
    n = 200
    v, u = np.mgrid[0:n, 0:n]
    inside = np.hypot(v - n / 2, u - n / 2) < n / 2
    wanted = inside & (
        np.abs(np.angle(np.exp(1j * (np.arctan2(v - n / 2, u - n / 2) - frame.frame_number * 0.1)))) < 0.15
    )
    eye = frame.image[:, :n, 0]
    assert frame.image.shape == (n, 2 * n, 3) and np.array_equal(frame.image[:, :n], frame.image[:, n:])
    bar = eye == 200
    assert bar.sum() > 0.03 * inside.sum()  # 0.3 rad of the turn
    assert (bar != wanted).sum() <= 0.01 * wanted.sum(), "the bar is not where its angle puts it"
    assert not (bar & ~inside).any() and (eye[~inside] == 0).all()

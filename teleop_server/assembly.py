"""What a server's configuration builds before the runtime wires it together: the robot,
its camera, microphone and speaker, the base devices (each from the backend registry),
and the transport's settings."""

from __future__ import annotations

import dataclasses
import logging

from teleop_hardware import registry
from teleop_hardware.camera import StereoCamera
from teleop_hardware.input_device import InputDevice
from teleop_hardware.robot import Robot
from teleop_server.config import ServerConfig
from teleop_webrtc.patches import PATCHES, BitrateLimits, SenderSettings

log = logging.getLogger(__name__)


def make_robot(config: ServerConfig) -> Robot:
    """The configured robot backend (`--robot`), from the registry."""
    return registry.create(registry.ROBOT, config.robot, config.robot_options)


def make_arm_process(robot: Robot, config: ServerConfig):
    """The arm in a control process of its own (`--control-process`), on the robot's own
    channel to its arm (started with the control loop, once the robot is connected); a
    robot that offers none is a clear error."""
    channel, model = robot.arm_channel(), robot.arm_model()
    if channel is None or model is None:
        raise ValueError(
            "--control-process: this robot's arm can only be commanded from the server's own process "
            f"({config.robot}); it needs a robot with an arm that offers a channel to it (sim, ros2, spot)"
        )
    from teleop_control.process_arm import ProcessArm

    c = config.control
    return ProcessArm(
        model,
        robot.arm_channel,  # asked again at each start: the credentials of that moment
        rate_hz=c.rate_hz,
        sample_timeout=c.arm_sample_timeout,
        server_timeout=c.heartbeat_timeout,
        realtime_priority=c.realtime_priority,
    )


def make_pose_link(arm, config: ServerConfig, sessions):
    """The pages' pose link in a process of its own (`--pose-link`), writing into the
    control process's shared memory: without one it is a clear error."""
    if not config.control.pose_link:
        return None
    if arm is None:
        raise ValueError("--pose-link hands the samples to the control process: it needs --control-process")
    from teleop_server.pose_link import PoseLink

    return PoseLink(arm, config, sessions)


def make_camera(config: ServerConfig, robot: Robot) -> StereoCamera:
    """The configured camera backend (`--camera`); the stream's eye size and rate are
    what it is asked for, where it takes them."""
    cls = registry.load(registry.CAMERA, config.camera)
    fields = {f.name for f in dataclasses.fields(cls.Config)}
    asked = {"eye_size": config.video.eye_size, "fps": config.video.fps}
    options = {k: v for k, v in asked.items() if k in fields} | dict(config.camera_options)
    return registry.create(registry.CAMERA, config.camera, options, robot=robot)


def make_audio(kind: str, name: str, options: dict, robot: Robot):
    """The robot's microphone or speaker, or None when it cannot be had: audio is
    reported missing, never fatal to the server."""
    try:
        return registry.create(kind, name, options, robot=robot)
    except Exception as e:
        log.error("no %s: %s: %s (the rest runs without it)", kind, type(e).__name__, e)
        return None


def make_inputs(config: ServerConfig) -> list[InputDevice]:
    """The configured base devices (`--pedal`, `--input`), in priority order."""
    devices = []
    for name, options in config.inputs:
        cls = registry.load(registry.INPUT, name)
        if any(f.name == "mapping" for f in dataclasses.fields(cls.Config)):
            options = {"mapping": config.control.mapping} | dict(options)
        devices.append(registry.create(registry.INPUT, name, options))
    return devices


def configure_transport(config: ServerConfig) -> bool:
    """The transport's changes for this server's settings; True for the low-latency pipeline."""
    v = config.video
    low_latency = v.pipeline == "low-latency"
    bitrates = (  # the baseline keeps aiortc's own
        (
            ("h264", BitrateLimits(v.bitrate_start, v.bitrate_min, v.bitrate_max)),
            ("vp8", BitrateLimits(min(v.bitrate_start, 1_500_000), min(v.bitrate_min, 250_000), v.bitrate_max)),
        )
        if low_latency
        else ()
    )
    PATCHES.for_sender(
        SenderSettings(
            loopback_ice=config.loopback_ice,
            zero_playout_delay=low_latency and v.playout_delay == "zero",
            transport_feedback=low_latency and v.transport_feedback,
            bitrates=bitrates,
        )
    )
    return low_latency

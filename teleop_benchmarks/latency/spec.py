"""What a latency run is: its client, pipeline, codec, size, rate, robot and link, the
scripted motion it drives, the targets it is held to, and the plan of runs."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

HAND0 = np.array([0.2, 1.2, -0.4])
STEP = np.array([0.0, 0.06, 0.0])  # a 6 cm step up: the arm moves in view
STEP_PERIOD = 1.5  # s between steps
POSE_RATE = 72.0  # Hz, a Quest's frame rate
#: Every Nth frame's decoded luma is compared with the one sent ...
QUALITY_EVERY = 10
#: ... and every Nth in the page: keeping one costs the emulated headset's CPU (every 10th
#: frame added 16-30 ms to its glass-to-glass p50 here), so it keeps a third as many.
QUALITY_EVERY_PAGE = 30
STILL_SECONDS = 8.0  # a still run: long enough to settle and be read
SHARP_SSIM = 0.97  # a still picture is sharp from when every kept frame is at least this
TARGETS = {
    "browser_g2g_p50": 35.0,
    "browser_g2g_p95": 50.0,
    "python_g2g_p50": 25.0,
    "camera_fps": 30.0,
    "control_p99": 2.0,
    "oneway_p95": 10.0,
    "mtp_p50": 100.0,
}


@dataclass(frozen=True)
class RunSpec:
    """One latency run: client, pipeline, codec, size, rate, length."""

    client: str = "python"  # python or browser
    codec: str = "h264"
    eye_size: int = 960
    fps: float = 30.0
    pipeline: str = "low-latency"  # or aiortc-default
    seconds: float = 20.0
    playout_delay: str = "zero"  # or "browser" (ours without the playout-delay extension)
    # "sim": the MuJoCo Spot inside the server; "spot": the server's Spot backend over the
    # Spot API to `teleop sim spot-api` in its own process (the test pattern as the camera,
    # since the sim's renderer does not cross processes); "ros2": the ROS 2 backend over DDS
    # to `teleop sim ros2` (a wheeled base) in its own process, the test pattern again.
    robot: str = "sim"
    record: bool = False  # the server also records the run (`--record`): what recording costs
    # A link profile (netlab.profiles): the robot relay-only through coturn, its uplink
    # through the impaired link; None: straight over loopback.
    network: str | None = None
    # Two-way audio on (`--audio`, the measuring microphone's bursts; the page speaks
    # bursts back): mouth-to-ear each way, and what audio costs glass-to-glass.
    audio: bool = False
    # "sim": the sim's renderer; "file:CLIP": a recorded clip played by the file camera at
    # its rate (the stack's own latency, without the renderer taking a core).
    camera: str = "sim"
    encoder: str = "auto"  # the server's --encoder
    # "moving": the arm steps in view and the pedal sweeps the base; "still": nothing moves
    # (the robot stands where it started, the label board in view): how soon the picture
    # is sharp, and the smallest stroke on the board that stays legible.
    scene: str = "moving"
    # How the page shows the video in the headset: "domes" (the fisheye stream on the page's
    # domes), or "media-layer" (the server sends VR180 and the headset's compositor draws it
    # as a stereo media layer; here Meta's layers polyfill over the emulated headset).
    video_path: str = "domes"
    # The arm's IK and commands in a control process of its own (`--control-process`; a robot
    # outside the server: ros2), fed each sample through shared memory as it arrives.
    control_process: bool = False
    # With the process: the client's samples on a peer of their own to the pose link's
    # process, which writes them into shared memory (`--pose-link`).
    pose_link: bool = False
    busy: int = 0  # this many processes spinning on the CPU beside the run (a loaded machine)

    @property
    def name(self) -> str:
        ours = "ours" if self.pipeline == "low-latency" else "plain-aiortc"
        if self.pipeline == "low-latency" and self.playout_delay != "zero":
            ours += "-browser-playout"
        where = {"sim": "", "spot": "-spot-api", "ros2": "-ros2"}[self.robot]
        where += "-recording" if self.record else ""
        where += f"-net-{self.network}" if self.network else ""
        where += "-audio" if self.audio else ""
        where += "-file-camera" if self.camera.startswith("file") else ""
        where += "" if self.encoder == "auto" else f"-{self.encoder}"
        where += "-still" if self.scene == "still" else ""
        where += "-media-layer" if self.video_path == "media-layer" else ""
        where += "-control-process" if self.control_process else ""
        where += "-pose-link" if self.pose_link else ""
        where += f"-busy{self.busy}" if self.busy else ""
        return f"{self.client}-{ours}-{self.codec}-{2 * self.eye_size}x{self.eye_size}@{self.fps:g}{where}"


def plan(
    quick: bool,
    matrix: bool,
    clients,
    baseline: bool,
    seconds: float | None,
    playout_compare: bool = False,
    robots=("sim",),
    record: bool = False,
    networks=(),
    audio: bool = False,
    still: bool = True,
    fps60: bool = False,
    media_layer: bool = False,
    control_process: bool = False,
    pose_link: bool = False,
) -> list[RunSpec]:
    secs = seconds or (5.0 if quick else 20.0)
    specs = []
    if matrix:
        for codec in ("h264", "vp8"):
            for eye in (480, 960):
                for fps in (30.0, 60.0):
                    specs.append(RunSpec("python", codec, eye, fps, "low-latency", secs))
        networks = tuple(networks) or ("good-4g", "poor-4g", "outage")
    for network in networks:  # ours and plain aiortc through the same link, one after the other
        for client in clients:
            specs.append(RunSpec(client, "h264", 960, 30.0, "low-latency", secs, network=network))
            if baseline:
                specs.append(RunSpec(client, "h264", 960, 30.0, "aiortc-default", secs, network=network))
    for client in clients:
        if still:  # the picture standing still: how soon it is sharp, and how legible
            specs.append(RunSpec(client, "h264", 960, 30.0, "low-latency", STILL_SECONDS, scene="still"))
            if baseline:
                specs.append(RunSpec(client, "h264", 960, 30.0, "aiortc-default", STILL_SECONDS, scene="still"))
        specs.append(RunSpec(client, "h264", 960, 30.0, "low-latency", secs))
        if fps60:  # the same run at 60 fps, next to it: the frame interval's share of the figures
            specs.append(RunSpec(client, "h264", 960, 60.0, "low-latency", secs))
        if media_layer and client == "browser":  # the compositor's path, next to the domes'
            specs.append(RunSpec(client, "h264", 960, 30.0, "low-latency", secs, video_path="media-layer"))
        if record:  # the same run with the recording on, next to it
            specs.append(RunSpec(client, "h264", 960, 30.0, "low-latency", secs, record=True))
        if audio and client == "browser":  # the same run with two-way audio, next to it
            specs.append(RunSpec(client, "h264", 960, 30.0, "low-latency", secs, audio=True))
        if playout_compare and client == "browser":
            specs.append(RunSpec(client, "h264", 960, 30.0, "low-latency", secs, playout_delay="browser"))
        if baseline:
            specs.append(RunSpec(client, "h264", 960, 30.0, "aiortc-default", secs))
        for robot in robots:
            if robot != "sim":
                specs.append(RunSpec(client, "h264", 960, 30.0, "low-latency", secs, robot=robot))
            if control_process:  # the arm in its own process, beside the server's loop
                specs.append(RunSpec(client, "h264", 960, 30.0, "low-latency", secs, robot=robot, control_process=True))
            if pose_link:  # and the samples read outside the server too
                specs.append(
                    RunSpec(
                        client,
                        "h264",
                        960,
                        30.0,
                        "low-latency",
                        secs,
                        robot=robot,
                        control_process=True,
                        pose_link=True,
                    )
                )
    return specs

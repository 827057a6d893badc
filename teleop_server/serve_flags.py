"""The flags of `teleop serve` that each set one field of `ServerConfig`: their defaults,
types and units come from the configuration (`teleop_server.cli_flags`)."""

from __future__ import annotations

from pathlib import Path

from teleop_hardware import registry
from teleop_hardware.equirect import PROJECTIONS
from teleop_server.cli_flags import Flag
from teleop_server.config import (
    AUTONOMY_MODES,
    CODECS,
    ENCODER_CHOICES,
    EXPLORE_MODES,
    PIPELINES,
    PLAYOUT_DELAYS,
    START_LEVELS,
)

FLAGS = (
    Flag(
        "--station",
        "station",
        "join a control station (its Zenoh endpoint: tcp/127.0.0.1:PORT, or tls/HOST:PORT with --station-ca); "
        "the password from TELEOP_STATION_PASSWORD",
        metavar="ENDPOINT",
        type=str,
    ),
    Flag(
        "--public-url",
        "public_url",
        "where pages reach this server (https://HOST:PORT): a fleet's operators may switch to this robot",
        metavar="URL",
        type=str,
    ),
    Flag("--robot-name", "robot_name", "this robot's name in the fleet (its credential's name at the station)"),
    Flag("--station-ca", "station_ca", "the CA that signed the station's certificate", metavar="PEM", type=Path),
    Flag("--port", "port", "the port to listen on"),
    Flag("--token", "token", "operator token (default: a fresh random one, printed)"),
    Flag("--robot", "robot", "robot backend", choices=tuple(registry.names(registry.ROBOT))),
    Flag(
        "--audio",
        "audio",
        "two-way audio: the robot's microphone to the headset (placed where it comes from), "
        "push-to-talk back to the robot's speaker",
    ),
    Flag(
        "--microphone",
        "microphone",
        "with --audio: the robot's microphone backend",
        choices=tuple(registry.names(registry.MICROPHONE)),
    ),
    Flag(
        "--speaker",
        "speaker",
        "with --audio: the robot's speaker backend (sim: kept, measured, written with --record)",
        choices=tuple(registry.names(registry.SPEAKER)),
    ),
    Flag("--http", "http", "plain HTTP, for use on this machine only (WebXR needs a secure context elsewhere)"),
    Flag(
        "--first-frame-timeout",
        "first_frame_timeout",
        "seconds the camera has for its first frame; without one the start fails, the robot stopped",
        metavar="S",
    ),
    Flag("--codec", "video.codec", "preferred video codec", choices=CODECS),
    Flag("--fps", "video.fps", "video frame rate (camera and stream)"),
    Flag("--eye-size", "video.eye_size", "pixels per eye; the stream is twice as wide"),
    Flag("--bitrate", "video.bitrate_start", "start bitrate, Mbit/s", scale=1e6),
    Flag(
        "--keep-frames-every",
        "video.keep_frames_every",
        "keep every Nth sent frame's luma for `teleop bench latency`'s picture quality (0: none)",
        metavar="N",
    ),
    Flag(
        "--encoder",
        "video.encoder",
        "H.264 encoder: auto (the first hardware one that opens: NVENC, Quick Sync, AMF, V4L2 mem2mem), "
        "or one by name; one that does not open here falls back to libx264 with a message",
        choices=ENCODER_CHOICES,
    ),
    Flag(
        "--projection",
        "video.projection",
        "each eye as the lens saw it (fisheye: the page's domes), or VR180 equirect for a headset's "
        "stereo media layer (WebXR layers; the domes where the browser has none)",
        choices=PROJECTIONS,
    ),
    Flag(
        "--intra-refresh",
        "video.intra_refresh",
        "periodic intra refresh instead of keyframes (a keyframe only when a receiver asks or the rate changes)",
    ),
    Flag(
        "--pipeline",
        "video.pipeline",
        "video pipeline: ours, or plain aiortc (its pacing and encoder defaults) for comparison",
        choices=PIPELINES,
    ),
    Flag(
        "--playout-delay",
        "video.playout_delay",
        "zero: the headset shows each frame as soon as it is decoded (RTP playout-delay "
        "extension); browser: its jitter buffer decides",
        choices=PLAYOUT_DELAYS,
    ),
    Flag(
        "--heartbeat-timeout",
        "control.heartbeat_timeout",
        "seconds without the page's heartbeat before the robot holds",
    ),
    Flag(
        "--max-frame-age",
        "control.max_frame_age",
        "seconds: an operator whose newest video frame is older is paused (the robot brakes and holds)",
    ),
    Flag(
        "--arm-sample-timeout",
        "control.arm_sample_timeout",
        "seconds without a controller sample before the clutch lets go (re-engaging where the hand is)",
    ),
    Flag(
        "--max-sample-lateness",
        "control.max_sample_lateness",
        "seconds: a controller sample this much later than the fastest recent one is dropped as too old",
    ),
    Flag(
        "--control-process",
        "control.process",
        "run the arm's IK, smoothing and commands in a process of their own, fed each controller sample "
        "through shared memory as it arrives, on a channel of their own to the robot's arm",
    ),
    Flag(
        "--pose-link",
        "control.pose_link",
        "with --control-process: the pages send their hand samples on a peer connection of their own "
        "to a process of its own, which writes them into the control process's shared memory "
        "(the sample never waits for the server's interpreter)",
    ),
    Flag(
        "--loopback-ice", "loopback_ice", "offer 127.0.0.1 to WebRTC (a client on this machine with no other network)"
    ),
    # A configuration made in code runs without autonomy unless asked; the command line,
    # what a person starts, runs the built-in one.
    Flag(
        "--autonomy",
        "autonomy",
        "the S-graph autonomy beside the operator: built in, an external system through the "
        "API, or none (teleoperation only)",
        choices=AUTONOMY_MODES,
        default="builtin",
    ),
    Flag(
        "--start-level",
        "start_level",
        "start the autonomy at this level (default: the robot holds until the operator acts)",
        choices=START_LEVELS,
        type=int,
    ),
    Flag("--explore", "explore_mode", "exploration mode", choices=EXPLORE_MODES),
    Flag(
        "--long-loss",
        "long_loss_after",
        "seconds of lost operator link before the autonomy returns to the last good node",
    ),
    Flag("--state-dir", "state_dir", "where the certificate is kept"),
    Flag(
        "--record",
        "record",
        "record the run (video as streamed, robot, operator, authority, S-graph, log) as MCAP files "
        "with a hash-chained manifest, in a new folder under DIR; check it with teleop record verify",
        metavar="DIR",
        type=Path,
    ),
    Flag(
        "--record-key",
        "record_key",
        "with --record: HMAC-sign the manifest's seal with this key; keep a copy off the robot and give it "
        "to teleop record verify --key-file",
        metavar="FILE",
        type=Path,
    ),
    Flag(
        "--foxglove",
        "foxglove_port",
        "with --record: also serve the recording live to the Foxglove app (WebSocket on 127.0.0.1:PORT)",
        metavar="PORT",
        type=int,
    ),
)

"""What `teleop serve` can be told: network, security, video and control settings."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from pedal.mapping import MappingConfig
from teleop_hardware.equirect import PROJECTIONS
from teleop_webrtc.encoder_backends import CHOICES as ENCODER_CHOICES
from teleop_webrtc.ice import IceSettings

CODECS = ("h264", "vp8")
PIPELINES = ("low-latency", "aiortc-default")
PLAYOUT_DELAYS = ("zero", "browser")
AUTONOMY_MODES = ("none", "builtin", "external")
EXPLORE_MODES = ("fast", "thorough")
START_LEVELS = (1, 2, 3)
DEFAULT_STATE_DIR = Path.home() / ".config" / "teleop"


@dataclass
class ControlSettings:
    """Rates and timeouts of the control loop, and the base devices' mapping."""

    rate_hz: float = 500.0  # a new controller sample waits at most 2 ms for its tick
    heartbeat_timeout: float = 0.3  # s without a heartbeat: base stops, arm holds
    base_command_timeout: float = 0.3  # each base command expires by itself after this
    max_sample_lateness: float = 0.2  # s later than the fastest sample seen: too old to use
    max_frame_age: float = 0.3  # s: a newer camera frame than this or the robot holds (no moving blind)
    # s without a controller sample: the clutch lets go, and re-engages where the hand is
    # then (tracking lost: what the hand did meanwhile is dropped, never caught up).
    arm_sample_timeout: float = 0.3
    realtime_priority: int | None = 20  # SCHED_FIFO priority of the loop's thread, where allowed
    # The arm's IK, smoothing and commands in a process of their own (teleop_control), fed
    # each sample as it arrives through shared memory; that process commands the arm on a
    # channel of its own (DDS, the Spot API, the in-process sim's inbox).
    process: bool = False
    # With the process: the pages' hand samples on a peer connection of their own, read in
    # a process of its own and written to the control process's shared memory from there.
    pose_link: bool = False
    mapping: MappingConfig = field(default_factory=MappingConfig)


@dataclass
class VideoSettings:
    """The stream: codec, rate, size, bitrates, pipeline and playout delay."""

    codec: str = "h264"  # preferred; the other stays offered as a fallback
    fps: float = 30.0
    eye_size: int = 960  # pixels per eye, square; the stream is 2 * eye_size wide
    bitrate_start: int = 2_500_000  # bits/s until the receiver's estimate arrives
    bitrate_min: int = 500_000
    bitrate_max: int = 6_000_000
    pipeline: str = "low-latency"  # or "aiortc-default": the plain-aiortc baseline for comparison
    # "zero": ask the browser to show frames as soon as decoded (RTP playout-delay
    # extension); "browser": leave the playout delay to the browser's jitter buffer.
    playout_delay: str = "zero"
    # The receiver's transport-wide feedback read at the sender (teleop_server.
    # transport_feedback): a link that slows is seen in the first frame after.
    transport_feedback: bool = True
    # Every Nth frame's luma as sent kept (the newest few) for the latency bench's picture
    # quality, read back through `/api/frames/N/luma`; 0: none kept.
    keep_frames_every: int = 0
    # The H.264 encoder: "auto" (the first hardware encoder that opens, else libx264) or
    # one by name (teleop_webrtc.encoder_backends); one that does not open falls back.
    encoder: str = "auto"
    # Periodic intra refresh instead of keyframes: no frame many times the others' size, and
    # a picture that lost a frame heals without asking; a keyframe only when a receiver
    # asks, the record wants one or the encoder reopens. Off by default: measured beside
    # periodic keyframes (every 600 frames) it cost 14 dB of PSNR at the median and 10 ms of
    # frame-ready-to-photon (docs/performance.md); a lossy link is where it pays.
    intra_refresh: bool = False
    # How each eye is sent: "fisheye" as the lens saw it (the page's domes match the lens),
    # or "vr180" (equirect, 180 degrees an eye, left-right) for a headset with WebXR layers,
    # whose compositor then samples the video itself as a stereo media layer.
    projection: str = "fisheye"

    def __post_init__(self):
        if self.projection not in PROJECTIONS:
            raise ValueError(f"projection must be one of {PROJECTIONS}, got {self.projection!r}")
        if self.playout_delay not in PLAYOUT_DELAYS:
            raise ValueError(f"playout_delay must be one of {PLAYOUT_DELAYS}, got {self.playout_delay!r}")
        if self.pipeline not in PIPELINES:
            raise ValueError(f"pipeline must be one of {PIPELINES}")
        if self.codec not in CODECS:
            raise ValueError(f"codec must be one of {CODECS}, got {self.codec!r}")
        if self.encoder not in ENCODER_CHOICES:
            raise ValueError(f"encoder must be one of {ENCODER_CHOICES}, got {self.encoder!r}")
        if not 1 <= self.fps <= 120:
            raise ValueError("fps must be within 1..120")


@dataclass
class ServerConfig:
    """Everything `teleop serve` is told."""

    host: str = "0.0.0.0"
    port: int = 8443
    token: str | None = None  # None: a fresh random token is printed at start
    http: bool = False  # plain HTTP: only for localhost (WebXR needs a secure context elsewhere)
    robot: str = "sim"  # a robot backend in hardware.registry
    robot_options: dict = field(default_factory=dict)  # that backend's Config fields
    camera: str = "sim"  # a camera backend in hardware.registry
    camera_options: dict = field(default_factory=dict)
    first_frame_timeout: float = 30.0  # s the camera has for its first frame, or the start fails
    max_streams_per_credential: int = 16  # console event and picture streams open at once, per credential
    # Two-way audio: the robot's microphone to the page, the operator's push-to-talk back
    # to the robot's speaker (`--audio`); each a backend in hardware.registry.
    audio: bool = False
    microphone: str = "sim"
    microphone_options: dict = field(default_factory=dict)
    speaker: str = "sim"
    speaker_options: dict = field(default_factory=dict)
    state_dir: Path = DEFAULT_STATE_DIR  # certificate, saved settings
    loopback_ice: bool = False  # offer 127.0.0.1 (same-machine clients in an isolated namespace)
    ice: IceSettings = field(default_factory=IceSettings)  # STUN/TURN servers, relay-only (a robot on 4G)
    # Base input devices in priority order, each (registry name, options); the headset's
    # thumbstick always comes after them. A pedal: ("pedal", {"port": PORT, "operator": NAME}).
    inputs: list = field(default_factory=list)
    video: VideoSettings = field(default_factory=VideoSettings)
    control: ControlSettings = field(default_factory=ControlSettings)
    autonomy: str = "none"  # none, builtin (the S-graph autonomy here), external (an S-graph system via the API)
    start_level: int | None = None  # start the autonomy at this level (None: the robot holds)
    explore_mode: str = "fast"  # fast (wide frontiers first) or thorough
    long_loss_after: float = 10.0  # s of lost operator link before the autonomy brings the robot back
    timeline: Path | None = None  # the mission timeline file (JSON lines), appended
    # A control station to join (Zenoh: tcp/HOST:PORT on loopback, tls/HOST:PORT with station_ca),
    # as robot_name; its password comes from TELEOP_STATION_PASSWORD.
    station: str | None = None
    robot_name: str = "robot"
    station_ca: Path | None = None
    station_password: str | None = None
    # Where pages reach this server (https://HOST:PORT), told to the fleet so an operator's
    # page can switch to this robot; None: not offered to other robots' operators.
    public_url: str | None = None
    record: Path | None = None  # record each run into a folder of its own here (MCAP, manifest)
    record_key: Path | None = None  # a key file: the manifest's seal HMAC-signed with it (keep a copy off the robot)
    foxglove_port: int | None = None  # with record: also the live Foxglove WebSocket server on loopback
    telemetry_hz: float = 5.0
    session_timeout: float = 15.0  # s of silence after which a client's session is closed
    pending_timeout: float = 10.0  # s a session may take to connect after its offer
    max_sessions: int = 8  # pages at once; more get 429
    max_pending_sessions: int = 4  # of those, still connecting
    api_rate: float = 40.0  # requests a second per client address on /api; more get 429 ...
    api_burst: float = 80.0  # ... once this many have come at once
    # A supervisor may reset any page's e-stop; an external S-graph system has its own
    # credential with an autonomy's rights only. None: a fresh random one at start.
    supervisor_token: str | None = None
    observer_token: str | None = None  # the console's watch-only credential
    sgraph_token: str | None = None

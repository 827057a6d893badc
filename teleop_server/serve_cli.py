"""`teleop serve` arguments -> ServerConfig; the server itself is imported only to run."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path


def parse_options(text: str) -> tuple[str, dict]:
    """ "NAME" or "NAME:key=value,key=value" -> (NAME, {key: value}); numbers become numbers."""
    name, _, rest = text.partition(":")
    options = {}
    for item in filter(None, rest.split(",")):
        key, eq, value = item.partition("=")
        if not eq or not key:
            raise argparse.ArgumentTypeError(f"expected key=value in {text!r}, got {item!r}")
        parsed: object = value
        for convert in (int, float):
            try:
                parsed = convert(value)
                break
            except ValueError:
                pass
        options[key.strip().replace("-", "_")] = parsed
    return name.strip(), options


def add_parser(sub) -> None:
    from teleop_hardware import registry
    from teleop_server.config import (
        AUTONOMY_MODES,
        CODECS,
        DEFAULT_STATE_DIR,
        EXPLORE_MODES,
        PIPELINES,
        PLAYOUT_DELAYS,
        START_LEVELS,
        ServerConfig,
        VideoSettings,
    )

    d, v = ServerConfig(), VideoSettings()
    p = sub.add_parser(
        "serve",
        help="the teleop server on a robot, ready for a headset",
        description="Serve the headset page, stream stereo video over WebRTC and run the "
        "control loop. HTTPS with a self-signed certificate unless --http.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument(
        "--host", default=None, help=f"address to listen on (default: {d.host}; with --http, 127.0.0.1 only)"
    )
    p.add_argument("--port", type=int, default=d.port)
    p.add_argument("--token", default=None, help="operator token (default: a fresh random one, printed)")
    p.add_argument("--robot", default=d.robot, choices=registry.names(registry.ROBOT), help="robot backend")
    p.add_argument(
        "--robot-option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="an option of the robot backend's Config (repeatable)",
    )
    p.add_argument(
        "--camera",
        default=d.camera,
        type=_camera_arg,
        metavar="NAME[:SOURCE]",
        help=f"camera backend ({', '.join(registry.names(registry.CAMERA))}); real cameras name their "
        "source: v4l2:/dev/video0,/dev/video2 (two UVC devices, left first), sbs:/dev/video0 (one "
        "side-by-side device), file:PATH (a side-by-side recording)",
    )
    p.add_argument(
        "--camera-calibration",
        default=None,
        metavar="FILE",
        help="the pair's calibration (`teleop camera calibrate`): the eyes resampled to the ideal, rectified lens",
    )
    p.add_argument(
        "--camera-option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="an option of the camera backend's Config (repeatable)",
    )
    p.add_argument(
        "--audio",
        action="store_true",
        help="two-way audio: the robot's microphone to the headset (placed where it comes from), "
        "push-to-talk back to the robot's speaker",
    )
    p.add_argument(
        "--microphone",
        default="sim",
        choices=registry.names(registry.MICROPHONE),
        help="with --audio: the robot's microphone backend",
    )
    p.add_argument(
        "--speaker",
        default="sim",
        choices=registry.names(registry.SPEAKER),
        help="with --audio: the robot's speaker backend (sim: kept, measured, written with --record)",
    )
    p.add_argument(
        "--input",
        action="append",
        default=[],
        type=parse_options,
        metavar="NAME[:KEY=VALUE,...]",
        help=f"a base input device ({', '.join(registry.names(registry.INPUT))}), in priority order "
        "after --pedal; the headset's thumbstick comes last",
    )
    p.add_argument(
        "--http",
        action="store_true",
        help="plain HTTP, for use on this machine only (WebXR needs a secure context elsewhere)",
    )
    p.add_argument(
        "--first-frame-timeout",
        type=float,
        default=d.first_frame_timeout,
        metavar="S",
        help="seconds the camera has for its first frame; without one the start fails, the robot stopped",
    )
    p.add_argument("--codec", default=v.codec, choices=CODECS, help="preferred video codec")
    p.add_argument("--fps", type=float, default=v.fps, help="video frame rate (camera and stream)")
    p.add_argument("--eye-size", type=int, default=v.eye_size, help="pixels per eye; the stream is twice as wide")
    p.add_argument("--bitrate", type=float, default=v.bitrate_start / 1e6, help="start bitrate, Mbit/s")
    p.add_argument("--max-bitrate", type=float, default=v.bitrate_max / 1e6, help="ceiling, Mbit/s")
    p.add_argument(
        "--pipeline",
        default=v.pipeline,
        choices=PIPELINES,
        help="video pipeline: ours, or plain aiortc (its pacing and encoder defaults) for comparison",
    )
    p.add_argument(
        "--playout-delay",
        default=v.playout_delay,
        choices=PLAYOUT_DELAYS,
        help="zero: the headset shows each frame as soon as it is decoded (RTP playout-delay "
        "extension); browser: its jitter buffer decides",
    )
    p.add_argument(
        "--transport-feedback",
        default="on" if v.transport_feedback else "off",
        choices=("on", "off"),
        help="on: offer transport-wide feedback, and read from it a link that slows within a frame; "
        "off: REMB, NACKed loss and receiver reports only",
    )
    p.add_argument("--pedal", default=None, metavar="PORT", help="serial port (or pty) of the foot pedal")
    p.add_argument("--pedal-operator", default="default", help="whose pedal calibration to load")
    p.add_argument(
        "--heartbeat-timeout",
        type=float,
        default=d.control.heartbeat_timeout,
        help="seconds without the page's heartbeat before the robot holds",
    )
    p.add_argument(
        "--max-frame-age",
        type=float,
        default=d.control.max_frame_age,
        help="seconds: an operator whose newest video frame is older is paused (the robot brakes and holds)",
    )
    p.add_argument(
        "--arm-sample-timeout",
        type=float,
        default=d.control.arm_sample_timeout,
        help="seconds without a controller sample before the clutch lets go (re-engaging where the hand is)",
    )
    p.add_argument(
        "--max-sample-lateness",
        type=float,
        default=d.control.max_sample_lateness,
        help="seconds: a controller sample this much later than the fastest recent one is dropped as too old",
    )
    p.add_argument(
        "--ice-config",
        type=Path,
        metavar="FILE",
        help="STUN/TURN servers and credentials (TOML, owner-only: stun, turn, username, credential or "
        "secret, ttl, relay_only, page_turn); flags below override it",
    )
    p.add_argument("--stun", action="append", metavar="URL", help="a STUN server (stun:host:port); repeatable")
    p.add_argument(
        "--turn",
        action="append",
        metavar="URL",
        help="a TURN server (turn:host:port?transport=udp|tcp, turns:host:port); repeatable. Its credential "
        "comes from TELEOP_TURN_CREDENTIAL, or coturn's shared secret from TELEOP_TURN_SECRET (short-lived "
        "credentials per page), or the --ice-config file",
    )
    p.add_argument("--turn-user", metavar="NAME", help="the TURN username (with a fixed credential)")
    p.add_argument(
        "--page-turn",
        action="append",
        metavar="URL",
        help="the TURN server's address as pages reach it, where it differs from the robot's; repeatable",
    )
    p.add_argument(
        "--relay-only",
        action="store_true",
        help="both ends use the TURN relay only (never a direct address): a robot behind carrier NAT",
    )
    p.add_argument(
        "--loopback-ice",
        action="store_true",
        help="offer 127.0.0.1 to WebRTC (a client on this machine with no other network)",
    )
    p.add_argument(
        "--autonomy",
        default="builtin",
        choices=AUTONOMY_MODES,
        help="the S-graph autonomy beside the operator: built in, an external system through the "
        "API, or none (teleoperation only)",
    )
    p.add_argument(
        "--start-level",
        type=int,
        choices=START_LEVELS,
        default=None,
        help="start the autonomy at this level (default: the robot holds until the operator acts)",
    )
    p.add_argument("--explore", default=EXPLORE_MODES[0], choices=EXPLORE_MODES, help="exploration mode")
    p.add_argument(
        "--long-loss",
        type=float,
        default=d.long_loss_after,
        help="seconds of lost operator link before the autonomy returns to the last good node",
    )
    p.add_argument(
        "--timeline",
        type=Path,
        default=None,
        help="append the mission timeline here (JSON lines; default: STATE_DIR/timeline.jsonl)",
    )
    p.add_argument("--state-dir", type=Path, default=DEFAULT_STATE_DIR, help="where the certificate is kept")
    p.add_argument(
        "--record",
        type=Path,
        default=None,
        metavar="DIR",
        help="record the run (video as streamed, robot, operator, authority, S-graph, log) as MCAP files "
        "with a hash-chained manifest, in a new folder under DIR; check it with teleop record verify",
    )
    p.add_argument(
        "--record-key",
        type=Path,
        default=None,
        metavar="FILE",
        help="with --record: HMAC-sign the manifest's seal with this key; keep a copy off the robot and give it "
        "to teleop record verify --key-file",
    )
    p.add_argument(
        "--foxglove",
        type=int,
        default=None,
        metavar="PORT",
        help="with --record: also serve the recording live to the Foxglove app (WebSocket on 127.0.0.1:PORT)",
    )
    p.add_argument(
        "--exit-with-parent",
        action="store_true",
        help="stop when the process that started this one ends (a benchmark's or rehearsal's server)",
    )
    p.set_defaults(func=_cmd_serve)


def config_from_args(args):
    from teleop_server.config import ServerConfig, VideoSettings
    from teleop_webrtc import ice

    inputs = ([("pedal", {"port": args.pedal, "operator": args.pedal_operator})] if args.pedal else []) + args.input
    cfg = ServerConfig(
        host=_listen_address(args),
        port=args.port,
        token=args.token,
        http=args.http,
        robot=args.robot,
        robot_options=_options(args.robot_option),
        camera=args.camera[0],
        camera_options=_camera_options(args),
        state_dir=args.state_dir,
        record=args.record,
        record_key=args.record_key,
        foxglove_port=args.foxglove,
        loopback_ice=args.loopback_ice,
        inputs=inputs,
        audio=args.audio,
        microphone=args.microphone,
        speaker=args.speaker,
        video=VideoSettings(
            codec=args.codec,
            fps=args.fps,
            eye_size=args.eye_size,
            bitrate_start=int(args.bitrate * 1e6),
            bitrate_max=int(max(args.max_bitrate, args.bitrate) * 1e6),
            pipeline=args.pipeline,
            playout_delay=args.playout_delay,
            transport_feedback=args.transport_feedback == "on",
        ),
    )
    cfg.first_frame_timeout = args.first_frame_timeout
    cfg.control.heartbeat_timeout = args.heartbeat_timeout
    cfg.control.max_frame_age = args.max_frame_age
    cfg.control.arm_sample_timeout = args.arm_sample_timeout
    cfg.control.max_sample_lateness = args.max_sample_lateness
    try:
        cfg.ice = ice.settings_from(
            args.ice_config,
            stun=args.stun,
            turn=args.turn,
            username=args.turn_user,
            page_turn=args.page_turn,
            relay_only=args.relay_only,
        )
    except ice.IceConfigError as e:
        raise SystemExit(f"teleop serve: {e}") from None
    cfg.autonomy, cfg.start_level, cfg.explore_mode = args.autonomy, args.start_level, args.explore
    cfg.long_loss_after = args.long_loss
    cfg.timeline = args.timeline or (args.state_dir / "timeline.jsonl" if args.autonomy != "none" else None)
    return cfg


def _listen_address(args) -> str:
    """Plain HTTP listens on this machine only, unless an address is given (with a warning)."""
    from teleop_server.config import ServerConfig

    if args.host is None:
        return "127.0.0.1" if args.http else ServerConfig().host
    if args.http and args.host not in ("127.0.0.1", "localhost", "::1"):
        logging.getLogger("teleop").warning(
            "plain HTTP on %s: the token and the video cross the network unencrypted; use HTTPS off this machine",
            args.host,
        )
    return args.host


def _camera_arg(value: str) -> tuple[str, str]:
    from teleop_hardware import registry

    name, _, source = value.partition(":")
    if name not in registry.names(registry.CAMERA):
        raise argparse.ArgumentTypeError(
            f"unknown camera {name!r} (choose from {', '.join(registry.names(registry.CAMERA))})"
        )
    return name, source


def _camera_options(args) -> dict:
    options = _options(args.camera_option)
    if args.camera[1]:
        options["source"] = args.camera[1]
    if args.camera_calibration:
        options["calibration"] = args.camera_calibration
    return options


def _options(items: list[str]) -> dict:
    return parse_options("backend:" + ",".join(items))[1]


def _cmd_serve(args) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    logging.getLogger("aioice").setLevel(logging.WARNING)
    logging.getLogger("aiortc").setLevel(logging.WARNING)
    from teleop_server import serve

    return serve.run(config_from_args(args), exit_with_parent=args.exit_with_parent)

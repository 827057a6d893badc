"""`teleop serve` arguments -> ServerConfig; the server itself is imported only to run."""

from __future__ import annotations

import argparse
import logging
import os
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


def _add_backend_flags(p, defaults) -> None:
    """The backends' own options, the camera's source and the base devices."""
    from teleop_hardware import registry

    p.add_argument(
        "--host", default=None, help=f"address to listen on (default: {defaults.host}; with --http, 127.0.0.1 only)"
    )
    for kind in ("robot", "camera"):
        p.add_argument(
            f"--{kind}-option",
            action="append",
            default=[],
            metavar="KEY=VALUE",
            help=f"an option of the {kind} backend's Config (repeatable)",
        )
    p.add_argument(
        "--camera",
        default=defaults.camera,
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
        "--input",
        action="append",
        default=[],
        type=parse_options,
        metavar="NAME[:KEY=VALUE,...]",
        help=f"a base input device ({', '.join(registry.names(registry.INPUT))}), in priority order "
        "after --pedal; the headset's thumbstick comes last",
    )
    p.add_argument("--pedal", default=None, metavar="PORT", help="serial port (or pty) of the foot pedal")
    p.add_argument("--pedal-operator", default="default", help="whose pedal calibration to load")


def _add_link_flags(p, video) -> None:
    """The video's ceiling and feedback, and how the link is reached (STUN, TURN)."""
    p.add_argument("--max-bitrate", type=float, default=video.bitrate_max / 1e6, help="ceiling, Mbit/s")
    p.add_argument(
        "--transport-feedback",
        default="on" if video.transport_feedback else "off",
        choices=("on", "off"),
        help="on: offer transport-wide feedback, and read from it a link that slows within a frame; "
        "off: REMB, NACKed loss and receiver reports only",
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


def add_parser(sub) -> None:
    from teleop_server.config import ServerConfig

    defaults = ServerConfig()
    p = sub.add_parser(
        "serve",
        help="the teleop server on a robot, ready for a headset",
        description="Serve the headset page, stream stereo video over WebRTC and run the "
        "control loop. HTTPS with a self-signed certificate unless --http.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    from teleop_server.serve_flags import FLAGS

    for flag in FLAGS:
        flag.add(p, defaults)
    _add_backend_flags(p, defaults)
    _add_link_flags(p, defaults.video)
    p.add_argument(
        "--timeline",
        type=Path,
        default=None,
        help="append the mission timeline here (JSON lines; default: STATE_DIR/timeline.jsonl)",
    )
    p.add_argument(
        "--exit-with-parent",
        action="store_true",
        help="stop when the process that started this one ends (a benchmark's or rehearsal's server)",
    )
    p.set_defaults(func=_cmd_serve)


def config_from_args(args):
    import dataclasses

    from teleop_server.cli_flags import apply_all
    from teleop_server.config import ServerConfig
    from teleop_server.serve_flags import FLAGS
    from teleop_webrtc import ice

    cfg = ServerConfig()
    apply_all(FLAGS, cfg, args)
    cfg.host = _listen_address(args)
    cfg.robot_options = _options(args.robot_option)
    cfg.camera, cfg.camera_options = args.camera[0], _camera_options(args)
    cfg.inputs = ([("pedal", {"port": args.pedal, "operator": args.pedal_operator})] if args.pedal else []) + args.input
    cfg.video.bitrate_max = int(max(args.max_bitrate, args.bitrate) * 1e6)
    cfg.video.transport_feedback = args.transport_feedback == "on"
    cfg.video = dataclasses.replace(cfg.video)  # checked again, as made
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
    cfg.timeline = args.timeline or (args.state_dir / "timeline.jsonl" if args.autonomy != "none" else None)
    cfg.station_password = os.environ.get("TELEOP_STATION_PASSWORD") or None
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

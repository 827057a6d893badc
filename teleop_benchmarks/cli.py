"""`teleop bench NAME`: every benchmark by name, each printing p50/p95/p99 figures."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from teleop_netlab.profiles import PROFILES
from teleop_webrtc.encoder_backends import CHOICES as ENCODER_CHOICES

BENCHMARKS = {
    "sim": ("physics rate and jitter, stereo camera frame time (render + remap)", "sim.bench"),
    "ik": ("IK and ruckig time per tick, tracking error, peak joint motion against the limits", "ik.bench"),
    "pedal": ("pedal frame -> body velocity latency through a pty, parser throughput", "pedal.bench"),
    "sgraph": ("S-graph update and planning + job selection time against graph size", "sgraph_link.bench"),
    "camera": (
        "real stereo cameras: capture -> frame ready per stage at 2x1280x720 and 2x1920x1080 (file source)",
        "teleop_cameras.bench",
    ),
    "record": (
        "the mission record: a caller's hand-over p50/p95/p99, a 500 Hz loop's lateness beside it, CPU, bytes/min",
        "teleop_benchmarks.record",
    ),
    "console": (
        "the operator console: graph change -> screen p50/p95/p99 and its frame rate, up to 1,000 places",
        "teleop_benchmarks.console",
    ),
    "ingest": (
        "an external S-graph system pushing a building as changes, an operator connected: health and "
        "data-channel ping p99 before and during, robot holds, change -> console; 1,000 to 20,000 places",
        "teleop_benchmarks.ingest",
    ),
    "drop": (
        "a bandwidth drop over the test network: time under the cap, longest freeze, overflow; "
        "with the receiver's transport-wide feedback and without",
        "teleop_benchmarks.bandwidth_drop",
    ),
    "fleet": (
        "the control station: allocation time against robots x places, a robot's change -> the station "
        "p50/p95/p99, the station's CPU and memory with 20 robots, bytes a minute per robot",
        "teleop_benchmarks.fleet",
    ),
    "latency": (
        "glass-to-glass and its stages, control, motion-to-photon, pedal, data channel; "
        "Python and browser clients, beside plain aiortc",
        "teleop_benchmarks.latency",
    ),
}


def _cmd_bench(args) -> int:
    import importlib

    if args.name not in BENCHMARKS:
        print(f"unknown benchmark {args.name!r}; choose from {', '.join(BENCHMARKS)}", file=sys.stderr)
        return 2
    out_dir = Path(args.out) if args.out else None
    if getattr(args, "compare", None):
        if args.name != "latency":
            print("--compare is for the latency bench", file=sys.stderr)
            return 2
        from teleop_benchmarks.latency.compare import compare

        grown = compare(args.compare, args.argv[args.argv.index("latency") + 1 :], args.rounds, out_dir)["grown"]
        return 1 if grown else 0
    module = importlib.import_module(BENCHMARKS[args.name][1])
    extra = {}
    if args.name == "latency":
        extra = {
            "matrix": args.matrix,
            "clients": tuple(args.clients.split(",")),
            "baseline": not args.no_baseline,
            "seconds": args.seconds,
            "playout_compare": args.playout_compare,
            "robots": ("sim", *[r for r in args.robot.split(",") if r != "sim"]),
            "record": args.record,
            "networks": tuple(args.network or ()),
            "only_networks": args.network_only,
            "audio": args.audio,
            "camera": args.camera,
            "encoder": args.encoder,
            "still": not args.no_still,
            "fps60": args.fps60,
            "media_layer": args.media_layer,
            "control_process": args.control_process,
            "pose_link": args.pose_link,
            "busy": args.busy,
        }
    results = module.run(quick=args.quick, out_dir=out_dir, **extra)
    width = max(len(k) for k in results)
    print(f"\nteleop bench {args.name}{' (quick)' if args.quick else ''}")
    for k, v in results.items():
        print(f"  {k:<{width}}  {v:10.3f}" if isinstance(v, float) else f"  {k:<{width}}  {v:>10}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(results, indent=2) + "\n")
        print(f"figures written to {args.json}")
    if out_dir:
        print(f"plots in {out_dir}/")
    return 0


def _robots(text: str) -> str:
    robots = [r for r in text.split(",") if r]
    bad = [r for r in robots if r not in ("sim", "spot", "ros2")]
    if bad or not robots:
        raise argparse.ArgumentTypeError(f"robots are sim, spot and ros2 (comma-separated), not {text!r}")
    return ",".join(robots)


def add_parser(sub) -> None:
    names = "; ".join(f"{k}: {v[0]}" for k, v in BENCHMARKS.items())
    bench = sub.add_parser(
        "bench", help="benchmarks that print p50/p95/p99 figures", description=f"Benchmarks. {names}."
    )
    bench.add_argument("name", choices=sorted(BENCHMARKS), help="which benchmark")
    bench.add_argument("--quick", action="store_true", help="a short run")
    bench.add_argument("--json", metavar="PATH", help="write the figures as a flat JSON object")
    bench.add_argument("--out", metavar="DIR", help="folder for plots (PNG)")
    group = bench.add_argument_group("latency only")
    _add_latency_arguments(group)
    _add_robot_arguments(group)
    bench.set_defaults(func=_cmd_bench)


def _add_robot_arguments(lat) -> None:
    """`teleop bench latency`'s robots, the arm's control process and the machine's load."""
    lat.add_argument(
        "--robot",
        type=_robots,
        default="sim",
        metavar="sim|spot|ros2[,...]",
        help="spot: also run through the Spot backend against `teleop sim spot-api` in its own process; "
        "ros2: through the ROS 2 backend over DDS against `teleop sim ros2` (a wheeled base with its arm); "
        "spot,ros2: both, beside the in-process sim, in one run",
    )
    lat.add_argument(
        "--control-process",
        action="store_true",
        help="also a run with the arm's IK and commands in a control process of its own, for each robot",
    )
    lat.add_argument(
        "--pose-link",
        action="store_true",
        help="also a run with the control process and the client's samples on a pose link of their "
        "own, read outside the server's interpreter, for each robot",
    )
    lat.add_argument(
        "--busy",
        type=int,
        default=0,
        metavar="N",
        help="N processes spinning on the CPU beside every run (a loaded machine)",
    )


def _add_latency_arguments(lat) -> None:
    """`teleop bench latency`'s own flags: which runs, beside which, on what."""
    lat.add_argument("--matrix", action="store_true", help="also compare codecs, sizes and rates (Python client)")
    lat.add_argument("--clients", default="python,browser", help="python, browser or both")
    lat.add_argument("--no-baseline", action="store_true", help="skip the plain-aiortc comparison runs")
    lat.add_argument(
        "--60fps",
        dest="fps60",
        action="store_true",
        help="also the main run at 60 fps capture and stream, beside the 30 fps one",
    )
    lat.add_argument(
        "--media-layer",
        action="store_true",
        help="also the browser's main run with the video as a stereo media layer (the server sends VR180; WebXR "
        "layers from Meta's polyfill), beside the domes",
    )
    lat.add_argument(
        "--no-still",
        action="store_true",
        help="skip the still runs (how soon a still picture is sharp; the label board's smallest legible stroke)",
    )
    lat.add_argument("--seconds", type=float, default=None, help="length of each run")
    lat.add_argument(
        "--record", action="store_true", help="also each run with the server recording it (what recording costs)"
    )
    lat.add_argument(
        "--network",
        action="append",
        metavar="PROFILE",
        choices=tuple(PROFILES),
        help="also run through the test network (coturn, relay-only, the robot's uplink impaired) with this "
        "link profile, ours beside plain aiortc; repeatable (--matrix runs good-4g, poor-4g and outage)",
    )
    lat.add_argument("--network-only", action="store_true", help="with --network: only the runs over the test network")
    lat.add_argument(
        "--audio",
        action="store_true",
        help="also a browser run with two-way audio: mouth-to-ear each way, glass-to-glass with audio on",
    )
    lat.add_argument(
        "--camera",
        default="sim",
        metavar="sim|file[:CLIP]",
        help="file:CLIP: the file camera plays a recorded side-by-side clip at its rate instead of the sim "
        "rendering (the stack alone); file: the sim's own clip, rendered once into the results folder",
    )
    lat.add_argument(
        "--encoder",
        default="auto",
        choices=ENCODER_CHOICES,
        help="the server's H.264 encoder (auto: a hardware one where it opens, else libx264)",
    )
    lat.add_argument(
        "--compare",
        metavar="REV",
        help="run the same bench at commit REV and on the working tree, alternately in this session, and "
        "print each figure side by side (exit status 1 where one got worse)",
    )
    lat.add_argument("--rounds", type=int, default=2, help="with --compare: rounds of each side")
    lat.add_argument(
        "--playout-compare",
        action="store_true",
        help="also run ours in the browser without the zero playout-delay extension",
    )

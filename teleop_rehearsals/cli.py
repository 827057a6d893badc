"""`teleop mission` and `teleop screenshots`: the rehearsed field experiment and the docs' pictures."""

from __future__ import annotations

from pathlib import Path

BOTTLES = ("bottle_1", "bottle_2")


def _cmd_mission(args) -> int:
    import logging

    from teleop_rehearsals import mission

    logging.basicConfig(level=logging.WARNING)
    if args.operator == "person" and args.fault:
        print("teleop mission: faults are injected by the scripted operator; a person makes their own")
        return 2
    cfg = mission.MissionConfig(
        out_dir=Path(args.out),
        eye_size=args.eye_size,
        faults=tuple(args.fault or ()),
        bottles=tuple(args.bottles.split(",")) if args.bottles else (() if args.robot == "ros2" else BOTTLES),
        until=args.until,
        time_limit=args.time_limit,
        operator=args.operator,
        host=args.host,
        port=args.port,
        pedal=args.pedal,
        robot=args.robot,
        record=args.record,
        console=args.console,
    )
    if args.robots:
        from teleop_rehearsals import fleet_mission

        report = fleet_mission.run(cfg, tuple(args.robots.split(",")))
        for name, r in report["robots"].items():
            print(f"{name}: {r['distance_driven_m']:.1f} m driven, {r['places']} places, {r['requests']} requests")
        found = {k: v["found_by"] for k, v in report["hazards_found"].items()}
        print(f"\nbottles in the box: {report['bottles_in_box']}; hazards found by: {found}")
        print(f"reports: {Path(args.out) / 'report.json'}, map.png; per robot in {Path(args.out)}/<robot>/")
        return 0 if not report.get("error") else 1
    report = mission.run(cfg)
    print(
        f"\nbottles in the box: {report['bottles_in_box']}; hazards found: {sorted(report['hazards_found'])}; "
        f"{len(report['handovers'])} handovers; {report['distance_driven_m']:.1f} m driven"
    )
    print(f"report: {Path(args.out) / 'report.html'} and report.json")
    return 0 if not report.get("error") else 1


def _cmd_screenshots(args) -> int:
    from teleop_rehearsals import screenshots

    for path in screenshots.run(Path(args.out), eye_size=args.eye_size):
        print(f"wrote {path}")
    return 0


def add_mission_parser(sub) -> None:
    mis = sub.add_parser(
        "mission",
        help="the paper's field experiment rehearsed in the sim, end to end",
        description="Start the lab with three hazards, the server, the autonomy at level 1 and an "
        "operator: the scripted one in the real page (headless Chromium, emulated "
        "Quest 3), or a person in a headset (--operator person: the server listens "
        "over HTTPS and prints the address); write a report.",
    )
    mis.add_argument("scenario", choices=("drug-lab",))
    mis.add_argument(
        "--operator", choices=("scripted", "person"), default="scripted", help="who answers the autonomy's requests"
    )
    mis.add_argument("--host", default="0.0.0.0", help="with --operator person: address to listen on")
    mis.add_argument("--port", type=int, default=8443, help="with --operator person: port")
    mis.add_argument(
        "--pedal",
        default=None,
        metavar="PORT",
        help="with --operator person: the foot pedal's serial port (else the left thumbstick)",
    )
    mis.add_argument(
        "--robot",
        choices=("sim", "spot", "ros2"),
        default="sim",
        help="sim: the MuJoCo Spot in the server's process; spot: the same sim in its own process behind "
        "the Spot API, the server on the Spot backend; ros2: a wheeled base of another make without an arm "
        "(teleop sim ros2 in the lab) over DDS, exploring and asking only what it can act on "
        "(scripted operator only)",
    )
    mis.add_argument(
        "--robots",
        default=None,
        metavar="SPOT,ros2",
        help="a fleet: sim,ros2 or spot,ros2: the Spot (as --robot says) and the base of another make without "
        "an arm, each in its own copy of the lab, joined to one control station (teleop station in this "
        "process); the bottles either finds are carried by the Spot; a report per robot and for the mission",
    )
    mis.add_argument("--out", default="results/mission", help="report folder")
    mis.add_argument("--record", action="store_true", help="also record the run (MCAP, manifest) in OUT/record")
    mis.add_argument(
        "--console",
        action="store_true",
        help="a supervisor watches on the operator console (a second browser): its screenshots in OUT",
    )
    mis.add_argument(
        "--fault",
        action="append",
        choices=("drop-link", "unplug-pedal"),
        help="inject a fault during the first carry (repeatable)",
    )
    mis.add_argument(
        "--bottles",
        default=None,
        help="the bottles the operator brings to the box (default: both; none on the ROS 2 base, without an arm)",
    )
    mis.add_argument(
        "--until",
        choices=("bottles", "hazards", "explored"),
        default="explored",
        help="end once the bottles are handled, once every hazard is found and answered, or once the lab is explored",
    )
    mis.add_argument("--eye-size", type=int, default=480)
    mis.add_argument("--time-limit", type=float, default=900.0)
    mis.set_defaults(func=_cmd_mission)


def add_screenshots_parser(sub) -> None:
    shots = sub.add_parser("screenshots", help="the docs' screenshots: desktop fallback and the headset's eyes")
    shots.add_argument("--out", default="docs/img", help="output folder")
    shots.add_argument("--eye-size", type=int, default=960)
    shots.set_defaults(func=_cmd_screenshots)


def _cmd_replay(args) -> int:
    from teleop_rehearsals.replay import replay

    report = replay(args.record, args.out, export=args.export)
    for line in report["skipped"]:
        print(line)
    print(
        f"{len(report['handovers'])} handovers, {report['distance_driven_m']:.1f} m driven, "
        f"hazards: {sorted(report['hazards_found'])}; report: {args.out / 'report.html'}"
    )
    if args.export:
        print(f"{args.export} eye: {args.out / (args.export + '_eye.mp4')} ({report['exported_frames']} frames)")
    return 0


def add_replay_parser(sub) -> None:
    rep = sub.add_parser(
        "replay",
        help="the mission report rebuilt from a recording (teleop serve --record)",
        description="Rebuild report.html and report.json from a record folder or one MCAP file; "
        "--export writes one eye's video as MP4.",
    )
    rep.add_argument("record", type=Path, help="a record folder (MCAP files and manifest.json) or one MCAP file")
    rep.add_argument("--out", type=Path, default=Path("results/replay"), help="report folder")
    rep.add_argument("--export", choices=("left", "right"), default=None, help="also one eye's video as MP4")
    rep.set_defaults(func=_cmd_replay)

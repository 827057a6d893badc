"""`teleop`: the one command-line entry point of the stack.

Each subcommand lives beside the part it drives; this module only wires them up, and
imports lazily so `teleop --help` is instant.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

BENCHMARKS = {
    "sim": ("physics rate and jitter, stereo camera frame time (render + remap)", "sim.bench"),
    "ik": ("IK and ruckig time per tick, tracking error, peak joint motion against the limits", "ik.bench"),
    "pedal": ("pedal frame -> body velocity latency through a pty, parser throughput", "pedal.bench"),
    "sgraph": ("S-graph update and planning + job selection time against graph size", "sgraph_link.bench"),
    "latency": ("glass-to-glass and its stages, control, motion-to-photon, pedal, data channel; "
                "Python and browser clients, beside plain aiortc", "sim.latency_bench"),
}


def _cmd_sim_run(args) -> int:
    from sim import description as desc
    from sim.robot import SimRobot

    robot = SimRobot(eye_size=args.eye_size, camera_fps=args.fps, arm_q=desc.ARM_READY)
    robot.start(cameras=not args.no_cameras)
    print(f"simulated Spot running in the drug lab: physics {1 / robot.model.opt.timestep:.0f} Hz, "
          f"stereo {2 * args.eye_size}x{args.eye_size} @ {args.fps:g} fps target. Ctrl-C stops.", flush=True)
    t0 = time.time()
    last_frames = 0
    try:
        while args.seconds is None or time.time() - t0 < args.seconds:
            time.sleep(1.0)
            s = robot.state()
            f = robot.latest_frame()
            n = f.frame_number if f else 0
            st = robot.physics_stats
            print(f"t={s.time:7.2f}s  base=({s.base_pose[0]:.2f}, {s.base_pose[1]:.2f}, {s.base_pose[2]:.2f})  "
                  f"camera {n - last_frames} fps  physics late ticks {st.late_ticks}, resyncs {st.resyncs}",
                  flush=True)
            last_frames = n
    except KeyboardInterrupt:
        pass
    finally:
        robot.close()
    return 0


def _cmd_sim_snapshot(args) -> int:
    import cv2

    from sim import description as desc
    from sim.robot import SimRobot

    from sim.lab import ROBOT_START

    pose = tuple(args.pose) if args.pose else ROBOT_START
    arm = desc.ARM_READY if args.arm == "ready" else desc.ARM_STOW
    robot = SimRobot(eye_size=args.eye_size, arm_q=arm, base_pose=pose)
    robot.run_for(0.5)
    frame = robot.capture()
    robot.close()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), cv2.cvtColor(frame.image, cv2.COLOR_RGB2BGR))
    print(f"wrote {out} ({frame.image.shape[1]}x{frame.image.shape[0]}, left | right, "
          f"equidistant fisheye {frame.lens.fov_deg:g} deg)")
    return 0


def _cmd_bench(args) -> int:
    import importlib

    if args.name not in BENCHMARKS:
        print(f"unknown benchmark {args.name!r}; choose from {', '.join(BENCHMARKS)}", file=sys.stderr)
        return 2
    module = importlib.import_module(BENCHMARKS[args.name][1])
    out_dir = Path(args.out) if args.out else None
    extra = {}
    if args.name == "latency":
        extra = {"matrix": args.matrix, "clients": tuple(args.clients.split(",")), "baseline": not args.no_baseline,
                 "seconds": args.seconds, "playout_compare": args.playout_compare}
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


def _cmd_mission(args) -> int:
    import logging

    from teleop_server import mission

    logging.basicConfig(level=logging.WARNING)
    if args.operator == "person" and args.fault:
        print("teleop mission: faults are injected by the scripted operator; a person makes their own")
        return 2
    cfg = mission.MissionConfig(out_dir=Path(args.out), eye_size=args.eye_size, faults=tuple(args.fault or ()),
                                bottles=tuple(args.bottles.split(",")), explore_after=not args.no_explore,
                                time_limit=args.time_limit, operator=args.operator, host=args.host,
                                port=args.port, pedal=args.pedal)
    report = mission.run(cfg)
    print(f"\nbottles in the box: {report['bottles_in_box']}; hazards found: {sorted(report['hazards_found'])}; "
          f"{len(report['handovers'])} handovers; {report['distance_driven_m']:.1f} m driven")
    print(f"report: {Path(args.out) / 'report.html'} and report.json")
    return 0 if not report.get("error") else 1


def _cmd_screenshots(args) -> int:
    from teleop_server import screenshots

    for path in screenshots.run(Path(args.out), eye_size=args.eye_size):
        print(f"wrote {path}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="teleop",
        description="Immersive teleoperation of a Spot with arm: simulator, benchmarks and tools.")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    sim = sub.add_parser("sim", help="the simulated Spot with arm in the mock drug lab (MuJoCo)",
                         description="Run the simulated robot in real time, or render a stereo snapshot.")
    sim_sub = sim.add_subparsers(dest="sim_command", required=True, metavar="ACTION")
    run = sim_sub.add_parser("run", help="run physics (500 Hz) and the stereo fisheye cameras in real time")
    run.add_argument("--seconds", type=float, default=None, help="stop after this long (default: until Ctrl-C)")
    run.add_argument("--eye-size", type=int, default=960, help="pixels per eye (square), default 960")
    run.add_argument("--fps", type=float, default=30.0, help="camera frame rate target")
    run.add_argument("--no-cameras", action="store_true", help="physics only")
    run.set_defaults(func=_cmd_sim_run)
    snap = sim_sub.add_parser("snapshot", help="render one side-by-side stereo fisheye frame to a PNG")
    snap.add_argument("out", help="output PNG path")
    snap.add_argument("--eye-size", type=int, default=960)
    snap.add_argument("--pose", type=float, nargs=3, metavar=("X", "Y", "YAW"),
                      help="base pose in the lab (m, m, rad); default: the start by the west wall")
    snap.add_argument("--arm", choices=("stow", "ready"), default="stow",
                      help="arm pose: stowed (out of view, default) or ready (gripper in front)")
    snap.set_defaults(func=_cmd_sim_snapshot)

    from pedal.cli import add_parser as add_pedal
    from teleop_server.serve_cli import add_parser as add_serve

    add_serve(sub)
    add_pedal(sub)

    mis = sub.add_parser("mission", help="the paper's field experiment rehearsed in the sim, end to end",
                         description="Start the lab with three hazards, the server, the autonomy at level 1 and an "
                                     "operator: the scripted one in the real page (headless Chromium, emulated "
                                     "Quest 3), or a person in a headset (--operator person: the server listens "
                                     "over HTTPS and prints the address); write a report.")
    mis.add_argument("scenario", choices=("drug-lab",))
    mis.add_argument("--operator", choices=("scripted", "person"), default="scripted",
                     help="who answers the autonomy's requests")
    mis.add_argument("--host", default="0.0.0.0", help="with --operator person: address to listen on")
    mis.add_argument("--port", type=int, default=8443, help="with --operator person: port")
    mis.add_argument("--pedal", default=None, metavar="PORT",
                     help="with --operator person: the foot pedal's serial port (else the left thumbstick)")
    mis.add_argument("--out", default="results/mission", help="report folder")
    mis.add_argument("--fault", action="append", choices=("drop-link", "unplug-pedal"),
                     help="inject a fault during the first carry (repeatable)")
    mis.add_argument("--bottles", default="bottle_1,bottle_2", help="the bottles the operator brings to the box")
    mis.add_argument("--no-explore", action="store_true", help="end once the bottles are handled")
    mis.add_argument("--eye-size", type=int, default=480)
    mis.add_argument("--time-limit", type=float, default=900.0)
    mis.set_defaults(func=_cmd_mission)

    shots = sub.add_parser("screenshots", help="the docs' screenshots: desktop fallback and the headset's eyes")
    shots.add_argument("--out", default="docs/img", help="output folder")
    shots.add_argument("--eye-size", type=int, default=960)
    shots.set_defaults(func=_cmd_screenshots)

    names = "; ".join(f"{k}: {v[0]}" for k, v in BENCHMARKS.items())
    bench = sub.add_parser("bench", help="benchmarks that print p50/p95/p99 figures",
                           description=f"Benchmarks. {names}.")
    bench.add_argument("name", choices=sorted(BENCHMARKS), help="which benchmark")
    bench.add_argument("--quick", action="store_true", help="a short run")
    bench.add_argument("--json", metavar="PATH", help="write the figures as a flat JSON object")
    bench.add_argument("--out", metavar="DIR", help="folder for plots (PNG)")
    lat = bench.add_argument_group("latency only")
    lat.add_argument("--matrix", action="store_true", help="also compare codecs, sizes and rates (Python client)")
    lat.add_argument("--clients", default="python,browser", help="python, browser or both")
    lat.add_argument("--no-baseline", action="store_true", help="skip the plain-aiortc comparison runs")
    lat.add_argument("--seconds", type=float, default=None, help="length of each run")
    lat.add_argument("--playout-compare", action="store_true",
                     help="also run ours in the browser without the zero playout-delay extension")
    bench.set_defaults(func=_cmd_bench)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    raise SystemExit(main())

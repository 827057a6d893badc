"""`teleop sim run` and `teleop sim snapshot`: the simulated robot on its own."""

from __future__ import annotations

import argparse
import json
import math
import signal
import threading
import time
from pathlib import Path


def _cmd_sim_run(args) -> int:
    from sim.camera import SimStereoCamera
    from sim.robot import SimRobot
    from teleop_hardware import description as desc

    robot = SimRobot(arm_q=desc.ARM_READY)
    camera = SimStereoCamera(robot, eye_size=args.eye_size, fps=args.fps)
    robot.start()
    if not args.no_cameras:
        camera.start()
    print(
        f"simulated Spot running in the drug lab: physics {1 / robot.model.opt.timestep:.0f} Hz, "
        f"stereo {2 * args.eye_size}x{args.eye_size} @ {args.fps:g} fps target. Ctrl-C stops.",
        flush=True,
    )
    t0 = time.time()
    last_frames = 0
    try:
        while args.seconds is None or time.time() - t0 < args.seconds:
            time.sleep(1.0)
            s = robot.state()
            f = camera.latest()
            n = f.frame_number if f else 0
            st = robot.physics_stats
            print(
                f"t={s.time:7.2f}s  base=({s.base_pose[0]:.2f}, {s.base_pose[1]:.2f}, {s.base_pose[2]:.2f})  "
                f"camera {n - last_frames} fps  physics late ticks {st.late_ticks}, resyncs {st.resyncs}",
                flush=True,
            )
            last_frames = n
    except KeyboardInterrupt:
        pass
    finally:
        camera.stop()
        robot.close()
    return 0


def _cmd_sim_snapshot(args) -> int:
    import cv2

    from sim.camera import SimStereoCamera
    from sim.lab import ROBOT_START
    from sim.robot import SimRobot
    from teleop_hardware import description as desc

    pose = tuple(args.pose) if args.pose else ROBOT_START
    arm = desc.ARM_READY if args.arm == "ready" else desc.ARM_STOW
    robot = SimRobot(arm_q=arm, base_pose=pose)
    camera = SimStereoCamera(robot, eye_size=args.eye_size)
    robot.run_for(0.5)
    frame = camera.capture()
    camera.stop()
    robot.close()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), cv2.cvtColor(frame.image, cv2.COLOR_RGB2BGR))
    print(
        f"wrote {out} ({frame.image.shape[1]}x{frame.image.shape[0]}, left | right, "
        f"equidistant fisheye {frame.lens.fov_deg:g} deg)"
    )
    return 0


def _pose(text: str) -> tuple[float, float, float]:
    try:
        x, y, yaw = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"a pose is X,Y,YAW (three numbers), not {text!r}") from None
    if not all(math.isfinite(v) for v in (x, y, yaw)):
        raise argparse.ArgumentTypeError(f"a pose must be finite, not {text!r}")
    return x, y, yaw


def _cmd_spot_api(args) -> int:
    import os

    from sim.spot_api.server import SpotApiServer
    from teleop_core.parent_watch import watch_parent

    server = SpotApiServer(
        port=args.port,
        tls_folder=Path(args.tls) if args.tls else None,
        username=os.environ.get("SPOT_USERNAME", "user"),
        password=os.environ.get("SPOT_PASSWORD", "password"),
        host=args.host,
        lab_view=Path(args.lab_view) if args.lab_view else None,
        start_pose=args.start_pose,
        serial=args.serial,
        clock_skew=args.clock_skew,
    ).start()
    # Ctrl-C or SIGTERM stop it, also when started where SIGINT is ignored (a background
    # job); a second signal while stopping changes nothing.
    stopping = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stopping.set())
    print(f"simulated Spot API on {args.host}:{server.port}, CA {server.ca}", flush=True)
    if args.clock_skew:
        print(f"the robot's clock runs {args.clock_skew:+.3f} s off this machine's", flush=True)
    if args.exit_with_parent:

        def parent_gone() -> None:
            print("the process that started this one is gone: stopping", flush=True)
            stopping.set()

        watch_parent(parent_gone)
    t0 = time.time()
    try:
        while not stopping.wait(0.2) and (args.seconds is None or time.time() - t0 < args.seconds):
            pass
    finally:
        if args.timing_out:
            tmp = Path(args.timing_out).with_suffix(".part")
            tmp.write_text(json.dumps(server.timing()))
            tmp.replace(args.timing_out)  # whole or not at all
        server.stop()
    return 0


def add_parser(sub) -> None:
    sim = sub.add_parser(
        "sim",
        help="the simulated Spot with arm in the mock drug lab (MuJoCo)",
        description="Run the simulated robot in real time, or render a stereo snapshot.",
    )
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
    snap.add_argument(
        "--pose",
        type=float,
        nargs=3,
        metavar=("X", "Y", "YAW"),
        help="base pose in the lab (m, m, rad); default: the start by the west wall",
    )
    snap.add_argument(
        "--arm",
        choices=("stow", "ready"),
        default="stow",
        help="arm pose: stowed (out of view, default) or ready (gripper in front)",
    )
    snap.set_defaults(func=_cmd_sim_snapshot)
    api = sim_sub.add_parser(
        "spot-api",
        help="the simulated Spot in its own process, serving the Spot API (gRPC over TLS) to the Spot SDK",
        description="The MuJoCo Spot behind the Spot API: auth, directory, robot id, time sync, lease, E-Stop, "
        "power, robot state and robot command, over TLS with a CA this command makes. Credentials from "
        "SPOT_USERNAME / SPOT_PASSWORD (default user / password). Connect with teleop serve --robot spot "
        "--robot-option hostname=127.0.0.1 --robot-option port=PORT --robot-option ca=CA.",
    )
    api.add_argument("--port", type=int, default=0, help="TCP port (default: a free one, printed)")
    api.add_argument("--host", default="127.0.0.1", help="address to listen on")
    api.add_argument("--tls", default=None, help="folder for the CA and the server certificate")
    api.add_argument("--seconds", type=float, default=None, help="stop after this long (default: until Ctrl-C)")
    api.add_argument(
        "--exit-with-parent",
        action="store_true",
        help="stop when the process that started this one ends (a rehearsal's or benchmark's sim)",
    )
    api.add_argument(
        "--timing-out", default=None, metavar="PATH", help="on exit, write arm command and motion times (JSON)"
    )
    api.add_argument(
        "--start-pose",
        type=_pose,
        default=None,
        metavar="X,Y,YAW",
        help="where the robot stands in the lab at start (m, m, rad; default the lab's entrance)",
    )
    api.add_argument(
        "--serial", default="sim-spot-0001", help="the serial number the robot id service gives (default %(default)s)"
    )
    api.add_argument(
        "--clock-skew",
        type=float,
        default=0.0,
        metavar="S",
        help="the robot's clock is this many seconds ahead of this machine's (negative: behind); time sync "
        "reports it and every end time is read in it",
    )
    api.add_argument(
        "--lab-view",
        default=None,
        metavar="SOCKET",
        help="also answer a rehearsal's questions about the lab's ground truth on this Unix socket "
        "(its folder should be private)",
    )
    api.set_defaults(func=_cmd_spot_api)
    from sim.ros2_robot.cli import add_parser as add_ros2

    add_ros2(sim_sub, _pose)

"""`teleop sim ros2`: the wheeled base and its arm on a DDS domain until stopped (Ctrl-C, SIGTERM,
`--seconds`, or the process that started it gone)."""

from __future__ import annotations

import json
import signal
import threading
import time
from pathlib import Path


def run(args) -> int:
    if args.print_config:
        from sim.ros2_robot.model import backend_options, backend_toml

        print(backend_toml(backend_options(args.domain_id, args.loopback, arm=not args.no_arm)), end="")
        return 0
    from sim.lab import ROBOT_START
    from sim.ros2_robot.node import WheeledBaseSim
    from teleop_core.parent_watch import watch_parent
    from teleop_dds.domain import DdsSettings

    robot = WheeledBaseSim(
        DdsSettings(args.domain_id, args.loopback),
        cmd_timeout=args.cmd_timeout,
        start_pose=args.start_pose or (ROBOT_START if args.lab else (0.0, 0.0, 0.0)),
        arm=not args.no_arm,
        lab=args.lab,
        camera_fps=args.camera_fps,
        eye_size=args.eye_size,
    ).start()
    view = None
    if args.lab_view:
        from sim.lab_view import LabViewServer

        view = LabViewServer(robot, Path(args.lab_view)).start()
    stopping = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stopping.set())
    where = "this machine only" if args.loopback else "the network"
    what = "wheeled base" if args.no_arm else "wheeled base with arm"
    print(f"simulated {what} speaking ROS 2 on DDS domain {args.domain_id} ({where})", flush=True)
    if args.exit_with_parent:
        watch_parent(stopping.set)
    t0 = time.time()
    try:
        while not stopping.wait(0.2) and (args.seconds is None or time.time() - t0 < args.seconds):
            pass
    finally:
        if view is not None:
            view.close()
        robot.stop()
        if args.received_out:
            tmp = Path(args.received_out).with_suffix(".part")
            tmp.write_text(json.dumps(robot.report()))
            tmp.replace(args.received_out)  # whole or not at all
    return 0


def add_parser(sim_sub, pose_type) -> None:
    p = sim_sub.add_parser(
        "ros2",
        help="a wheeled base with a six-joint arm, of another make, speaking ROS 2 over DDS (cmd_vel, "
        "the arm's joint trajectory controller, a gripper, odom, tf, joint_states, robot_description), for "
        "teleop serve --robot ros2",
    )
    p.add_argument("--domain-id", type=int, default=0, help="the ROS 2 domain (ROS_DOMAIN_ID)")
    p.add_argument("--loopback", action="store_true", help="keep DDS on 127.0.0.1, unicast only")
    p.add_argument("--no-arm", action="store_true", help="the base alone, without its arm and gripper")
    p.add_argument(
        "--print-config",
        action="store_true",
        help="print the robot.toml that teleop serve --robot ros2 needs for this robot, and exit",
    )
    p.add_argument("--lab", action="store_true", help="in the drug lab of the Spot's sim, at its start")
    p.add_argument(
        "--lab-view",
        default=None,
        metavar="SOCKET",
        help="answer the lab's ground truth and the sim's perception on this Unix socket (a rehearsal's)",
    )
    p.add_argument(
        "--camera-fps",
        type=float,
        default=0.0,
        help="publish its stereo fisheye pair at this rate, each eye as JPEG on stereo/left|right/image_raw/"
        "compressed with its lens on stereo/left|right/camera_info (0: no camera; rendering costs the CPU)",
    )
    p.add_argument("--eye-size", type=int, default=320, help="each eye's image (px a side)")
    p.add_argument("--cmd-timeout", type=float, default=0.5, help="s without cmd_vel before the base stops itself")
    p.add_argument(
        "--start-pose", type=pose_type, default=None, metavar="X,Y,YAW", help="default: the lab's start, or the origin"
    )
    p.add_argument("--seconds", type=float, default=None, help="stop after this long (default: until Ctrl-C)")
    p.add_argument("--exit-with-parent", action="store_true", help="stop when the process that started this one ends")
    p.add_argument(
        "--received-out",
        default=None,
        metavar="PATH",
        help="on exit, write the cmd_vel it got, where it went and the arm's joints over time (JSON)",
    )
    p.set_defaults(func=run)

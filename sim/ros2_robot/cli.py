"""`teleop sim ros2`: the wheeled base on a DDS domain until stopped (Ctrl-C, SIGTERM,
`--seconds`, or the process that started it gone)."""

from __future__ import annotations

import json
import signal
import threading
import time
from pathlib import Path


def run(args) -> int:
    from sim.ros2_robot.node import WheeledBaseSim
    from teleop_core.parent_watch import watch_parent
    from teleop_dds.domain import DdsSettings

    robot = WheeledBaseSim(
        DdsSettings(args.domain_id, args.loopback), cmd_timeout=args.cmd_timeout, start_pose=args.start_pose
    ).start()
    stopping = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stopping.set())
    where = "this machine only" if args.loopback else "the network"
    print(f"simulated wheeled base speaking ROS 2 on DDS domain {args.domain_id} ({where})", flush=True)
    if args.exit_with_parent:
        watch_parent(stopping.set)
    t0 = time.time()
    try:
        while not stopping.wait(0.2) and (args.seconds is None or time.time() - t0 < args.seconds):
            pass
    finally:
        robot.stop()
        if args.received_out:
            tmp = Path(args.received_out).with_suffix(".part")
            tmp.write_text(json.dumps({"cmd_vel": list(robot.received), "pose": robot.pose().tolist()}))
            tmp.replace(args.received_out)  # whole or not at all
    return 0


def add_parser(sim_sub, pose_type) -> None:
    p = sim_sub.add_parser(
        "ros2",
        help="a wheeled base of another make speaking ROS 2 over DDS (cmd_vel, odom, tf, joint_states, "
        "robot_description), for teleop serve --robot ros2",
    )
    p.add_argument("--domain-id", type=int, default=0, help="the ROS 2 domain (ROS_DOMAIN_ID)")
    p.add_argument("--loopback", action="store_true", help="keep DDS on 127.0.0.1, unicast only")
    p.add_argument("--cmd-timeout", type=float, default=0.5, help="s without cmd_vel before the base stops itself")
    p.add_argument("--start-pose", type=pose_type, default=(0.0, 0.0, 0.0), metavar="X,Y,YAW")
    p.add_argument("--seconds", type=float, default=None, help="stop after this long (default: until Ctrl-C)")
    p.add_argument("--exit-with-parent", action="store_true", help="stop when the process that started this one ends")
    p.add_argument("--received-out", default=None, metavar="PATH", help="on exit, write the cmd_vel it got (JSON)")
    p.set_defaults(func=run)

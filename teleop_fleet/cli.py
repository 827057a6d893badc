"""`teleop station`: the control station outside the lab, until stopped (Ctrl-C, SIGTERM,
or the process that started it gone)."""

from __future__ import annotations

import os
import signal
import threading
from pathlib import Path


def _pose(text: str) -> tuple[str, tuple[float, float, float]]:
    name, _, pose = text.partition("=")
    try:
        x, y, yaw = (float(v) for v in pose.split(","))
    except ValueError:
        raise ValueError(f"--robot-pose is NAME=X,Y,YAW, not {text!r}") from None
    return name, (x, y, yaw)


def run(args) -> int:
    from teleop_core.parent_watch import watch_parent
    from teleop_fleet.station import Station
    from teleop_fleet.station_http import StationServer
    from teleop_fleet.zenoh_config import TlsFiles

    if args.make_certificates:
        from teleop_fleet.certs import make_station_certificates

        files = make_station_certificates(Path(args.make_certificates), tuple(args.host or ("localhost",)))
        print(f"teleop station: the CA for the robots in {files.ca}; the station's in {files.certificate}, {files.key}")
        return 0
    if args.relay_to:
        return _relay(args)
    offsets = dict(_pose(p) for p in args.robot_pose or ())
    tls = TlsFiles(Path(args.ca), Path(args.tls_cert), Path(args.tls_key)) if args.tls_cert else None
    listen = args.listen or ["tcp/127.0.0.1:7447"]
    station = Station(listen, Path(args.credentials) if args.credentials else None, tls, offsets)
    stopping = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stopping.set())
    if args.exit_with_parent:
        watch_parent(stopping.set)
    given = os.environ.get("TELEOP_STATION_TOKEN")
    with StationServer(station, args.http_port, given) as srv:
        shown = "" if given else f" (token {srv.token})"
        print(
            f"teleop station: robots join at {', '.join(listen)}; the fleet at {srv.url}/api/fleet{shown}", flush=True
        )
        stopping.wait()
    return 0


def _relay(args) -> int:
    """A region's router between its robots and the station (federation): no state of its own."""
    import zenoh

    from teleop_core.parent_watch import watch_parent
    from teleop_fleet.zenoh_config import TlsFiles, relay_config, zenoh_config

    listen = args.listen or ["tcp/127.0.0.1:7448"]
    tls = TlsFiles(Path(args.ca), Path(args.tls_cert), Path(args.tls_key)) if args.tls_cert else None
    stopping = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stopping.set())
    if args.exit_with_parent:
        watch_parent(stopping.set)
    session = zenoh.open(zenoh_config(relay_config(listen, args.relay_to, tls)))
    print(f"teleop station: a relay for robots at {', '.join(listen)}, joined to {args.relay_to}", flush=True)
    try:
        stopping.wait()
    finally:
        session.close()
    return 0


def add_parser(sub) -> None:
    p = sub.add_parser(
        "station",
        help="the control station: a Zenoh router the robots join (teleop serve --station), their merged "
        "S-graph, the job allocation across robots and the fleet's state for the console",
    )
    p.add_argument(
        "--listen",
        action="append",
        help="Zenoh endpoint, repeatable (default tcp/127.0.0.1:7447; tls/0.0.0.0:PORT with --tls-cert)",
    )
    p.add_argument(
        "--credentials",
        default=None,
        metavar="FILE",
        help="robot:password a line; each robot may then use its own keys only (keep the file 0600)",
    )
    p.add_argument("--tls-cert", default=None, metavar="PEM", help="the station's certificate (with --tls-key, --ca)")
    p.add_argument("--tls-key", default=None, metavar="PEM")
    p.add_argument("--ca", default=None, metavar="PEM", help="the CA that signed it (the project's)")
    p.add_argument(
        "--robot-pose",
        action="append",
        metavar="NAME=X,Y,YAW",
        help="where a robot's odometry frame starts in the map frame (default: the lab's own)",
    )
    p.add_argument(
        "--make-certificates",
        default=None,
        metavar="DIR",
        help="write a CA of the mission's own and the station's certificate signed by it into DIR, and exit",
    )
    p.add_argument("--host", action="append", help="with --make-certificates: the station's host name (repeatable)")
    p.add_argument("--http-port", type=int, default=8470, help="the fleet's API on this machine (the console's)")
    p.add_argument(
        "--relay-to",
        default=None,
        metavar="ENDPOINT",
        help="run a region's router instead: robots join it at --listen, and it joins the station at ENDPOINT "
        "(Zenoh federation; the station's state stays at the station)",
    )
    p.add_argument("--exit-with-parent", action="store_true", help="stop when the process that started this one ends")
    p.set_defaults(func=run)

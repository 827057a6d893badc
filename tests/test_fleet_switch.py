"""A headset switching robots: the real page (headless Chromium) on one robot's server
learns the fleet's other robots from the station (through its server) and switches in
one action; the robot it left holds, the one it reaches is taken by the usual rules
(nobody's command until the operator takes over; the arm on a fresh grip)."""

from helpers import local_config, wait_for

from teleop_clients.browser_operator import BrowserOperator
from teleop_fleet.station import Station
from teleop_server.serve import ServerThread, free_port

TOKEN = "one-operator-token"  # the fleet's operator: the same credential on each robot


def _robot(name: str, zport: int, tmp_path) -> ServerThread:
    port = free_port()
    cfg = local_config(
        eye_size=160,
        camera="test-pattern",
        token=TOKEN,
        autonomy="builtin",
        start_level=1,
        state_dir=tmp_path / name,
        station=f"tcp/127.0.0.1:{zport}",
        robot_name=name,
        public_url=f"http://127.0.0.1:{port}",
    )
    cfg.port = port  # known before the start: the address the fleet is told
    return ServerThread(cfg)


def test_a_page_switches_robot_the_old_one_holds_the_new_one_needs_taking(tmp_path):
    zport = free_port()
    station = Station(f"tcp/127.0.0.1:{zport}").start()
    try:
        with _robot("spot1", zport, tmp_path) as a, _robot("spot2", zport, tmp_path) as b:
            with BrowserOperator(log_path=tmp_path / "browser.log") as page:
                page.open(url=f"{a.url}/?token={TOKEN}&name=officer", xr=False, width=640, height=360)
                page.wait_video(frames=3, timeout_ms=60000)
                # The operator takes command of spot1 (teleoperation first).
                page.eval(expr="document.getElementById('take-control').click()")
                assert wait_for(lambda: a.runtime.authority.handover.commander == "operator", 15)
                fleet = lambda: page.eval(expr="teleop.fleet")["value"] or []  # noqa: E731
                assert wait_for(lambda: [r["name"] for r in fleet()] == ["spot2"], 20), fleet()
                target = page.eval(expr="teleop.switchRobot('spot2')")["value"]
                assert target.startswith(b.url)
                # The page is on spot2 now: spot1 lost its operator and holds.
                assert wait_for(lambda: len(b.runtime.sessions) == 1, 30), "the page reached spot2"
                assert wait_for(lambda: not a.runtime.sessions, 20), "and left spot1"
                assert wait_for(lambda: a.runtime.control.hold_reason is not None, 10)
                assert a.runtime.authority.handover.commander != "operator"
                # On spot2, the usual rules: the autonomy commands until the operator takes over,
                # and the arm moves only after a fresh grip.
                assert b.runtime.authority.handover.commander == "autonomy"
                assert b.runtime.control.arm.needs_release
                page.wait_video(frames=3, timeout_ms=60000)
                page.eval(expr="document.getElementById('take-control').click()")
                assert wait_for(lambda: b.runtime.authority.handover.commander == "operator", 15)
    finally:
        station.stop()

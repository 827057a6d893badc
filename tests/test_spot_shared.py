"""The Spot is not the server's alone: a handler's tablet holds or takes the lease, a
safety officer's E-Stop shares the configuration, the robot runs its own door
behaviour, a robot at the address may be another one or carry another certificate, and
its clock may jump. The other users are the unmodified Spot SDK (`spot_users.Tablet`);
the robot is `teleop sim spot-api`."""

import asyncio
import math
import shutil
import tempfile
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
from bosdyn.api import estop_pb2
from helpers import wait_for
from spot_users import Tablet, connect, spot_server_config, start_spot_api

from teleop_spot.identity import RobotIdentityError
from teleop_spot.robot import SpotConfig, SpotRobot

NONE, SETTLE = estop_pb2.ESTOP_LEVEL_NONE, estop_pb2.ESTOP_LEVEL_SETTLE_THEN_CUT


def drive(robot, seconds: float, v: float = 0.5) -> None:
    end = time.time() + seconds
    while time.time() < end:
        robot.command_base(v, 0.0, 0.0, timeout=0.3)  # as the control loop does
        time.sleep(0.02)  # as the control loop does, every 20 ms


def test_a_tablet_holding_the_lease_and_an_estop_before_the_server_keeps_both_and_the_confirmed_take_works(
    spot_api, monkeypatch
):
    from helpers import until

    from teleop_clients.python_client import TeleopClient
    from teleop_server.serve import ServerThread

    port, ca, _ = spot_api
    tablet = Tablet(port, ca)
    tablet.join_estop()
    tablet.hold_lease()
    cfg = spot_server_config(spot_api, monkeypatch)
    try:
        with ServerThread(cfg) as srv:
            rt = srv.runtime
            head = {"Authorization": f"Bearer {cfg.token}"}
            # Both are still the tablet's: its lease is current, its stop is in the configuration.
            holder = tablet.client_name
            assert holder.startswith("tablet-1") and tablet.still_holds() and tablet.owner() == holder
            assert set(tablet.estop_names()) == {"tablet-1-estop", "teleop"}
            # The officer's stop still stops the robot, beside the server's endpoint.
            tablet.press_stop()
            assert tablet.stop_level() == SETTLE
            tablet.release_stop()
            assert wait_for(lambda: tablet.stop_level() == NONE, 5), tablet.endpoint_levels()
            # Health, the page and the robot say who holds the lease; the robot holds.
            assert wait_for(lambda: holder in rt.faults.get("robot", ""), 5), rt.faults
            health = httpx.get(f"{srv.url}/api/health", timeout=10)
            assert health.status_code == 503 and health.json()["lease"] == {
                "ours": False,
                "owner": holder,
                "lost": None,
            }, health.json()

            def owner(m):
                return (m.get("lease") or {}).get("owner")

            async def page_sees():
                c = TeleopClient(srv.url, cfg.token)
                await c.connect()
                seen = await until(lambda: any(owner(m) == holder for m in c.events_of("telemetry")), 15)
                await c.close()
                return seen

            assert asyncio.run(page_sees())
            r = httpx.post(f"{srv.url}/api/robot/power", json={"on": True}, headers=head, timeout=30)
            assert r.status_code == 502 and "lease" in r.json()["detail"], r.text
            # The take is a person's confirmed action, from the holder shown to them.
            url = f"{srv.url}/api/robot/lease"
            assert httpx.post(url, json={"from": holder}, headers=head, timeout=30).status_code == 422
            r = httpx.post(url, json={"from": "tablet-2", "confirm": "take the lease"}, headers=head, timeout=30)
            assert r.status_code == 409 and holder in r.json()["detail"], r.text
            assert tablet.still_holds()
            r = httpx.post(url, json={"from": holder, "confirm": "take the lease"}, headers=head, timeout=30)
            assert r.status_code == 204, r.text
            assert rt.robot.lease().ours and not tablet.still_holds()
            assert wait_for(lambda: "robot" not in rt.faults, 5), rt.faults
            r = httpx.post(f"{srv.url}/api/robot/power", json={"on": True}, headers=head, timeout=30)
            assert r.status_code == 204, r.text
            # Powered by the server, the officer's stop still cuts it.
            tablet.press_stop()
            assert wait_for(lambda: not rt.robot.powered, 10), rt.robot.fault()
    finally:
        tablet.close()


def test_a_lease_taken_mid_motion_holds_and_a_returned_lease_comes_back_by_the_operators_action(spot_api):
    port, ca, _ = spot_api
    robot = connect(port, ca)
    tablet = Tablet(port, ca)
    try:
        robot.set_power(True)
        robot.command_gripper(0.3)  # the gripper holds something
        assert wait_for(lambda: abs(robot.state().gripper_opening - 0.3) < 0.03, 5)
        drive(robot, 1.0)
        speeds = []
        taken_at = time.time()
        tablet.take_lease()  # the handler takes the robot on the tablet
        seen = None
        while time.time() - taken_at < 1.2 or seen is None:  # the control loop goes on asking
            robot.command_base(0.5, 0.0, 0.0, timeout=0.3)
            robot.command_gripper(1.0)  # a trigger let go meanwhile
            speeds.append((time.time() - taken_at, robot.state().base_velocity[0]))
            if seen is None and tablet.client_name in (robot.fault() or ""):
                seen = time.time() - taken_at
            assert time.time() - taken_at < 5, robot.fault()
            time.sleep(0.02)  # sampling the robot's speed as the tablet takes the lease
        slow = [v for t, v in speeds if 0.4 <= t]
        stopped = [v for t, v in speeds if 0.9 <= t]
        assert max(slow) < 0.4 and max(abs(v) for v in stopped) < 0.05, speeds
        assert not robot.powered
        time.sleep(3.0)  # the server never takes it back by itself
        assert tablet.still_holds() and robot.lease().owner == tablet.client_name
        with pytest.raises(ValueError, match="tablet-1"):
            robot.set_power(True)
        tablet.return_lease()
        assert wait_for(lambda: robot.lease().owner is None, 5), robot.lease()
        assert not robot.lease().ours and "free" in robot.fault()
        robot.take_lease(None)  # the operator's action, no restart
        assert robot.lease().ours and robot.fault() is None
        robot.set_power(True)
        x0 = robot.state().base_pose[0]
        end = time.time() + 1.0
        while time.time() < end:
            robot.command_base(0.5, 0.0, 0.0, timeout=0.3)
            robot.command_gripper(1.0)  # the wish from the loss, asked again: not sent
            time.sleep(0.02)  # as the control loop does, every 20 ms
        assert robot.state().base_pose[0] - x0 > 0.2
        # The gripper stayed as it was through the loss.
        assert abs(robot.state().gripper_opening - 0.3) < 0.03, robot.state().gripper_opening
        robot.command_gripper(0.6)  # a new wish is
        assert wait_for(lambda: abs(robot.state().gripper_opening - 0.6) < 0.03, 5)
    finally:
        tablet.close()
        robot.stop()


def test_a_stop_holds_through_a_reconnect_and_a_stop_pressed_while_the_robot_is_away_is_applied_first(
    spot_api, tmp_path
):
    port, ca, proc = spot_api
    robot = connect(port, ca, estop_timeout=3.0)
    restarted = []

    def restart():
        _, _, p = start_spot_api(tmp_path / "tls", port)
        restarted.append(p)
        return p

    try:
        robot.set_power(True)
        robot.estop(True)  # the server's STOP
        proc.kill()
        proc.wait(timeout=10)
        assert wait_for(lambda: not robot.connected, 5)
        restart()
        assert wait_for(lambda: robot.connected, 20), robot.fault()
        observer = Tablet(port, ca, name="observer")
        levels = []
        end = time.time() + 2.0
        while time.time() < end:  # from the first moment the robot knows the server again
            levels.append(observer.endpoint_levels().get("teleop"))
            time.sleep(0.05)  # sampling the robot's E-Stop levels from the first moment
        assert levels and all(v == SETTLE for v in levels), levels
        assert observer.stop_level() == SETTLE
        with pytest.raises(Exception, match="(?i)estop"):
            robot.robot.power_on(timeout_sec=5)  # the robot itself refuses: still stopped
        robot.estop(False)  # reset: released, and the operator may power it
        assert observer.stop_level() == NONE
        robot.set_power(True)
        # The robot goes away; the STOP is pressed meanwhile; it is the first thing it hears.
        restarted[-1].kill()
        restarted[-1].wait(timeout=10)
        assert wait_for(lambda: not robot.connected, 5)
        robot.estop(True)
        restart()
        assert wait_for(lambda: robot.connected, 20), robot.fault()
        observer = Tablet(port, ca, name="observer")
        assert observer.endpoint_levels().get("teleop") == SETTLE, observer.endpoint_levels()
        assert observer.stop_level() == SETTLE
    finally:
        robot.stop()
        for p in restarted:
            p.terminate()
            p.wait(timeout=10)


def angle_between(a, b) -> float:
    """Degrees between two orientations (3x3 axes)."""
    return math.degrees(math.acos(float(np.clip((np.trace(a.T @ b) - 1) / 2, -1, 1))))


def test_the_door_behaviour_is_not_pre_empted_and_a_take_over_stops_it_first():
    from sim.lab_view import RemoteLabView
    from sim.spot_api.process import SpotApiProcess

    creds = {"SPOT_USERNAME": "officer", "SPOT_PASSWORD": "s3cret"}
    work = Path(tempfile.mkdtemp(prefix="teleop-door-"))
    api = SpotApiProcess(work, creds, lab_view=work / "lab.sock", start_pose=(2.6, 9.2, math.pi / 2))
    robot = None
    stop = threading.Event()
    try:
        lab = RemoteLabView(work / "lab.sock")
        door = (2.6, 11.0, 1.0)
        robot = connect(api.port, api.ca)
        robot.set_power(True)

        def control_loop():  # what the server's loop asks at its rate while the robot opens it
            while not stop.is_set():
                robot.stop_base()
                robot.command_arm(robot.state().arm_q)
                robot.command_gripper(robot.state().gripper_opening)
                time.sleep(0.02)  # as the control loop does, every 20 ms

        closed = lab.body_axes("door_storage")
        # The operator takes over mid-way: the behaviour is stopped by a command of its own
        # (nothing else is sent yet), and says so.
        robot.open_door("door_storage", door)
        assert wait_for(lambda: angle_between(closed, lab.body_axes("door_storage")) > 3, 10, period=0.01)
        robot.stop_behaviour("the operator took over")
        assert robot.door_progress("door_storage") == "failed: stopped (the operator took over)"
        angles: list[float] = []

        def panel_still() -> bool:
            angles.append(angle_between(closed, lab.body_axes("door_storage")))
            return len(angles) > 1 and abs(angles[-1] - angles[-2]) < 0.2

        assert wait_for(panel_still, 15, period=0.3), angles
        swung = angle_between(closed, lab.body_axes("door_storage"))
        assert swung < 30, f"the panel went on to {swung:.0f} degrees after the stop"
        # Asked again, it opens although the control loop goes on asking for holds.
        threading.Thread(target=control_loop, daemon=True).start()
        robot.open_door("door_storage", door)
        assert wait_for(lambda: robot.door_progress("door_storage") != "opening", 25)
        assert robot.door_progress("door_storage") == "open", robot.door_progress("door_storage")
        swung = angle_between(closed, lab.body_axes("door_storage"))
        assert swung > 60, f"the panel swung {swung:.0f} degrees"
    finally:
        stop.set()
        if robot is not None:
            robot.close()
        api.stop()
        shutil.rmtree(work, ignore_errors=True)


def _start_in_process(tmp_path, **kw):
    from sim.spot_api.server import SpotApiServer

    return SpotApiServer(tls_folder=tmp_path / "tls", username="officer", password="s3cret", **kw).start()


def test_a_certificate_from_another_ca_or_for_another_name_is_named_as_such(tmp_path):
    from sim.spot_api.tls import make_tls

    other_ca = make_tls(tmp_path / "other")[0]
    make_tls(tmp_path / "wrong-name", names=("robot.example.org",))
    api = _start_in_process(tmp_path)
    try:
        robot = SpotRobot(SpotConfig(hostname="127.0.0.1", port=api.port, ca=str(other_ca)), "officer", "s3cret")
        with pytest.raises(RobotIdentityError, match="unknown CA") as e:
            robot.start()
        assert "--robot-option ca=" in str(e.value) and str(other_ca) in str(e.value)
    finally:
        api.stop()
    from sim.spot_api.server import SpotApiServer

    api = SpotApiServer(tls_folder=tmp_path / "wrong-name", username="officer", password="s3cret").start()
    try:
        robot = SpotRobot(SpotConfig(hostname="127.0.0.1", port=api.port, ca=str(api.ca)), "officer", "s3cret")
        with pytest.raises(RobotIdentityError, match="another name"):
            robot.start()
    finally:
        api.stop()


def test_a_pinned_serial_refuses_another_robot_before_any_credential(tmp_path):
    api = _start_in_process(tmp_path, serial="spot-BD-0042")
    try:
        cfg = SpotConfig(hostname="127.0.0.1", port=api.port, ca=str(api.ca), serial="spot-BD-0007")
        with pytest.raises(RobotIdentityError, match="spot-BD-0042, not spot-BD-0007"):
            SpotRobot(cfg, "officer", "s3cret").start()
        assert not api.sim.tokens  # no credential went to it
        cfg = SpotConfig(hostname="127.0.0.1", port=api.port, ca=str(api.ca), serial="spot-BD-0042")
        robot = SpotRobot(cfg, "officer", "s3cret")
        robot.start()
        try:
            assert robot.fault() is None and robot.serial == "spot-BD-0042"
        finally:
            robot.stop()
    finally:
        api.stop()


def test_commands_end_on_time_in_robot_time_through_a_clock_jump(tmp_path):
    api = _start_in_process(tmp_path, clock_skew=30.0)  # the robot's clock is 30 s ahead
    robot = SpotRobot(SpotConfig(hostname="127.0.0.1", port=api.port, ca=str(api.ca)), "officer", "s3cret")
    robot.start()
    try:
        robot.set_power(True)

        def moves_and_stops():
            x0 = api.robot.state().base_pose[0]
            drive(robot, 1.0)
            moved = api.robot.state().base_pose[0] - x0
            stopped_at = time.time()
            assert wait_for(lambda: abs(api.robot.state().base_velocity[0]) < 0.05, 5)
            return moved, time.time() - stopped_at

        moved, stop = moves_and_stops()
        assert moved > 0.2 and stop < 1.2, (moved, stop)
        api.sim.clock_offset = -30.0  # the robot's clock jumps a minute back

        def skew() -> float:
            d = robot.robot.time_sync.get_robot_clock_skew()
            return d.seconds + d.nanos * 1e-9

        assert wait_for(lambda: abs(skew() + 30.0) < 0.5, 10), skew()  # time sync sees it
        moved, stop = moves_and_stops()
        # Not a command running on for seconds past its end (a stale estimate puts the
        # end time a minute late), nor every one refused as expired.
        assert moved > 0.2 and stop < 1.2, (moved, stop, robot.expired_commands)
    finally:
        robot.stop()
        api.stop()


def test_one_time_sync_thread_for_the_backends_life(spot_api, tmp_path):
    port, ca, proc = spot_api
    robot = connect(port, ca)
    procs = [proc]
    try:
        for _ in range(2):  # the robot's API goes away and comes back, twice
            procs[-1].kill()
            procs[-1].wait(timeout=10)
            assert wait_for(lambda: not robot.connected, 5)
            procs.append(start_spot_api(tmp_path / "tls", port)[2])
            assert wait_for(lambda: robot.connected, 20), robot.fault()
        syncing = [t for t in threading.enumerate() if "_timesync_thread" in t.name]
        assert len(syncing) == 1, [t.name for t in syncing]
    finally:
        robot.stop()
        for p in procs[1:]:
            p.terminate()
            p.wait(timeout=10)


def test_the_page_says_who_holds_the_lease_and_takes_it_only_when_confirmed(spot_api, monkeypatch, tmp_path):
    """The real page in headless Chromium: the HUD names the tablet that holds the lease,
    the button offers to take it from that client, a declined dialog takes nothing, and
    the confirmed one makes the lease the server's."""
    from teleop_clients.browser_operator import BrowserOperator, available
    from teleop_server.serve import ServerThread

    if available():
        raise RuntimeError(f"this test needs Chromium and the page's npm packages: {available()}")
    port, ca, _ = spot_api
    tablet = Tablet(port, ca)
    tablet.hold_lease()
    cfg = spot_server_config(spot_api, monkeypatch)
    try:
        with ServerThread(cfg) as srv, BrowserOperator(log_path=tmp_path / "browser.log") as b:
            rt = srv.runtime
            b.open(url=f"{srv.url}/?token={cfg.token}", xr=False)
            b.wait_video(frames=5)

            def page(expr):
                return b.eval(expr=expr)["value"]

            want = f"Take the lease from {tablet.client_name}"
            assert wait_for(lambda: page("document.getElementById('take-lease').textContent") == want, 15)
            assert page("document.getElementById('take-lease').hidden") is False
            assert tablet.client_name in page("document.getElementById('hud-lease').textContent")
            b.screenshot(path=str(tmp_path / "lease.png"))
            assert tablet.client_name in b.click_and_decline(selector="#take-lease")["asked"]
            time.sleep(1.0)  # time for a take that should not happen
            assert tablet.still_holds() and not rt.robot.lease().ours
            asked = b.click_and_confirm(selector="#take-lease")["asked"]
            assert tablet.client_name in asked
            assert wait_for(lambda: rt.robot.lease().ours, 10), rt.robot.lease()
            assert not tablet.still_holds()
            assert wait_for(lambda: page("document.getElementById('take-lease').hidden") is True, 10)
    finally:
        tablet.close()


def test_an_estop_that_cannot_join_says_why_refuses_power_and_joins_once_it_can(tmp_path):
    """Motors on (the handler drives on the tablet): the server does not register, since a
    registration seeds at CUT and would stop them; a full configuration is refused by the
    robot. Either way the fault says so and power is refused; the first joins once the
    motors are off, without a restart."""
    from bosdyn.api import estop_pb2 as pb

    api = _start_in_process(tmp_path)
    tablet = Tablet(api.port, str(api.ca))
    robot = None
    try:
        tablet.join_estop()
        tablet.hold_lease()
        tablet.robot.power_on(timeout_sec=10)  # the handler's robot, motors on
        robot = SpotRobot(SpotConfig(hostname="127.0.0.1", port=api.port, ca=str(api.ca)), "officer", "s3cret")
        robot.start()
        assert "motors are on" in (robot.fault() or ""), robot.fault()
        assert set(tablet.estop_names()) == {"tablet-1-estop"} and api.sim.motors_on
        tablet.robot.power_off(cut_immediately=False, timeout_sec=10)
        assert wait_for(lambda: robot.estop_link.registered, 5), robot.fault()
        assert set(tablet.estop_names()) == {"tablet-1-estop", "teleop"}
        robot.stop()  # the server's endpoint leaves the configuration; the tablet's stays
        assert {e.endpoint.name for e in tablet.estop_client.get_status().endpoints} == {"tablet-1-estop"}
        assert robot.fault() == "E-Stop: the server's endpoint left at stop", robot.fault()  # said, not "None"
        # The server's slot is still in the configuration: joining it while the handler
        # drives would seed it at CUT and stop the robot under them. It waits.
        tablet.robot.power_on(timeout_sec=10)
        robot = SpotRobot(SpotConfig(hostname="127.0.0.1", port=api.port, ca=str(api.ca)), "officer", "s3cret")
        robot.start()
        time.sleep(2.0)  # the backend starts and checks in for two seconds: the tablet's robot must keep running
        assert api.sim.motors_on and tablet.stop_level() == NONE, tablet.endpoint_levels()
        assert "motors are on" in (robot.fault() or "") and not robot.estop_link.registered
        tablet.robot.power_off(cut_immediately=False, timeout_sec=10)
        assert wait_for(lambda: robot.estop_link.registered, 5), robot.fault()
        robot.stop()
        # A configuration the robot will not grow: refused with its reason.
        full = pb.EstopConfig()
        full.CopyFrom(tablet.estop_client.get_config())
        full.ClearField("endpoints")
        for i in range(6):
            full.endpoints.add(role="PDB_rooted", name=f"stop-{i}", timeout={"seconds": 9})
        tablet.return_lease()
        tablet.close()
        tablet.estop_client.set_config(full, tablet.estop_client.get_config().unique_id)
        robot = SpotRobot(SpotConfig(hostname="127.0.0.1", port=api.port, ca=str(api.ca)), "officer", "s3cret")
        robot.start()
        assert "refused a configuration of 7 endpoints" in (robot.fault() or ""), robot.fault()
        with pytest.raises(ValueError, match="E-Stop is not registered"):
            robot.set_power(True)
    finally:
        tablet.close()
        if robot is not None:
            robot.stop()
        api.stop()

"""The Spot backend with the unmodified Spot SDK against `teleop sim spot-api`: the
MuJoCo Spot in its own process, serving the Spot API over TLS as a robot does."""

import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import wait_for
from spot_users import connect, spot_server_config, start_spot_api

from teleop_spot.robot import SpotConfig, SpotRobot


def test_the_backend_drives_the_sim_through_the_unmodified_sdk(spot_api):
    port, ca, _ = spot_api
    robot = connect(port, ca)
    try:
        assert robot.fault() is None
        assert wait_for(lambda: robot.state().time > 0, 5)
        robot.command_base(0.5, 0.0, 0.0, timeout=0.6)
        time.sleep(0.5)  # the command had time to reach the sim (a real gRPC server): nothing moved
        assert robot.state().base_velocity[0] == pytest.approx(0.0, abs=1e-3)  # motors off: nothing moves
        robot.set_power(True)  # the operator's explicit action: power on and stand
        x0 = robot.state().base_pose[0]
        end = time.time() + 1.5
        while time.time() < end:  # the control loop keeps commanding
            robot.command_base(0.5, 0.0, 0.0, timeout=0.3)
            time.sleep(0.02)  # as the control loop does, every 20 ms
        moved = robot.state().base_pose[0] - x0
        assert moved > 0.3, f"the base moved {moved:.2f} m"
        # Commands stop: the robot stops by itself at the last command's end time.
        assert wait_for(lambda: abs(robot.state().base_velocity[0]) < 0.02, 3)
        q = np.array([0.3, -1.1, 2.1, 0.1, -0.9, 0.2])
        robot.command_arm(q)
        assert wait_for(lambda: np.abs(robot.state().arm_q - q).max() < 0.02, 5), robot.state().arm_q
        robot.command_gripper(0.7)
        assert wait_for(lambda: abs(robot.state().gripper_opening - 0.7) < 0.05, 5)
        with pytest.raises(ValueError):
            robot.command_arm([np.nan] * 6)
    finally:
        robot.stop()
    # Stopped: it sat, powered off and gave the lease back, so another client can take it.
    other = connect(port, ca, client_name="second")
    try:
        assert other.fault() is None
    finally:
        other.stop()


def test_an_estop_endpoint_that_stops_checking_in_cuts_motion(spot_api):
    port, ca, _ = spot_api
    robot = connect(port, ca, estop_timeout=1.5)
    try:
        robot.set_power(True)
        robot.estop_link.halt()  # the check-ins stop (a hung or killed server)
        stopped_at = time.time()
        cut = False
        while time.time() - stopped_at < 5:
            robot.command_base(0.5, 0.0, 0.0, timeout=0.3)
            time.sleep(0.05)  # commanding as the loop does until the robot refuses
            if robot.fault() and ("NotPoweredOn" in robot.fault() or "motor power" in robot.fault()):
                cut = True
                break
        took = time.time() - stopped_at
        assert cut, robot.fault()
        assert 1.0 < took < 1.5 + 4.0 + 1.0  # settle at the timeout, power cut after the cut-power time
        assert wait_for(lambda: abs(robot.state().base_velocity[0]) < 0.02, 3)
        # The backend sees the robot's own cut: unpowered, and the HUD says what to do.
        assert wait_for(lambda: not robot.powered and "power it on again" in (robot.fault() or ""), 8), robot.fault()
    finally:
        robot.stop()


def test_a_lease_taken_by_another_client_holds_the_robot_and_says_so(spot_api):
    import bosdyn.client
    from bosdyn.client.lease import LeaseClient

    port, ca, _ = spot_api
    robot = connect(port, ca)
    try:
        robot.set_power(True)
        sdk = bosdyn.client.create_standard_sdk("intruder", cert_resource_glob=ca)
        other = sdk.create_robot("127.0.0.1")
        other.update_secure_channel_port(port)
        other.authenticate("officer", "s3cret")
        other.ensure_client(LeaseClient.default_service_name).take()
        for _ in range(20):
            robot.command_base(0.5, 0.0, 0.0, timeout=0.3)
            time.sleep(0.05)  # commanding as the loop does while another client holds the lease
        assert wait_for(lambda: robot.fault() is not None and "lease" in robot.fault().lower(), 5), robot.fault()
        assert abs(robot.state().base_velocity[0]) < 0.05
    finally:
        robot.powered = False  # the lease is gone: nothing to sit down with
        robot.stop()


def test_the_spot_api_dying_holds_the_robot_and_it_reconnects_unpowered(spot_api, tmp_path):
    port, ca, proc = spot_api
    robot = connect(port, ca)
    restarted = None
    try:
        robot.set_power(True)
        proc.kill()  # the robot's API goes away
        proc.wait(timeout=10)
        assert wait_for(lambda: robot.fault() is not None, 5)
        # Nothing is sent now, and a robot that comes back waits for the operator to power it.
        assert wait_for(lambda: not robot.powered and "connection lost" in (robot.fault() or ""), 5)
        _, _, restarted = start_spot_api(tmp_path / "tls", port)
        assert wait_for(lambda: robot.fault() is None, 20), robot.fault()
        assert not robot.powered
        robot.set_power(True)
        x0 = robot.state().base_pose[0]
        end = time.time() + 1.0
        while time.time() < end:
            robot.command_base(0.5, 0.0, 0.0, timeout=0.3)
            time.sleep(0.02)  # as the control loop does, every 20 ms
        assert wait_for(lambda: robot.state().base_pose[0] - x0 > 0.1, 3)
    finally:
        robot.stop()
        if restarted is not None:
            restarted.terminate()
            restarted.wait(timeout=10)


def test_an_arm_target_goes_to_the_robot_when_it_comes_not_at_the_next_command_period(spot_api):
    """The IK's new target wakes the sender: with base renewals only every 5 s, each new
    arm target still reaches the robot (the Spot API accepts its trajectory) at once."""
    port, ca, _ = spot_api
    robot = connect(port, ca, command_rate_hz=0.2)
    try:
        assert wait_for(lambda: robot.state().time > 0, 5)
        robot.set_power(True)
        for q in ([0.2, -1.0, 2.0, 0.0, -0.8, 0.1], [0.3, -1.1, 2.1, 0.1, -0.9, 0.2]):
            sent = len(robot.arm_applied)
            robot.command_arm(np.array(q))
            assert wait_for(lambda n=sent: len(robot.arm_applied) > n, 2.0), "the target waited for the period"
        sent = len(robot.arm_applied)
        robot.command_arm(np.array(q))  # the same wish again: nothing new to send ...
        new_at = time.time()
        robot.command_arm(np.array(q) + 0.05)  # ... and a new one after it: only that one goes
        assert wait_for(lambda: len(robot.arm_applied) > sent, 2.0)
        assert len(robot.arm_applied) == sent + 1 and robot.arm_applied[-1][0] >= new_at, list(robot.arm_applied)[sent:]
    finally:
        robot.stop()


def test_credentials_come_from_the_environment_never_the_command_line(monkeypatch):
    from teleop_spot.config import credentials

    monkeypatch.setenv("SPOT_USERNAME", "officer")
    monkeypatch.setenv("SPOT_PASSWORD", "s3cret")
    assert credentials() == ("officer", "s3cret")
    monkeypatch.delenv("SPOT_PASSWORD")
    monkeypatch.setattr(sys.stdin, "isatty", lambda: False)
    with pytest.raises(ValueError, match="SPOT_PASSWORD"):
        credentials()
    with pytest.raises(ValueError, match="hostname"):
        SpotRobot(SpotConfig(), "u", "p")


def test_the_server_drives_the_spot_api_sim_from_a_page_and_its_stop_reaches_the_robot(spot_api, monkeypatch):
    import asyncio

    import httpx
    from helpers import until

    from teleop_clients.python_client import TeleopClient, hand
    from teleop_server.serve import ServerThread

    cfg = spot_server_config(spot_api, monkeypatch)
    head = {"p": [0.0, 1.6, 0.0], "q": [0.0, 0.0, 0.0, 1.0]}
    hand0 = np.array([0.2, 1.2, -0.4])
    with ServerThread(cfg) as srv:
        rt = srv.runtime

        async def drive(c, seconds, stick, grip=0.0, move=(0, 0, 0)):
            end, k = time.monotonic() + seconds, 0
            while time.monotonic() < end:
                c.send_pose(
                    right=hand(hand0 + np.asarray(move) * min(1.0, k / 60), grip=grip),
                    left=hand([-0.2, 1.2, -0.4], axes=stick),
                    head=head,
                )
                k += 1
                await asyncio.sleep(1 / 60)  # a headset sends at its frame rate: the server sees a real peer's pacing

        async def body():
            c = TeleopClient(srv.url, cfg.token)
            await c.connect()
            out = {"frames": await until(lambda: len(c.frames) >= 5, 20)}
            async with httpx.AsyncClient(timeout=30) as http:
                r = await http.post(
                    f"{srv.url}/api/robot/power", json={"on": True}, headers={"Authorization": f"Bearer {cfg.token}"}
                )
            out["power"] = r.status_code
            await drive(c, 0.4, (0, 0, 0, 0.0))  # neutral and released first
            x0, q0 = rt.robot.state().base_pose[0], rt.robot.state().arm_q.copy()
            end = time.monotonic() + 10
            while time.monotonic() < end and rt.robot.state().base_pose[0] - x0 <= 0.2:
                # The thumbstick forward; back to neutral when the HUD asks (after a hold).
                await drive(c, 0.2, (0, 0, 0, 0.0 if rt.control.base_waiting else -1.0))
            out["moved"] = rt.robot.state().base_pose[0] - x0
            await drive(c, 0.3, (0, 0, 0, 0.0))
            await drive(c, 2.0, (0, 0, 0, 0.0), grip=1.0, move=(0, 0.1, 0))  # grip, hand 10 cm up
            out["arm"] = float(np.abs(rt.robot.state().arm_q - q0).max())
            c.send_control({"type": "estop"})
            out["stopped"] = await until(lambda: rt.robot.powered is False, 5)
            await c.close()
            return out

        out = asyncio.run(body())
    assert out["frames"] and out["power"] == 204
    assert out["moved"] > 0.2, out
    assert out["arm"] > 0.05, out
    assert out["stopped"]  # the page's STOP reached the robot's own E-Stop (settle, then cut)


def test_the_headset_page_powers_drives_and_moves_the_arm_through_the_spot_api(spot_api, monkeypatch, tmp_path):
    """The real page in headless Chromium (emulated Quest 3) on a server with `--robot spot`:
    the operator powers the robot from the page (confirmed), drives the base with the
    thumbstick and moves the arm through the clutch, all over the Spot API; a STOP from the
    headset reaches the robot's own E-Stop."""
    from helpers import relaxed_control

    from teleop_clients.browser_operator import BrowserOperator, available
    from teleop_server.serve import ServerThread

    if available():
        raise RuntimeError(f"this test needs Chromium and the page's npm packages: {available()}")
    cfg = spot_server_config(spot_api, monkeypatch, control=relaxed_control(heartbeat_timeout=1.5))
    hand0 = [0.2, 1.2, -0.4]
    with ServerThread(cfg) as srv, BrowserOperator(log_path=tmp_path / "browser.log") as b:
        rt = srv.runtime
        b.open(url=f"{srv.url}/?token={cfg.token}")
        b.wait_video(frames=10)
        assert not rt.robot.powered  # never implicit at start
        # The operator powers the robot on the page, confirming, before putting the headset on.
        asked = b.click_and_confirm(selector="#power-on")["asked"]
        assert "Power on" in asked
        assert wait_for(lambda: rt.robot.powered, 20), rt.robot.fault()
        assert b.enter_vr()["inXR"]
        # The thumbstick, seen at neutral first, then forward.
        b.controller(hand="left", axes=[0.0, 0.0])
        b.sleep(ms=500)
        x0 = rt.robot.state().base_pose[0]
        end = time.time() + 10
        while time.time() < end and rt.robot.state().base_pose[0] - x0 <= 0.15:
            # Forward; back to neutral when the HUD asks (after a hold on a loaded machine).
            b.controller(hand="left", axes=[0.0, 0.0 if rt.control.base_waiting else -1.0])
            b.sleep(ms=200)
        b.controller(hand="left", axes=[0.0, 0.0])
        moved = rt.robot.state().base_pose[0] - x0
        assert moved > 0.15, f"the base moved {moved:.2f} m through the Spot API"
        assert wait_for(lambda: abs(rt.robot.state().base_velocity[0]) < 0.02, 5), "stick at neutral: it stops"
        # The clutch: a fresh grip, the hand 10 cm up; the Spot API's arm follows.
        b.controller(hand="right", position=hand0, quaternion=[0, 0, 0, 1])
        b.sleep(ms=400)
        q0 = rt.robot.state().arm_q.copy()
        for _ in range(3):  # "grip again" after a hold on a loaded machine, as a person would
            b.controller(hand="right", buttons={"squeeze": 1})
            if wait_for(lambda: rt.control.engaged, 5):
                break
            b.controller(hand="right", buttons={"squeeze": 0})
            b.sleep(ms=400)
        assert rt.control.engaged, rt.control.hold_reason
        b.move(hand="right", to=[hand0[0], hand0[1] + 0.1, hand0[2]], seconds=1.5)
        assert wait_for(lambda: np.abs(rt.robot.state().arm_q - q0).max() > 0.05, 5), rt.robot.state().arm_q
        b.controller(hand="right", buttons={"squeeze": 0})
        # STOP from the headset (both thumbsticks pressed in): the server latches it and the
        # robot's own E-Stop cuts power.
        b.controller(hand="left", buttons={"thumbstick": 1})
        b.controller(hand="right", buttons={"thumbstick": 1})
        b.sleep(ms=500)
        b.controller(hand="left", buttons={"thumbstick": 0})
        b.controller(hand="right", buttons={"thumbstick": 0})
        assert wait_for(lambda: rt.estops.engaged, 5)
        assert wait_for(lambda: rt.robot.powered is False, 10), rt.robot.fault()


def test_the_door_behaviour_opens_a_door_through_the_spot_api(tmp_path):
    """The S-graph's openDoor on a Spot: the door service, shown the door's opening, opens
    the door the robot stands at and says so; a door out of reach or a robot unpowered is
    refused with the robot's reason."""
    import math

    from sim.lab_view import RemoteLabView
    from sim.spot_api.process import SpotApiProcess

    creds = {"SPOT_USERNAME": "officer", "SPOT_PASSWORD": "s3cret"}
    work = Path(tempfile.mkdtemp(prefix="teleop-door-"))
    api = SpotApiProcess(work, creds, lab_view=work / "lab.sock", start_pose=(2.6, 9.2, math.pi / 2))
    robot = None
    try:
        lab = RemoteLabView(work / "lab.sock")
        storage_door = (2.6, 11.0, 1.0)  # the middle of its opening, 1.8 m ahead, clear of its swing
        robot = connect(api.port, api.ca)
        with pytest.raises(ValueError, match="power"):
            robot.open_door("door_storage", storage_door)
        robot.set_power(True)
        with pytest.raises(ValueError, match="where the door is"):
            robot.open_door("door_storage")
        # The back-room door is 11 m away: the robot finds no door within reach.
        robot.open_door("door_back", (14.0, 7.0, 1.0))
        assert wait_for(lambda: robot.door_progress("door_back") != "opening", 10)
        assert "DOOR_PLANE_NOT_DETECTED" in robot.door_progress("door_back")
        closed = lab.body_axes("door_storage")
        robot.open_door("door_storage", storage_door)
        assert robot.door_progress("door_storage") in ("opening", "open")
        assert wait_for(lambda: robot.door_progress("door_storage") == "open", 20), robot.door_progress("door_storage")
        opened = lab.body_axes("door_storage")
        swung = math.degrees(math.acos(float(np.clip((np.trace(closed.T @ opened) - 1) / 2, -1, 1))))
        assert swung > 60, f"the panel swung {swung:.0f} degrees"
    finally:
        if robot is not None:
            robot.close()
        api.stop()
        shutil.rmtree(work, ignore_errors=True)

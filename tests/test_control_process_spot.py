"""The control process on a Spot (`--robot spot --control-process`): the arm's trajectories
go from a Spot API client of the process's own, on the server's login and a sublease of
its lease, to `teleop sim spot-api` (the unmodified SDK both sides). The robot runs the
newest command for each part it uses, so a command of the server's own on the arm (a
brake, the door behaviour) makes the process's lease older: it gets a newer one. The
robot's door behaviour is not pre-empted by the process: it goes quiet first."""

import asyncio
import math
import os
import shutil
import signal
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
from bosdyn.client.exceptions import LeaseUseError
from bosdyn.client.robot_command import RobotCommandBuilder, RobotCommandClient
from helpers import Headset, arm_tool, local_config, until
from spot_users import connect

UP = np.array([0.0, 0.10, 0.0])  # WebXR: +y is up
DOOR = (2.6, 11.0, 1.0)  # the storage door's opening, 2.3 m ahead of the start pose below (its panel clears the arm)


def _arm_move(q):
    return RobotCommandBuilder.arm_joint_move_helper(joint_positions=[list(q)], times=[0.5])


def test_the_robot_refuses_a_lease_older_than_the_newest_for_the_part_it_commands(spot_api):
    """The robot's rule the channel relies on: a sublease is taken until a newer lease has
    commanded the same part (the arm); another part (the base) is not affected, and a
    sublease of a lease newer again is taken."""
    port, ca, _ = spot_api
    spot = connect(port, ca)
    try:
        spot.set_power(True)
        client = spot.robot.ensure_client(RobotCommandClient.default_service_name)
        q = spot.state().arm_q
        other = spot.robot.lease_wallet.advance().create_sublease("teleop-arm")
        other = other.create_newer()
        client.robot_command(_arm_move(q), lease=other.lease_proto)  # the sublease: taken
        client.robot_command(_arm_move(q))  # the wallet's own, newer: taken, and newest for the arm
        other = other.create_newer()
        with pytest.raises(LeaseUseError):
            client.robot_command(_arm_move(q), lease=other.lease_proto)
        velocity = RobotCommandBuilder.synchro_velocity_command(0.0, 0.0, 0.0)
        client.robot_command(velocity, end_time_secs=time.time() + 0.3, lease=other.lease_proto)
        renewed = spot.robot.lease_wallet.advance().create_sublease("teleop-arm").create_newer()
        client.robot_command(_arm_move(q), lease=renewed.lease_proto)
    finally:
        spot.close()


def test_the_spot_arm_follows_through_the_control_process_and_a_brake_or_the_door_leaves_it_able(monkeypatch, tmp_path):
    """Through the process the arm follows (the backend sends no trajectory of its own).
    Stopped (SIGSTOP): a fault, the server brakes the arm itself; let go on, the held grip
    moves nothing and a fresh one moves the arm: the process's commands are taken after the
    server's brake. The door behaviour asked while the operator grips and moves the hand:
    the door opens, not pre-empted; the grip held through it moves nothing after it (the
    arm would jump to where the hand went meanwhile), a fresh one moves the arm again."""
    from sim.lab_view import RemoteLabView
    from sim.spot_api.process import SpotApiProcess
    from teleop_clients.python_client import TeleopClient
    from teleop_server.serve import ServerThread

    creds = {"SPOT_USERNAME": "officer", "SPOT_PASSWORD": "s3cret"}
    for k, v in creds.items():
        monkeypatch.setenv(k, v)
    work = Path(tempfile.mkdtemp(prefix="teleop-arm-"))
    api = SpotApiProcess(work, creds, lab_view=work / "lab.sock", start_pose=(2.6, 8.7, math.pi / 2))
    try:
        lab = RemoteLabView(work / "lab.sock")
        cfg = local_config(
            eye_size=240,
            robot="spot",
            robot_options={"hostname": "127.0.0.1", "port": api.port, "ca": api.ca, "estop_timeout": 3.0},
            camera="test-pattern",
        )
        cfg.control.process = True
        with ServerThread(cfg) as srv:
            rt = srv.runtime
            process = rt.control.arm_process
            tool = arm_tool(rt)

            def still() -> bool:
                return float(np.abs(rt.robot.state().arm_dq).max()) < 0.01

            async def settled_move(op, p, dp) -> np.ndarray:
                start = tool()
                await op.move(p, dp)
                await until(still, 5)  # the trajectory's look-ahead and the state's stream
                return tool() - start

            async def body():
                c = TeleopClient(srv.url, cfg.token)
                await c.connect()
                op = Headset(c)
                await asyncio.to_thread(rt.robot.set_power, True)
                p0 = np.array([0.2, 1.2, -0.4])
                out: dict = {}
                await op.drive(0.5, p0, grip=0.0)
                await op.drive(0.3, p0)
                out["first"] = await settled_move(op, p0, UP)
                out["backend_sent"] = len(rt.robot.arm_applied)
                # Stopped: the server brakes the arm itself (a newer lease on the arm).
                os.kill(process.pid, signal.SIGSTOP)
                try:
                    out["fault"] = await until(lambda: "control process" in rt.faults, 5)
                    held = tool()
                    await op.move(p0 + UP, -UP)
                    out["stopped_drift"] = float(np.linalg.norm(tool() - held))
                finally:
                    os.kill(process.pid, signal.SIGCONT)
                out["cleared"] = await until(lambda: "control process" not in rt.faults, 10)
                held = tool()
                await op.move(p0 + UP, -UP)  # the grip still held: nothing
                out["held"] = float(np.linalg.norm(tool() - held))
                await op.fresh_grip(p0)
                out["after_brake"] = await settled_move(op, p0, UP)
                # The door, asked while the hand goes on moving with the grip held.
                closed = lab.body_axes("door_storage")
                rt.robot.open_door("door_storage", DOOR)
                for k in range(200):
                    if rt.robot.door_progress("door_storage") != "opening":
                        break
                    await op.drive(0.1, p0 + UP + (k % 20) * 0.005 * UP)
                out["door"] = rt.robot.door_progress("door_storage")
                opened = lab.body_axes("door_storage")
                out["swung"] = math.degrees(math.acos(float(np.clip((np.trace(closed.T @ opened) - 1) / 2, -1, 1))))
                held = tool()
                await op.move(p0 + UP, -UP)  # the grip held through the door: nothing
                await until(still, 5)
                out["held_after_door"] = float(np.linalg.norm(tool() - held))
                await op.fresh_grip(p0 + UP)
                out["after_door"] = await settled_move(op, p0 + UP, -UP)
                await c.close()
                return out

            out = asyncio.run(body())
    finally:
        api.stop()
        shutil.rmtree(work, ignore_errors=True)
    assert np.linalg.norm(out["first"] - [0.0, 0.0, 0.10]) < 0.02, out
    assert out["backend_sent"] == 0, "the process sends the arm's trajectories, not the server's backend"
    assert out["fault"] and out["stopped_drift"] < 0.02, out
    assert out["cleared"] and out["held"] < 0.01, out
    assert np.linalg.norm(out["after_brake"] - [0.0, 0.0, 0.10]) < 0.02, out
    assert out["door"] == "open" and out["swung"] > 60, out
    assert out["held_after_door"] < 0.01, out
    assert np.linalg.norm(out["after_door"] - [0.0, 0.0, -0.10]) < 0.02, out

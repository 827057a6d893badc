"""The arm's control loop in a process of its own (`--control-process`): the driver's
rules on a clock the test moves, over real shared memory; then the server, the process
and `teleop sim ros2` (a robot outside the server, over DDS): the arm follows through the
process, and a process stopped or killed holds the robot, the base included, and from
then on the arm moves only on a fresh grip."""

import asyncio
import os
import signal
import time

import numpy as np
import pytest
from helpers import Headset, arm_tool, local_config, until, wait_for
from test_ros2_robot import _arm_options, _start_sim, domain  # noqa: F401  (a fixture)

from ik.arm_teleop import ArmTeleop
from ik.bench import xr_sample
from ik.config import load
from teleop_control.driver import ArmDriver
from teleop_control.shared import Blocks, SeqBlock

UP = np.array([0.0, 0.10, 0.0])  # WebXR: +y is up


class SentArm:
    """The arm channel's far end, as the robot would see it: what was sent, in order."""

    def __init__(self):
        self.sent: list[np.ndarray] = []
        self.in_flight = False  # a command handed on but not yet answered
        self.renewals: list[dict] = []

    def send(self, q, gripper):
        self.sent.append(np.array(q, float))

    def busy(self):
        return self.in_flight

    def renew(self, **options):
        self.renewals.append(options)

    def close(self):
        pass


def _driver(clock_start: float = 100.0):
    cfg = load()
    arm = ArmTeleop(cfg)
    blocks = Blocks(cfg.arm.dof)
    channel = SentArm()
    return ArmDriver(arm, channel, blocks, server_timeout=0.3, gap=0.1), blocks, channel


def _hand(blocks, seq, t, p, grip):
    s = xr_sample(t, p, np.eye(3), grip=grip)
    blocks.sample.write(seq=seq, t=t, position=s.position, orientation=s.orientation, grip=grip, trigger=0.0)


def _run(driver, blocks, start, seconds, moving=True, grip=True, beat=True, seq0=0, dt=0.002, p0=None):
    """`seconds` of steps: the server's heartbeat each step (if `beat`), a hand sample every
    7 steps (a headset's rate), moving up 10 cm a second while `moving`."""
    p0 = np.array([0.6, 0.0, 0.4]) if p0 is None else p0
    now, seq = start, seq0
    for k in range(int(seconds / dt)):
        now = start + k * dt
        if beat:
            blocks.gate.write(beat=now, operating=1)
        if k % 7 == 0:
            seq += 1
            _hand(blocks, seq, now, p0 + (np.array([0, 0, 0.1 * (now - start)]) if moving else 0), grip)
        driver.step(now, now + 1.7e9)
    return now, seq


def _moved(channel, since: int) -> float:
    q = np.array(channel.sent[since:])
    return float(np.abs(q - q[0]).max()) if len(q) else 0.0


def test_the_driver_moves_only_while_the_server_lets_it_and_a_silent_server_or_a_stall_holds():
    driver, blocks, channel = _driver()
    try:
        # The gate closed (not operating): samples are not taken.
        blocks.gate.write(beat=100.0, operating=0)
        for k in range(50):
            _hand(blocks, k + 1, 100.0 + k * 0.014, np.array([0.6, 0, 0.4 + 0.01 * k]), True)
            driver.step(100.0 + k * 0.014, 0.0)
        assert _moved(channel, 0) < 1e-6
        # Open, a release then a press, the hand moving: the arm follows.
        now, seq = _run(driver, blocks, 101.0, 0.2, moving=False, grip=False, seq0=100)
        n = len(channel.sent)
        now, seq = _run(driver, blocks, now + 0.002, 1.0, seq0=seq)
        assert _moved(channel, n) > 0.05, "the arm follows a fresh grip"
        # The server's heartbeat stops (it hung or died): the arm brakes and holds; the grip
        # still held and the hand moving, it stays held even once the server beats again.
        holds = driver.holds
        now, seq = _run(driver, blocks, now + 0.002, 0.5, beat=False, seq0=seq)
        n = len(channel.sent)
        now, seq = _run(driver, blocks, now + 0.002, 1.0, seq0=seq)
        assert _moved(channel, n) < 1e-3 and driver.holds == holds + 1, _moved(channel, n)
        assert driver.arm.needs_release
        # Released and pressed again: it follows; then a step 0.3 s after the last (this
        # process was stopped): it holds, and the held grip moves nothing.
        now, seq = _run(driver, blocks, now + 0.002, 0.2, moving=False, grip=False, seq0=seq)
        n = len(channel.sent)
        now, seq = _run(driver, blocks, now + 0.002, 0.6, seq0=seq)
        assert _moved(channel, n) > 0.02
        now, seq = _run(driver, blocks, now + 0.3, 0.3, seq0=seq)  # braking, from the stall's hold
        n = len(channel.sent)
        now, seq = _run(driver, blocks, now + 0.002, 1.0, seq0=seq)
        assert _moved(channel, n) < 1e-3 and driver.holds == holds + 2
        # A hold the server orders (a new counter) holds too.
        now, seq = _run(driver, blocks, now + 0.002, 0.2, moving=False, grip=False, seq0=seq)
        now, seq = _run(driver, blocks, now + 0.002, 0.4, seq0=seq)
        blocks.gate.write(hold=1, hold_at=now)
        now, seq = _run(driver, blocks, now + 0.002, 0.3, seq0=seq)
        n = len(channel.sent)
        now, seq = _run(driver, blocks, now + 0.002, 0.8, seq0=seq)
        assert _moved(channel, n) < 1e-3 and driver.arm.needs_release
        # The server asks it to stop: the step says so.
        blocks.gate.write(stop=1)
        assert driver.step(now + 0.002, 0.0) is False
    finally:
        blocks.close()


def test_a_quiet_gate_sends_nothing_said_only_once_nothing_is_on_its_way_and_renewals_reach_the_channel():
    """The robot's own behaviour (Spot's door) asks for quiet: from that step nothing is sent,
    whatever the hand does; the process says it is quiet only once its channel has nothing
    on the way; after it, the arm moves only on a fresh grip. A renewal of the channel's
    options is handed on once, and one the channel was opened with is not handed again."""
    driver, blocks, channel = _driver()
    try:
        now, seq = _run(driver, blocks, 100.0, 0.2, moving=False, grip=False)
        now, seq = _run(driver, blocks, now + 0.002, 0.5, seq0=seq)
        assert _moved(channel, 0) > 0.02, "the arm follows the grip"
        channel.in_flight = True
        blocks.gate.write(quiet=1, quiet_n=1)
        n = len(channel.sent)
        now, seq = _run(driver, blocks, now + 0.002, 0.5, seq0=seq)
        assert len(channel.sent) == n, "nothing is sent while the gate says quiet"
        assert blocks.arm.read()["quiet_n"] == 0, "not quiet while a command may still reach the robot"
        channel.in_flight = False
        now, seq = _run(driver, blocks, now + 0.002, 0.01, seq0=seq)
        assert blocks.arm.read()["quiet_n"] == 1
        blocks.gate.write(quiet=0, quiet_n=2)
        now, seq = _run(driver, blocks, now + 0.002, 0.2, seq0=seq)
        assert blocks.arm.read()["quiet_n"] == 2
        n = len(channel.sent)
        now, seq = _run(driver, blocks, now + 0.002, 0.8, seq0=seq)
        assert _moved(channel, n) < 1e-3 and driver.arm.needs_release, "after the behaviour: a fresh grip first"
        now, seq = _run(driver, blocks, now + 0.002, 0.2, moving=False, grip=False, seq0=seq)
        n = len(channel.sent)
        now, seq = _run(driver, blocks, now + 0.002, 0.5, seq0=seq)
        assert _moved(channel, n) > 0.02
        # Renewals: each once, in the order written.
        blocks.gate.write(renewal=b'{"lease": "A"}', renewal_n=1)
        now, seq = _run(driver, blocks, now + 0.002, 0.05, seq0=seq)
        blocks.gate.write(renewal=b'{"lease": "B", "token": "t"}', renewal_n=2)
        now, seq = _run(driver, blocks, now + 0.002, 0.05, seq0=seq)
        assert channel.renewals == [{"lease": "A"}, {"lease": "B", "token": "t"}]
        # A process started after renewal 2 (its channel opened with what that said) skips it.
        later = ArmDriver(ArmTeleop(load()), SentArm(), blocks, server_timeout=0.3, gap=0.1, renewal_seen=2)
        later.step(now + 0.004, 0.0)
        assert later.channel.renewals == []
    finally:
        blocks.close()


WRITER = """
import sys, time
import numpy as np
from teleop_control.shared import SeqBlock
block = SeqBlock(np.dtype([("v", "f8", 4096)]), sys.argv[1])
end, k = time.monotonic() + float(sys.argv[2]), 0
while time.monotonic() < end:
    k += 1
    block.write(v=np.full(4096, float(k)))
print(k)
"""


def test_a_reader_of_a_block_never_sees_half_a_write():
    """The seqlock across processes (no interpreter lock between them): a writer process
    keeps writing a record of 4096 numbers, all one number each time; the reader never
    reads two different numbers in one record, and does read many different records."""
    import subprocess
    import sys

    block = SeqBlock(np.dtype([("v", "f8", 4096)]))
    writer = subprocess.Popen([sys.executable, "-c", WRITER, block.name, "2.0"], stdout=subprocess.PIPE, text=True)
    torn, seen = 0, set()
    try:
        while writer.poll() is None:
            v = block.read()["v"]
            torn += int(v.min() != v.max())
            seen.add(float(v[0]))
        writes = int(writer.stdout.read())
    finally:
        writer.kill()
        block.close()
    assert torn == 0, torn
    assert writes > 1000 and len(seen) > 100, (writes, len(seen))


def test_the_control_process_needs_a_robot_that_offers_a_channel_to_its_arm(monkeypatch):
    from sim.robot import SimRobot
    from teleop_server.runtime import TeleopRuntime

    cfg = local_config(eye_size=240)
    cfg.control.process = True
    monkeypatch.setattr(SimRobot, "arm_channel", lambda self: None)  # a robot that offers none
    with pytest.raises(ValueError, match="--control-process: this robot's arm can only be commanded"):
        TeleopRuntime(cfg)


def test_the_in_process_sims_arm_follows_through_the_control_process_and_its_death_holds_it():
    """The in-process sim's arm driven by a control process: its commands reach the sim's
    physics through the sim's inbox (the server's backend sends none); killed while the
    operator grips and moves the hand: a fault, the arm stays; a new process is started,
    from which the held grip moves nothing and a fresh one moves the arm 10 cm."""
    from teleop_clients.python_client import TeleopClient
    from teleop_server.serve import ServerThread

    cfg = local_config(eye_size=240, camera="test-pattern")
    cfg.control.process = True
    with ServerThread(cfg) as srv:
        rt = srv.runtime
        process = rt.control.arm_process
        called = []
        own = rt.robot.command_arm
        rt.robot.command_arm = lambda q: (called.append(np.array(q)), own(q))  # the server's own commands, counted
        tool = arm_tool(rt)

        async def body():
            c = TeleopClient(srv.url, cfg.token)
            await c.connect()
            op = Headset(c)
            p0 = np.array([0.2, 1.2, -0.4])
            out: dict = {}
            await op.drive(0.5, p0, grip=0.0)
            await op.drive(0.3, p0)
            out["first"] = await op.moved(tool, p0, UP)
            out["server_commands"] = len(called)
            out["inbox"] = int(rt.robot._inbox.block.read()["n"])
            os.kill(process.pid, signal.SIGKILL)
            out["fault"] = await until(lambda: "control process" in rt.faults, 5)
            out["drift"] = float(np.linalg.norm(await op.moved(tool, p0 + UP, -UP)))
            out["restarted"] = await until(lambda: "control process" not in rt.faults, 30)
            out["held"] = float(np.linalg.norm(await op.moved(tool, p0 + UP, -UP)))
            await op.fresh_grip(p0)
            out["after"] = await op.moved(tool, p0, UP)
            await c.close()
            return out

        out = asyncio.run(body())
    assert np.linalg.norm(out["first"] - [0.0, 0.0, 0.10]) < 0.02, out
    assert out["server_commands"] == 0 and out["inbox"] > 50, out
    assert out["fault"] and out["drift"] < 0.02, out
    assert out["restarted"] and out["held"] < 0.01, out
    assert np.linalg.norm(out["after"] - [0.0, 0.0, 0.10]) < 0.02, out


def test_the_arm_follows_through_the_control_process_and_its_stop_or_death_holds_the_robot(domain, tmp_path):  # noqa: F811
    """`teleop sim ros2`'s arm driven by a control process of its own: the samples reach it
    as they arrive and it, not the server's backend, sends the trajectories. Stopped
    (SIGSTOP) while the operator grips, moves the hand and drives the base: a fault, the
    base stops, the arm stays; let go on (SIGCONT), the held grip moves nothing until a
    fresh one. Killed: the same, and a new process is started from which the arm again
    moves only on a fresh grip."""
    from teleop_clients.python_client import TeleopClient
    from teleop_server.serve import ServerThread

    sim = _start_sim(domain, tmp_path / "received.json")
    try:
        cfg = local_config(eye_size=240, robot="ros2", robot_options=_arm_options(domain), camera="test-pattern")
        cfg.control.process = True
        with ServerThread(cfg) as srv:
            rt = srv.runtime
            process = rt.control.arm_process
            tool = arm_tool(rt)

            async def lose(op, p, why):
                """The hand moving down and the stick forward while the process is `why`."""
                out = {"tool": tool()}
                end = time.monotonic() + 5
                while time.monotonic() < end and "control process" not in rt.faults:
                    await op.drive(0.05, p, stick=-1.0)
                out["fault"] = rt.faults.get("control process")
                await op.move(p, np.array([0.0, -0.08, 0.0]), stick=-1.0)
                out["base_speed"] = float(abs(rt.robot.state().base_velocity[0]))
                out["drift"] = float(np.linalg.norm(tool() - out["tool"]))
                return out

            async def body():
                c = TeleopClient(srv.url, cfg.token)
                await c.connect()
                op = Headset(c)
                await until(lambda: rt.robot.fault() is None, 20)
                p0 = np.array([0.2, 1.2, -0.4])
                out: dict = {"pid": process.pid, "server_pid": os.getpid()}
                await op.drive(0.5, p0, grip=0.0)  # the base's stick at neutral, the grip released
                await op.drive(0.3, p0)
                out["first"] = await op.moved(tool, p0, UP)
                out["backend_sent"] = rt.robot.sent["trajectories"]
                # Stopped: the server sees it, holds, stops the base.
                await op.drive(0.4, p0 + UP, stick=-1.0)
                out["base_before"] = float(abs(rt.robot.state().base_velocity[0]))
                os.kill(process.pid, signal.SIGSTOP)
                try:
                    out["stopped"] = await lose(op, p0 + UP, "stopped")
                finally:
                    os.kill(process.pid, signal.SIGCONT)
                out["cleared"] = await until(lambda: "control process" not in rt.faults, 10)
                out["held"] = float(np.linalg.norm(await op.moved(tool, p0 + UP, -UP)))  # the grip still held: nothing
                await op.fresh_grip(p0)
                out["after_stop"] = await op.moved(tool, p0, UP)
                # Killed: the same, and another process takes over.
                os.kill(process.pid, signal.SIGKILL)
                out["killed"] = await lose(op, p0 + UP, "killed")
                out["restarted"] = await until(lambda: "control process" not in rt.faults, 30)
                out["new_pid"] = process.pid
                out["held_after_kill"] = float(np.linalg.norm(await op.moved(tool, p0 + UP, -UP)))
                await op.fresh_grip(p0)
                out["after_kill"] = await op.moved(tool, p0, UP)
                out["latency"] = rt.control.latency_summary()
                await c.close()
                return out

            out = asyncio.run(body())
    finally:
        sim.terminate()
        sim.wait(timeout=10)
    assert out["pid"] != out["server_pid"]
    assert np.linalg.norm(out["first"] - [0.0, 0.0, 0.10]) < 0.02, out
    assert out["backend_sent"] == 0, "the process sends the arm's trajectories, not the server's backend"
    assert out["latency"]["samples"] > 100, out["latency"]
    for what in ("stopped", "killed"):
        lost = out[what]
        assert lost["fault"] is not None, (what, lost)
        assert lost["base_speed"] < 0.02 and lost["drift"] < 0.02, (what, lost, out["base_before"])
    assert out["base_before"] > 0.05, "the base was driving when the process went"
    assert out["cleared"] and out["restarted"] and out["new_pid"] != out["pid"], out
    assert out["held"] < 0.01 and out["held_after_kill"] < 0.01, out
    assert np.linalg.norm(out["after_stop"] - [0.0, 0.0, 0.10]) < 0.02, out
    assert np.linalg.norm(out["after_kill"] - [0.0, 0.0, 0.10]) < 0.02, out


def _children(pid: int) -> list[int]:
    """The processes whose parent is `pid` (from /proc)."""
    out = []
    for stat in os.listdir("/proc"):
        if stat.isdigit():
            try:
                fields = open(f"/proc/{stat}/stat").read().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                out.append(int(stat))
    return out


def _cmdline(pid: int) -> str:
    try:
        return open(f"/proc/{pid}/cmdline").read().replace("\0", " ")
    except OSError:
        return ""


def _mapped_shared_memory(pid: int) -> bool:
    try:
        return "/dev/shm/" in open(f"/proc/{pid}/maps").read()
    except OSError:
        return False


def test_the_control_process_goes_with_a_server_killed_outright(tmp_path, domain):  # noqa: F811
    """`teleop serve --robot ros2 --control-process --pose-link` killed with SIGKILL (no
    goodbye): its control process sees the end of its wake pipe and exits, rather than live
    on holding a connection to the robot, and its pose link (up: the shared memory mapped)
    the end of its stdin."""
    import subprocess
    import sys

    import httpx

    from sim.ros2_robot.process import Ros2SimProcess
    from teleop_core.ports import free_port

    sim = Ros2SimProcess(tmp_path, domain)
    port = free_port()
    cmd = [sys.executable, "-m", "teleop_server.cli", "serve", "--http", "--port", str(port), "--robot", "ros2"]
    cmd += ["--robot-option", f"config={sim.config_path}", "--camera", "test-pattern", "--control-process"]
    cmd += ["--pose-link"]
    cmd += ["--state-dir", str(tmp_path / "state"), "--exit-with-parent"]
    server = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    found: list[int] = []

    def up() -> bool:
        assert server.poll() is None, "the server exited at start"
        try:
            if httpx.get(f"http://127.0.0.1:{port}/api/health", timeout=1).status_code != 200:
                return False
        except httpx.HTTPError:
            return False
        children = {_cmdline(c): c for c in _children(server.pid)}
        found[:] = [c for name, c in children.items() if "teleop_control.child" in name] + [
            c for name, c in children.items() if "teleop_server.pose_link_child" in name and _mapped_shared_memory(c)
        ]
        return len(found) == 2

    try:
        assert wait_for(up, 90, period=0.2), "no control process and pose link beside the server"
        child, link = found
        server.kill()
        server.wait(timeout=10)
        assert wait_for(lambda: not _cmdline(child), 5), "the control process outlived its server"
        assert wait_for(lambda: not _cmdline(link), 5), "the pose link outlived its server"
    finally:
        if server.poll() is None:
            server.kill()
        sim.stop()

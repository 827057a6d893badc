"""The pose link (`--control-process --pose-link`): a page's hand samples on a peer of
their own, read in a process of its own and written straight into the control process's
shared memory. The link's rule on real shared memory (only the holder's samples, never
an older or a late one, none while the arm may not move); the driver's (the newest of
the two blocks, never one older than a sample taken); then the server, the link, the
control process and `teleop sim ros2`: the arm follows through the link, a page not in
control moves nothing through its own, and a link killed leaves the page on its
session's own channel, the arm following on a fresh grip."""

import asyncio
import os
import signal

import httpx
import numpy as np
from helpers import Headset, arm_tool, local_config, until
from test_control_process import SentArm, _hand, _moved
from test_ros2_robot import _arm_options, _start_sim, domain  # noqa: F401  (a fixture)

from ik.arm_teleop import ArmTeleop
from ik.config import load
from teleop_control.driver import ArmDriver
from teleop_control.shared import LINK_SEQ0, Blocks
from teleop_server.messages import pose_from
from teleop_server.pose_link_writer import LinkWriter

UP = np.array([0.0, 0.10, 0.0])  # WebXR: +y is up


def _pose(t_ms: float, p=(0.2, 1.2, -0.4), grip=1.0) -> dict:
    hand = {"p": list(p), "q": [0.0, 0.0, 0.0, 1.0], "grip": grip, "trigger": 0.0, "buttons": [], "axes": [0.0] * 4}
    return {"type": "pose", "seq": 1, "t": t_ms, "source": "xr", "hands": {"right": hand}}


def test_the_link_writes_only_the_holders_fresh_samples_and_the_process_takes_them_only_while_the_arm_may_move():
    """Written with its time on this machine's clock and a seq of the link's own, and the
    control process woken; refused: another session's, an older one, a late one. Written
    while the gate says the arm may not move, but not taken by the process then."""
    cfg = load()
    blocks = Blocks(cfg.arm.dof)
    read, write = os.pipe()
    os.set_blocking(read, False)
    try:
        writer = LinkWriter(blocks, write, max_lateness=0.2)
        blocks.gate.write(holder=b"abc", operating=1)
        wall, mono, sent = 1.7e9, 100.0, 5_000.0  # the page's clock (ms), this machine's
        seq, why = writer.offer("abc", pose_from(_pose(sent)), wall, mono)
        assert (seq, why) == (LINK_SEQ0 + 1, None)
        s = blocks.link.read()
        assert int(s["seq"]) == seq and s["grip"] == 1
        assert abs(float(s["t"]) - mono) < 1e-9  # the fastest delivery so far: mapped to its arrival
        assert float(s["arrived"]) == wall and abs(float(s["created"]) - sent / 1e3) < 1e-9
        assert os.read(read, 16) == b"l"
        assert writer.offer("xyz", pose_from(_pose(sent + 10)), wall, mono + 0.01) == (0, "not in control")
        assert writer.offer("abc", pose_from(_pose(sent - 5)), wall, mono + 0.01) == (
            0,
            "stale (older than the newest)",
        )
        assert writer.offer("abc", pose_from(_pose(sent + 20)), wall, mono + 0.5)[1] == "late"
        assert int(blocks.link.read()["seq"]) == LINK_SEQ0 + 1, "nothing written but the first"
        seq, why = writer.offer("abc", pose_from(_pose(sent + 40)), wall, mono + 0.04)
        assert why is None and seq == LINK_SEQ0 + 2
        # The gate shut: still written, but the process's step takes nothing from it.
        driver = ArmDriver(ArmTeleop(cfg), SentArm(), blocks, server_timeout=0.3, gap=0.1)
        blocks.gate.write(operating=0, beat=mono + 0.05)
        seq, why = writer.offer("abc", pose_from(_pose(sent + 50)), wall, mono + 0.05)
        assert why is None and seq == LINK_SEQ0 + 3
        driver.step(mono + 0.05, wall)
        assert driver.arm.newest_sample is None, "the process took a sample while the arm may not move"
        blocks.gate.write(operating=1, beat=mono + 0.06)
        writer.offer("abc", pose_from(_pose(sent + 60)), wall, mono + 0.06)
        driver.step(mono + 0.06, wall)
        assert driver.arm.newest_sample is not None, "and takes the next once it may"
    finally:
        os.close(read)
        os.close(write)
        blocks.close()


def test_the_driver_takes_the_newest_of_the_two_blocks_and_never_an_older_one():
    """The arm follows samples from the link's block as from the server's; of two new in
    one step the newer is taken, and a sample of the server's older than one taken from
    the link does not set the arm back."""
    cfg = load()
    blocks = Blocks(cfg.arm.dof)
    channel = SentArm()
    driver = ArmDriver(ArmTeleop(cfg), channel, blocks, server_timeout=0.3, gap=0.1)
    p0 = np.array([0.6, 0.0, 0.4])
    try:
        now, seq = 100.0, 0

        def steps(n: int, rising: bool) -> None:
            nonlocal now, seq
            for k in range(n):  # the link's samples at a headset's rate, the hand up 10 cm a second
                now += 0.002
                blocks.gate.write(beat=now, operating=1)
                if k % 7 == 0:
                    seq += 1
                    top = min(now - 100.0, 1.0)
                    s = _hand_sample(now, p0 + [0, 0, 0.1 * (top if rising else 1.0)])
                    blocks.link.write(seq=LINK_SEQ0 + seq, t=now, grip=1, trigger=0.0, **s)
                driver.step(now, now + 1.7e9)

        steps(500, rising=True)
        assert _moved(channel, 0) > 0.05, "the arm follows the link's samples"
        steps(500, rising=False)  # held at the top: the arm settles there
        top = _hand_sample(now, p0 + [0, 0, 0.1])
        blocks.link.write(seq=LINK_SEQ0 + seq + 1, t=now + 0.001, grip=1, trigger=0.0, **top)
        _hand(blocks, 7, now + 0.0005, p0 + [0, 0, 0.095], True)  # the server's, new too, but older
        driver.step(now + 0.002, now + 1.7e9)
        assert driver.arm.newest_sample.t == now + 0.001, "of two new samples the older was taken"
        seq, now = seq + 1, now + 0.002
        since = len(channel.sent)
        _hand(blocks, 1, 100.0, p0, True)  # the server's block: a sample from the start, 10 cm lower
        steps(200, rising=False)
        assert _moved(channel, since) < 1e-3, "an older sample from the other block set the arm back"
    finally:
        blocks.close()


def _hand_sample(t, p) -> dict:
    from ik.bench import xr_sample

    s = xr_sample(t, p, np.eye(3), grip=True)
    return {"position": s.position, "orientation": s.orientation}


def test_the_arm_follows_through_the_pose_link_and_a_dead_link_leaves_the_session_s_own_way(domain, tmp_path):  # noqa: F811
    """`teleop sim ros2`'s arm, the control process, the pose link: the operator's samples
    go the link's way (the server writes none of its own) and the arm follows; a watcher's
    page, not in control, moving its hand on its own link moves nothing; the link killed,
    the page is told, its samples come on the session's own channel and the arm follows
    on a fresh grip; a new link is started for the next page's offer."""
    from teleop_clients.python_client import TeleopClient
    from teleop_server.serve import ServerThread

    sim = _start_sim(domain, tmp_path / "received.json")
    try:
        cfg = local_config(eye_size=240, robot="ros2", robot_options=_arm_options(domain), camera="test-pattern")
        cfg.control.process = True
        cfg.control.pose_link = True
        with ServerThread(cfg) as srv:
            rt = srv.runtime
            tool = arm_tool(rt)

            async def body():
                c = TeleopClient(srv.url, cfg.token)
                await c.connect()
                op = Headset(c)
                await until(lambda: rt.robot.fault() is None, 20)
                out: dict = {"linked": c.link_channel is not None, "link_pid": rt.pose_link.pid}
                p0 = np.array([0.2, 1.2, -0.4])
                await op.drive(0.5, p0, grip=0.0)
                await op.drive(0.3, p0)
                out["first"] = await op.moved(tool, p0, UP)
                out["server_written"] = int(rt.control.arm_process.blocks.sample.read()["seq"])
                out["link_written"] = int(rt.control.arm_process.blocks.link.read()["seq"]) - LINK_SEQ0
                session = rt.sessions[c.session_id]
                # Bad input on the link, and a broken offer for it: refused, the link kept.
                c.link_channel.send("{not json")
                c.link_channel.send('{"type": "heartbeat", "t": 1}')
                async with httpx.AsyncClient() as http:
                    r = await http.post(
                        f"{srv.url}/api/sessions/{c.session_id}/pose-link",
                        json={"sdp": "v=0 broken", "type": "offer"},
                        headers=c.headers,
                    )
                out["broken_offer"] = (r.status_code, r.json().get("detail", ""))
                await op.drive(0.3, p0 + UP)
                out["refused"] = {k: v for k, v in session.rejected.items() if k.startswith("pose link")}
                out["still_linked"] = (c.link_channel is not None, len(rt.pose_link.linked))
                out["received_linked"] = session.received["linked"]
                out["applied"] = rt.control.latency_summary()["samples"]
                # A watcher's page on its own link: refused there, nothing moves.
                w = TeleopClient(srv.url, cfg.token, name="watcher", control=False)
                await w.connect()
                watcher = Headset(w)
                out["watcher_linked"] = w.link_channel is not None
                await op.drive(0.3, p0 + UP, grip=0.0)  # the operator lets go and keeps still
                held = tool()
                await watcher.drive(0.3, p0, grip=0.0)
                await watcher.move(p0, -UP)
                out["watcher_moved"] = float(np.linalg.norm(tool() - held))
                out["watcher_refused"] = rt.sessions[w.session_id].rejected["pose: not in control"]
                await w.close()
                # The link killed: the page is told, and the session's own channel carries on.
                os.kill(rt.pose_link.pid, signal.SIGKILL)
                out["told"] = await until(lambda: c.link_channel is None, 10)
                before = session.received["pose"]
                await op.drive(0.3, p0 + UP, grip=0.0)
                await op.drive(0.3, p0 + UP)
                out["after_kill"] = await op.moved(tool, p0 + UP, -UP)
                out["own_channel"] = (
                    session.received["pose"] - before - (session.received["linked"] - out["received_linked"])
                )
                # A new page's offer starts a new link.
                n = TeleopClient(srv.url, cfg.token, name="next", control=False)
                await n.connect()
                out["new_link"] = (n.link_channel is not None, rt.pose_link.pid, rt.pose_link.starts)
                await n.close()
                await c.close()
                return out

            out = asyncio.run(body())
    finally:
        sim.terminate()
        sim.wait(timeout=10)
    assert out["linked"], "the client opened the pose link the server offered"
    assert np.linalg.norm(out["first"] - [0.0, 0.0, 0.10]) < 0.02, out
    assert out["server_written"] == 0, "the server wrote samples itself: they did not go the link's way"
    assert out["broken_offer"][0] == 400 and "bad offer" in out["broken_offer"][1], out["broken_offer"]
    assert len(out["refused"]) == 2 and "only poses on the pose link" in " ".join(out["refused"]), out["refused"]
    assert out["still_linked"] == (True, 1), out
    assert out["link_written"] > 50 and out["received_linked"] > 50, out
    assert out["applied"] > 50, out
    assert out["watcher_linked"] and out["watcher_refused"] > 20 and out["watcher_moved"] < 0.005, out
    assert out["told"], "the page was not told its link had gone"
    assert out["own_channel"] > 50, out
    assert np.linalg.norm(out["after_kill"] - [0.0, 0.0, -0.10]) < 0.02, out
    assert out["new_link"][0] and out["new_link"][1] != out["link_pid"] and out["new_link"][2] == 2, out


def test_the_headset_page_sends_its_hand_samples_on_the_pose_link(domain, tmp_path):  # noqa: F811
    """The real page (headless Chromium, an emulated headset) opens the pose link the
    server offers: its samples go that way (the link writes them, the server none), and a
    grip and a 10 cm step of the controller move `teleop sim ros2`'s arm 10 cm."""
    from helpers import grip_until_engaged, relaxed_control, wait_for

    from teleop_clients.browser_operator import BrowserOperator
    from teleop_server.serve import ServerThread

    sim = _start_sim(domain, tmp_path / "received.json")
    try:
        cfg = local_config(
            eye_size=240,
            robot="ros2",
            robot_options=_arm_options(domain),
            camera="test-pattern",
            control=relaxed_control(heartbeat_timeout=1.5),  # the emulated headset shares the two cores
        )
        cfg.control.process = True
        cfg.control.pose_link = True
        with ServerThread(cfg) as srv, BrowserOperator(log_path=tmp_path / "browser.log") as b:
            rt = srv.runtime
            blocks = rt.control.arm_process.blocks
            tool = arm_tool(rt)

            b.open(url=f"{srv.url}/?token={cfg.token}")
            b.wait_video(frames=5, timeout_ms=60000)
            assert wait_for(lambda: b.eval(expr="teleop.link.stats.poseLink || ''")["value"] == "open", 20)
            b.enter_vr()
            b.controller(hand="right", position=[0.2, 1.2, -0.4], quaternion=[0, 0, 0, 1])
            assert wait_for(lambda: rt.robot.fault() is None, 20)
            server0, link0 = int(blocks.sample.read()["seq"]), int(blocks.link.read()["seq"])
            grip_until_engaged(b, srv)
            start = tool()
            b.move(hand="right", to=[0.2, 1.3, -0.4], seconds=1.0)
            moved = wait_for(lambda: np.linalg.norm(tool() - start - [0.0, 0.0, 0.10]) < 0.02, 10)
            stats = b.eval(expr="teleop.link.stats")["value"]
            hud = "document.getElementById('hud-latency').textContent"
            told = wait_for(lambda: "poses: own link" in b.eval(expr=hud)["value"], 10)
            server1, link1 = int(blocks.sample.read()["seq"]), int(blocks.link.read()["seq"])
            end = tool() - start
    finally:
        sim.terminate()
        sim.wait(timeout=10)
    assert stats["posesLinked"] > 50 and link1 - link0 > 30, (stats, link0, link1)
    assert server1 == server0, "the server wrote samples itself: the page's went its session's way"
    assert moved, end
    assert told, "the HUD does not say the poses go on their own link"

"""The teleop server on the simulated Spot, driven by a real aiortc client over WebRTC."""

import asyncio
import json
import time

import httpx
import numpy as np
import pytest
from helpers import local_config, until

from sim.base_controller import BaseLimits
from sim.lab import ROBOT_START
from teleop_clients.python_client import TeleopClient, hand
from teleop_server.config import ControlSettings
from teleop_server.serve import ServerThread

HEAD = {"p": [0.0, 1.6, 0.0], "q": [0.0, 0.0, 0.0, 1.0]}
HAND0 = np.array([0.2, 1.2, -0.4])


@pytest.fixture(scope="module")
def server():
    with ServerThread(local_config()) as srv:
        yield srv


def run(coro):
    return asyncio.run(coro)


async def connected(server, **kw) -> TeleopClient:
    c = TeleopClient(server.url, server.config.token, **kw)
    await c.connect()
    return c


async def close_all(server, *clients):
    for c in clients:
        await c.close()
    assert await until(lambda: not server.runtime.sessions, 10.0), "sessions did not close"


async def stream_hand(c: TeleopClient, path, grip=1.0, rate=60.0, left=None):
    """Send hand positions at the headset's rate (one per 1/rate s)."""
    for p in path:
        c.send_pose(right=hand(p, grip=grip), left=left, head=HEAD)
        await asyncio.sleep(1.0 / rate)  # a headset sends at its frame rate: the server sees a real peer's pacing


# -- API and security -----------------------------------------------------------------


def test_health_is_open_but_the_api_needs_the_token(server):
    base = server.url
    assert httpx.get(f"{base}/api/health").json() == {"ok": True}
    assert httpx.get(f"{base}/api/status").status_code == 401
    assert httpx.get(f"{base}/api/status", headers={"Authorization": "Bearer wrong"}).status_code == 401
    assert httpx.post(f"{base}/api/sessions", json={"name": "x"}).status_code == 401
    assert (
        httpx.post(f"{base}/api/sessions", json={"name": "x"}, headers={"Authorization": "Bearer nope"}).status_code
        == 401
    )
    ok = httpx.get(f"{base}/api/status", headers={"Authorization": f"Bearer {server.config.token}"})
    assert ok.status_code == 200 and ok.json()["video"]["lens"]["fov_deg"] == 180.0
    assert httpx.get(f"{base}/api/status?token={server.config.token}").status_code == 401  # never from a URL
    assert not server.runtime.sessions  # a refused request opened nothing


def test_the_page_and_three_js_are_served(server):
    r = httpx.get(f"{server.url}/", follow_redirects=True)
    assert r.status_code == 200 and "Enter VR" in r.text
    assert httpx.get(f"{server.url}/vendor/three/build/three.module.js").status_code == 200
    assert httpx.get(f"{server.url}/client/js/main.js").status_code == 200


def test_a_bad_answer_is_refused_and_the_session_dropped(server):
    h = {"Authorization": f"Bearer {server.config.token}"}
    sid = httpx.post(f"{server.url}/api/sessions", json={"name": "bad"}, headers=h).json()["id"]
    r = httpx.post(f"{server.url}/api/sessions/{sid}/answer", json={"sdp": "v=0 garbage", "type": "answer"}, headers=h)
    assert r.status_code == 400 and "bad answer" in r.json()["detail"]
    assert httpx.post(f"{server.url}/api/sessions/nope/answer", json={"sdp": "x"}, headers=h).status_code == 404
    assert sid not in server.runtime.sessions  # closed at once, not left to time out


def test_a_second_answer_is_refused_and_the_session_lives_on(server):
    async def body():
        c = await connected(server)
        async with httpx.AsyncClient() as http:
            r = await http.post(
                f"{server.url}/api/sessions/{c.session_id}/answer",
                json={"sdp": c.pc.localDescription.sdp, "type": "answer"},
                headers=c.headers,
            )
        alive = c.session_id in server.runtime.sessions
        await close_all(server, c)
        return r.status_code, alive

    status, alive = run(body())
    assert status == 409 and alive


# -- video --------------------------------------------------------------------------------


def test_stereo_video_arrives_decoded_with_frame_numbers(server):
    async def body():
        c = await connected(server)
        assert await until(lambda: len(c.frames) >= 20, 30), f"only {len(c.frames)} frames decoded"
        markers = [m for m, _ in c.frames]
        luma = c.last_luma
        sess = server.runtime.sessions[c.session_id]
        codec = sess.codec
        await close_all(server, c)
        return markers, luma, c.unreadable, c.decoded, codec

    markers, luma, unreadable, decoded, codec = run(body())
    assert codec == "video/H264"  # the default preference (what Quest decodes in hardware)
    # Frame numbers advance (a frame may be decoded twice when a late packet of it arrives).
    steps = [b - a for a, b in zip(markers, markers[1:])]
    assert sum(d < 0 for d in steps) <= 1 and markers[-1] > markers[0] + 10, markers
    assert unreadable <= 2 and decoded >= 20
    h, w = luma.shape
    assert (w, h) == (960, 480)
    for eye in (0, 1):  # each eye shows the lab: bright, textured, inside the lens circle
        centre = luma[h // 4 : 3 * h // 4, eye * h + h // 4 : eye * h + 3 * h // 4].astype(float)
        assert centre.mean() > 30 and centre.std() > 8
    corner = luma[:20, h - 30 : h - 10]  # top-right corner of the left eye: outside the lens
    assert corner.mean() < 30
    # Both eyes see the same scene from 6.3 cm apart: similar but not identical.
    left, right = luma[:, :h].astype(float), luma[:, h:].astype(float)
    assert 0.5 < np.corrcoef(left.ravel(), right.ravel())[0, 1] < 0.999


def test_vp8_is_negotiated_when_preferred():
    cfg = local_config(codec="vp8")
    with ServerThread(cfg) as srv:

        async def body():
            c = await connected(srv)
            ok = await until(lambda: len(c.frames) >= 5, 30)
            codec = srv.runtime.sessions[c.session_id].codec
            await close_all(srv, c)
            return ok, codec

        ok, codec = run(body())
    assert ok and codec == "video/VP8"


# -- control ------------------------------------------------------------------------------


def test_controller_motion_with_grip_moves_the_tool_by_the_same_amount(server):
    robot = server.runtime.robot

    async def body():
        c = await connected(server)
        assert await until(lambda: server.runtime.arbiter.holder == c.session_id, 5)
        start = robot.tool_position()
        await stream_hand(c, [HAND0] * 5, grip=0.0)  # the grip is seen released first
        # Press the grip where the hand is: nothing moves.
        await stream_hand(c, [HAND0] * 20)
        held = robot.tool_position()
        # Move 12 cm to the operator's right and 8 cm forward over a second, grip held.
        steps = np.linspace(0, 1, 60)[:, None]
        path = HAND0 + steps * np.array([0.12, 0.0, -0.08])
        await stream_hand(c, path)
        # Hold still until the arm has settled (longer on a busy machine, at most 5 s).
        end = robot.tool_position()
        for _ in range(30):
            await stream_hand(c, [path[-1]] * 10)
            end, before = robot.tool_position(), end
            if np.linalg.norm(end - before) < 0.0005:
                break
        # Release the grip and move the hand back: the arm stays.
        await stream_hand(c, [HAND0] * 30, grip=0.0)
        after_release = robot.tool_position()
        rejected = dict(server.runtime.control.rejected)
        await close_all(server, c)
        return start, held, end, after_release, rejected

    start, held, end, after_release, rejected = run(body())
    assert np.linalg.norm(held - start) < 0.005, "engaging the clutch must not move the arm"
    # WebXR +x (right) is the robot's -y; WebXR -z (forward) is +x. The robot faces +x.
    assert ROBOT_START[2] == 0.0
    expected = start + np.array([0.08, -0.12, 0.0])
    assert np.linalg.norm(end - expected) < 0.015, f"tool at {end}, expected {expected}"
    assert np.linalg.norm(after_release - end) < 0.005
    assert not any("not in control" in k for k in rejected)


def test_garbage_on_the_data_channels_is_counted_and_ignored(server):
    robot = server.runtime.robot

    async def body():
        c = await connected(server)
        assert await until(lambda: server.runtime.arbiter.holder == c.session_id, 5)
        bad_poses = [
            "not json",
            b"\xff\xfe",
            "[]",
            json.dumps({"type": "pose"}),
            json.dumps(
                {
                    "type": "pose",
                    "seq": 1,
                    "t": time.time() * 1e3,
                    "hands": {"right": {"p": [float("nan"), 0, 0], "q": [0, 0, 0, 1]}},
                }
            ).replace("NaN", "NaN"),
            json.dumps(
                {
                    "type": "pose",
                    "seq": 2,
                    "t": time.time() * 1e3,
                    "hands": {"right": {"p": [1e9, 0, 0], "q": [0, 0, 0, 1], "grip": 1}},
                }
            ),
            json.dumps(
                {
                    "type": "pose",
                    "seq": 3,
                    "t": time.time() * 1e3,
                    "hands": {"right": {"p": [0, 1, 0], "q": [0, 0, 0, 0], "grip": 1}},
                }
            ),
            "x" * 10000,
        ]
        for raw in bad_poses:
            c.send_raw_pose(raw)
        for raw in [
            "{}",
            "nonsense",
            json.dumps({"type": "launch_missiles"}),
            json.dumps({"type": "frames", "items": [["a", 1, 2]]}),
            "[" * 5000,
        ]:
            c.send_control(raw)
        sess = server.runtime.sessions[c.session_id]
        assert await until(lambda: sess.rejected.total >= 12, 5), dict(sess.rejected)
        rejected = sess.rejected.total
        # The link still works: a real grip-and-move still moves the arm.
        start = robot.tool_position()
        await stream_hand(c, [HAND0] * 5, grip=0.0)
        await stream_hand(c, [HAND0] * 10)
        await stream_hand(c, HAND0 + np.linspace(0, 1, 40)[:, None] * np.array([0.0, 0.08, 0.0]))
        # The hand held there until the arm has come (a busy machine's arm comes later), 5 s at most.
        for _ in range(50):
            await stream_hand(c, [HAND0 + [0, 0.08, 0]] * 6)
            if robot.tool_position()[2] - start[2] > 0.07:
                break
        moved = robot.tool_position() - start
        alive = c.pc.connectionState
        await close_all(server, c)
        return rejected, moved, alive

    rejected, moved, alive = run(body())
    assert rejected >= 12, f"only {rejected} bad messages counted"
    assert alive == "connected"
    assert moved[2] > 0.06  # WebXR +y is up for the robot too


def test_telemetry_goes_on_after_a_snapshot_fails(server, monkeypatch):
    rt = server.runtime
    real, calls = rt.telemetry, {"n": 0}

    def flaky(session=None):
        calls["n"] += 1
        if calls["n"] in (2, 3):
            raise RuntimeError("dictionary changed size during iteration")
        return real(session)

    monkeypatch.setattr(rt, "telemetry", flaky)

    async def body():
        c = await connected(server)
        assert await until(lambda: calls["n"] >= 6, 10.0)
        n = len(c.events_of("telemetry"))
        await close_all(server, c)
        return n

    assert run(body()) >= 3  # the page still hears after the failures


def test_losing_the_heartbeat_stops_the_base_and_holds_the_arm():
    with ServerThread(local_config(control=ControlSettings(max_frame_age=1.0))) as server:  # the 0.3 s heartbeat
        _losing_the_heartbeat(server)


def _losing_the_heartbeat(server):
    rt = server.runtime

    async def body():
        c = await connected(server)
        assert await until(lambda: rt.arbiter.holder == c.session_id, 5)
        forward = hand([-0.2, 1.2, -0.4], axes=(0, 0, 0, -1.0))  # left thumbstick pushed forward
        # Grip released and stick at neutral first: motion needs a fresh, deliberate input.
        await stream_hand(c, [HAND0] * 15, grip=0.0, left=hand([-0.2, 1.2, -0.4]))
        t0, i = time.monotonic(), 0
        while time.monotonic() - t0 < 8.0:
            driving = rt.control.base_source, rt.robot.state().base_velocity[0]
            if time.monotonic() - t0 > 1.0 and driving[0] == "thumbstick" and driving[1] > 0.3:
                break
            # A heartbeat late on a busy machine holds the robot, and the base then waits for the
            # stick at neutral: while the base is not driving, the stick goes back for a moment
            # every 1.5 s, as an operator's would.
            neutral = driving[0] != "thumbstick" and (time.monotonic() - t0) % 1.5 > 1.3
            left = hand([-0.2, 1.2, -0.4]) if neutral else forward
            c.send_pose(right=hand(HAND0 + [0, 0, -0.0005 * i], grip=1.0), left=left, head=HEAD)
            i += 1
            await asyncio.sleep(1 / 60)  # a headset sends at its frame rate: the server sees a real peer's pacing
        # The page freezes: no heartbeats, no poses, the transport still up.
        c.silent = True
        silent = time.monotonic()
        await until(lambda: not rt.control.live, 3.0, period=0.005)
        noticed = time.monotonic() - silent
        # The base's speed against the robot's own clock (a busy machine slows the sim's).
        first = rt.robot.state()
        trace = [(0.0, first.base_velocity[0])]
        while trace[-1][0] < 0.8 and time.monotonic() - silent < 10.0:
            await asyncio.sleep(0.005)  # sampling the base as it stops, in real time
            s = rt.robot.state()
            trace.append((s.time - first.time, s.base_velocity[0]))
        v_after = rt.robot.state().base_velocity.copy()
        # Held: the arm stays where it braked (a following arm drifts 3 cm/s with the hand).
        q_braked = rt.robot.state().arm_q.copy()
        await asyncio.sleep(0.5)  # half a second held: a following arm would drift
        drift = np.abs(rt.robot.state().arm_q - q_braked).max()
        lost = [e for e in rt.control.events if e["type"] == "operator_lost"]
        c.silent = False
        back = await until(lambda: rt.control.live, 3.0)
        await close_all(server, c)
        return driving, noticed, trace, v_after, drift, lost, back

    driving, noticed, trace, v_after, drift, lost, back = run(body())
    assert driving[0] == "thumbstick" and driving[1] > 0.3
    assert lost, f"the lost operator was not noticed in {noticed:.2f} s"
    # Timed from the last input the server heard: a loaded machine's backlog comes before it.
    silent_for = lost[0]["silent_for"]
    assert silent_for <= noticed + 0.05, f"{silent_for:.3f} s silent, but the page was silent only {noticed:.3f} s"
    assert 0.3 <= silent_for < 0.3 + 0.15, f"held after {silent_for:.3f} s of silence ({noticed:.3f} s from the page's)"
    # Braking at once, at the base's limit: not coasting on until the last command expires.
    accel, v0 = BaseLimits().linear_accel, trace[0][1]
    late = [(t, v) for t, v in trace if v > max(0.0, v0 - accel * (t - 0.1)) + 1e-6]
    assert not late, f"the base was still at {late[0][1]:.2f} m/s {late[0][0]:.2f} s (robot time) after the hold"
    assert np.allclose(v_after, 0.0, atol=1e-6), "the base must stop"
    assert drift < 0.003, f"the arm must hold where it braked (moved {drift:.4f} rad in 0.5 s)"
    assert lost and back


def test_a_second_client_watches_and_commands_only_after_taking_over(server):
    robot = server.runtime.robot

    async def body():
        first = await connected(server, name="first")
        second = await connected(server, name="second")
        arb = server.runtime.arbiter
        assert await until(lambda: len(arb.clients()) == 2, 5)
        holder_before = arb.holder
        start = robot.tool_position()
        await stream_hand(second, [HAND0] * 10)
        await stream_hand(second, HAND0 + np.linspace(0, 1, 30)[:, None] * np.array([0.1, 0, 0]))
        moved_by_watcher = np.linalg.norm(robot.tool_position() - start)
        refused = server.runtime.control.rejected["not in control"]
        second.send_control({"type": "take_control"})
        taken = await until(lambda: arb.holder == second.session_id, 3)
        told = await until(lambda: first.events_of("control_lost"), 3)
        start2 = robot.tool_position()
        await stream_hand(second, [HAND0] * 5, grip=0.0)
        await stream_hand(second, [HAND0] * 10)
        await stream_hand(second, HAND0 + np.linspace(0, 1, 40)[:, None] * np.array([0.1, 0, 0]))
        # The hand held there until the arm has come (a loaded machine's arm comes later).
        for _ in range(5 * 60):
            if np.linalg.norm(robot.tool_position() - start2) > 0.07:
                break
            await stream_hand(second, [HAND0 + [0.1, 0, 0]])
        moved_by_operator = np.linalg.norm(robot.tool_position() - start2)
        first_ignored = server.runtime.control.rejected["not in control"]
        first_session = server.runtime.sessions[first.session_id]
        first_sent = first_session.received["pose"]
        await stream_hand(first, [HAND0] * 5)
        # Every one of them that arrives is refused (a loaded machine delivers them late,
        # and the unreliable channel may give up on one).
        await until(lambda: first_session.received["pose"] - first_sent >= 5, 5)
        await asyncio.sleep(0.2)  # what was still on its way arrives
        first_arrived = first_session.received["pose"] - first_sent
        first_refused = (server.runtime.control.rejected["not in control"] - first_ignored, first_arrived)
        lost_event = first.events_of("control_lost")
        await close_all(server, first, second)
        return (
            holder_before == first.session_id,
            moved_by_watcher,
            refused,
            taken,
            told,
            moved_by_operator,
            first_refused,
            lost_event,
        )

    first_held, watcher, refused, taken, told, operator, first_refused, lost = run(body())
    assert first_held
    assert watcher < 0.003 and refused > 0
    assert taken and told and lost[0]["by"] == "second"
    assert operator > 0.07
    refused_by_server, arrived = first_refused
    assert arrived >= 3 and refused_by_server == arrived


def test_a_reconnecting_page_resumes_control_and_a_silent_one_is_closed():
    # Long enough that a live client, its heartbeats late on a loaded machine, is not taken for silent.
    cfg = local_config(session_timeout=3.0)
    with ServerThread(cfg) as srv:

        async def body():
            rt = srv.runtime
            first = await connected(srv, client_key="tab-1")
            watcher = await connected(srv, name="watcher", client_key="tab-2")
            held = rt.arbiter.holder == first.session_id
            # The page loses its link without a goodbye and comes back as a new session.
            first.silent = True
            again = await connected(srv, client_key="tab-1")
            resumed = await until(lambda: rt.arbiter.holder == again.session_id, 5)
            old_closed = await until(lambda: first.session_id not in rt.sessions, 5)
            # A page that goes silent for longer than the session timeout is closed.
            watcher.silent = True
            reaped = await until(lambda: watcher.session_id not in rt.sessions, 10)
            still_there = again.session_id in rt.sessions
            await first.close()
            await watcher.close()
            await close_all(srv, again)
            return held, resumed, old_closed, reaped, still_there

        held, resumed, old_closed, reaped, still_there = run(body())
    assert held and resumed and old_closed
    assert reaped and still_there


def test_a_client_closes_cleanly_while_its_dropped_peer_is_still_closing():
    """The client gives a silent peer up in a task of its own; a close in the middle of
    that (the server reaped the session meanwhile) must not fail on the cancelled task's
    half of aiortc's close."""
    with ServerThread(local_config(eye_size=240)) as srv:

        async def body():
            c = await connected(srv)
            closing = asyncio.ensure_future(c.pc.close())  # aiortc closing the peer already
            await asyncio.sleep(0)  # one turn of the loop: that close has begun (no time passes)
            c._drop("silent")  # the client's own drop then waits on that close ...
            await asyncio.sleep(0)  # one turn: the drop's task is waiting on it
            await c.close()  # ... and is cancelled by this one
            await closing
            return c.pc.connectionState

        assert run(body()) == "closed"


def test_the_foot_pedal_drives_the_base_and_unplugging_it_stops_the_base(tmp_path):
    from pedal.emulator import PedalEmulator, stance

    link = tmp_path / "pedal"
    lean = [0.0]  # standing at neutral until the operator is in control (the base moves only after that)
    emu = PedalEmulator(lambda t: stance(lean[0], 0.0), rate_hz=100, link=link).start()
    cfg = local_config(eye_size=240, inputs=[("pedal", {"port": str(link)})], state_dir=tmp_path)
    try:
        with ServerThread(cfg) as srv:
            rt = srv.runtime

            async def body():
                c = await connected(srv)
                for _ in range(15):
                    c.send_pose(right=hand(HAND0), left=hand([-0.2, 1.2, -0.4]), head=HEAD)
                    await asyncio.sleep(1 / 60)  # a headset's frame rate
                lean[0] = 1.0  # on the toes
                x0 = rt.robot.state().base_pose[0]
                # The pedal drives even though the left thumbstick says nothing.
                for _ in range(90):
                    c.send_pose(right=hand(HAND0), left=hand([-0.2, 1.2, -0.4]), head=HEAD)
                    await asyncio.sleep(1 / 60)  # a headset's frame rate
                source, v = rt.control.base_source, rt.robot.state().base_velocity[0]
                walked = rt.robot.state().base_pose[0] - x0
                emu.close()  # pull the pedal's cable mid-drive
                pulled, pulled_sim = time.monotonic(), rt.robot.state().time
                zeroed = await until(lambda: rt.control.base_velocity == (0.0, 0.0), 3.0, period=0.005)
                zeroed_after = time.monotonic() - pulled
                stopped = await until(lambda: abs(rt.robot.state().base_velocity[0]) < 1e-3, 3.0, period=0.005)
                took_sim = rt.robot.state().time - pulled_sim
                await close_all(srv, c)
                return source, v, walked, zeroed and zeroed_after, stopped, took_sim

            source, v, walked, zeroed_after, stopped, took_sim = run(body())
    finally:
        emu.close()
    assert source == "pedal" and v > 0.5 and walked > 0.3
    # The server commands zero once the pedal's frames are 0.2 s old (a late tick or two on
    # a busy machine) ...
    assert zeroed_after and zeroed_after < 0.2 + 0.6, f"zero velocity commanded after {zeroed_after} s"
    # ... and the base decelerates at its limit from ~1 m/s, in the robot's own time (a
    # machine too busy for real-time physics stretches only the wall-clock stop).
    assert stopped and took_sim < 0.2 + 1.0 / 1.5 + 0.3, f"stopped after {took_sim:.2f} s of robot time"

"""The robot on a remote link: relay-only through a real TURN server (coturn on
127.0.0.1), its uplink through an impaired link (delay, jitter, loss, a rate cap,
outages). Everything stays on loopback."""

import asyncio
import contextlib
import time

import numpy as np
import pytest
from aiortc import RTCPeerConnection
from helpers import grip_until_engaged, local_config, only_session, relaxed_control, until, wait_for

from teleop_benchmarks.bandwidth_drop import drop_cap, frame_gaps
from teleop_clients.browser_operator import BrowserOperator, available
from teleop_clients.python_client import TeleopClient, hand
from teleop_netlab.impaired_link import ImpairedLink
from teleop_netlab.profiles import profile
from teleop_netlab.turn_server import TurnServer
from teleop_server.config import VideoSettings
from teleop_server.serve import ServerThread
from teleop_webrtc import ice
from teleop_webrtc.patches import PATCHES

SECRET = "a-shared-secret-for-the-test-turn-server"
HEAD = {"p": [0.0, 1.6, 0.0], "q": [0.0, 0.0, 0.0, 1.0]}
HAND0 = np.array([0.2, 1.2, -0.4])


@pytest.fixture(scope="module")
def turn():
    with TurnServer(secret=SECRET) as server:
        yield server


def relay_settings(robot_turn: str, page_turn: str, secret: str = SECRET) -> ice.IceSettings:
    return ice.IceSettings(turn=(robot_turn,), secret=secret, relay_only=True, page_turn=(page_turn,))


@contextlib.contextmanager
def robot_on_a_link(turn: TurnServer, link, video: VideoSettings | None = None, **config):
    """The server as a robot whose uplink is `link`: it reaches TURN through the impaired
    relay; the operator reaches TURN directly."""
    with ImpairedLink(("127.0.0.1", turn.port), link, seed=3) as wan:
        settings = relay_settings(f"turn:127.0.0.1:{wan.port}?transport=udp", turn.url)
        cfg = local_config(ice=settings, **config)
        if video is not None:
            cfg.video = video
        with ServerThread(cfg) as srv:
            yield srv, wan


def candidate_types(sdp: str) -> set[str]:
    return {line.split(" typ ")[1].split()[0] for line in sdp.splitlines() if "a=candidate:" in line}


async def stream_hand(c: TeleopClient, seconds: float, start=HAND0, step=(0.0, 0.0, 0.0), grip=1.0, rate=60.0):
    n = int(seconds * rate)
    for k in range(n):
        c.send_pose(right=hand(start + np.asarray(step) * k / max(1, n - 1), grip=grip), head=HEAD)
        await asyncio.sleep(1.0 / rate)  # a headset sends at its frame rate: the server sees a real peer's pacing


def gaps(frames, since: float, until: float) -> list[float]:
    """The gaps between a client's frames (number, time shown) from `since` to `until`."""
    return frame_gaps([when for _, when in frames], since, until)


# -- credentials ------------------------------------------------------------------------


@pytest.mark.parametrize("secret, opens", [(SECRET, True), ("not-the-secret", False)])
def test_short_lived_credentials_from_the_shared_secret_are_what_coturn_accepts(turn, secret, opens):
    """Two peers relay-only through coturn with credentials derived from a secret: the
    right secret relays a data channel; a wrong one gets no relay at all."""
    PATCHES.cap_dtls()

    async def main():
        settings = relay_settings(turn.url, turn.url, secret)
        a = RTCPeerConnection(ice.aiortc_configuration(settings, "robot"))
        b = RTCPeerConnection(ice.client_configuration(ice.browser_configuration(settings, "page")))
        channel = a.createDataChannel("x")
        opened = asyncio.Event()
        channel.on("open", opened.set)
        try:
            await a.setLocalDescription(await a.createOffer())
            types = candidate_types(a.localDescription.sdp)
            await b.setRemoteDescription(a.localDescription)
            await b.setLocalDescription(await b.createAnswer())
            await a.setRemoteDescription(b.localDescription)
            with contextlib.suppress(asyncio.TimeoutError):
                await asyncio.wait_for(opened.wait(), 10 if opens else 3)
            return types, opened.is_set()
        finally:
            await a.close()
            await b.close()

    types, did_open = asyncio.run(main())
    assert did_open == opens
    assert types == ({"relay"} if opens else set())  # relay-only: never a host address


def test_ice_settings_refuse_what_cannot_work(tmp_path):
    with pytest.raises(ice.IceConfigError, match="needs a username"):
        ice.IceSettings(turn=("turn:example.org:3478",))
    with pytest.raises(ice.IceConfigError, match="relay-only needs a TURN"):
        ice.IceSettings(relay_only=True)
    with pytest.raises(ice.IceConfigError, match="not an ICE server URL"):
        ice.IceSettings(stun=("example.org:3478",))
    path = tmp_path / "ice.toml"
    path.write_text('turn = "turn:example.org:3478"\nusername = "robot"\ncredential = "pw"\nrelay_only = true\n')
    path.chmod(0o644)
    with pytest.raises(ice.IceConfigError, match="owner only"):
        ice.settings_from(path, env={})
    path.chmod(0o600)
    s = ice.settings_from(path, env={}, stun=["stun:example.org:3478"])
    assert s.relay_only and s.turn == ("turn:example.org:3478",) and s.stun == ("stun:example.org:3478",)
    assert "pw" not in s.describe() and "relay only" in s.describe()
    from_env = ice.settings_from(None, env={"TELEOP_TURN_SECRET": "x"}, turn=["turn:h:1"])
    user, password = from_env.credentials("page", now=1000.0)
    assert (
        user == f"{1000 + ice.DEFAULT_TTL}:page"
        and password == ice.turn_rest_credentials("x", "page", ice.DEFAULT_TTL, 1000.0)[1]
    )


# -- the stream and the controls over each link ---------------------------------------------


@pytest.mark.parametrize("link", ["lan", "good-4g", "poor-4g"])
def test_video_and_control_work_relay_only_through_turn_on_each_link(turn, link):
    """The Python client relay-only through coturn, the robot's uplink impaired: video
    arrives, the arm follows a fresh grip, and nothing is held that should not be."""
    p = profile(link)

    async def main(srv, wan):
        c = TeleopClient(srv.url, srv.config.token)
        await c.connect(timeout=30)
        try:
            session = next(iter(srv.runtime.sessions.values()))
            assert candidate_types(session.pc.localDescription.sdp) == {"relay"}
            assert candidate_types(c.pc.localDescription.sdp) == {"relay"}
            assert await until(lambda: len(c.frames) >= 10, 20), f"{len(c.frames)} frames"
            rt = srv.runtime
            tool0 = rt.robot.tool_position().copy()
            await stream_hand(c, 0.5, grip=0.0)  # released first: a fresh press follows
            t0, sent0 = time.time(), session.track.sent
            await stream_hand(c, 3.0, step=(0.0, 0.08, 0.0))  # 8 cm up, slowly
            await stream_hand(c, 1.0, start=HAND0 + (0.0, 0.08, 0.0))
            moved = rt.robot.tool_position() - tool0
            lost = [e for e in rt.control.events if e["type"] == "operator_lost" and e["time"] > t0]
            # Frames shown against frames the robot sent meanwhile: what the link delivers, not
            # how fast a busy machine renders (the frames on their way at the end are allowed for).
            seconds, sent = time.time() - t0, session.track.sent - sent0
            shown = len([f for f in c.frames if f[1] >= t0])
            buffer = c.video_buffer()
            print(
                f"{link}: {shown} of {sent} frames shown in {seconds:.1f} s; holes given up "
                f"{getattr(buffer, 'given_up', None)}, frames dropped for a keyframe "
                f"{getattr(buffer, 'dropped_for_keyframe', None)}, unreadable {c.unreadable}; "
                f"link {dict(session.link)}"
            )
            return moved, lost, (shown / seconds, shown, sent), dict(session.link)
        finally:
            await c.close()

    with robot_on_a_link(turn, link) as (srv, wan):
        moved, lost, fps, link_figures = asyncio.run(main(srv, wan))
        summary = wan.summary()
    assert moved[2] > 0.04, f"the tool rose {moved[2] * 100:.1f} cm for 8 cm of hand"
    assert lost == [], f"false holds on {link}: {lost}"
    frames_per_s, shown, sent = fps
    assert sent > 0 and shown >= 0.6 * sent - 3, f"{shown} of {sent} frames sent shown on {link}"
    assert frames_per_s > 2, f"{frames_per_s:.1f} frames a second on {link} ({sent} sent in the same time)"
    assert summary["up"]["delivered"] > 100 and summary["down"]["delivered"] > 100  # it did cross the link
    if p.up.loss:
        assert summary["up"]["lost"] > 0  # and the link did drop some
    if link != "lan":
        rtt = link_figures["rtt_ms"]
        assert rtt is not None and rtt > 0.8 * (p.up.delay_ms + p.down.delay_ms), link_figures


def test_in_an_outage_the_robot_holds_and_moves_again_only_on_a_fresh_grip(turn):
    timeout = 0.5
    control = relaxed_control(heartbeat_timeout=timeout)

    async def main(srv, wan):
        rt = srv.runtime
        c = TeleopClient(srv.url, srv.config.token)
        await c.connect(timeout=30)
        try:
            await stream_hand(c, 0.5, grip=0.0)
            await stream_hand(c, 1.0)
            assert rt.control.engaged and rt.control.live
            outage_at = time.time()
            wan.outage(2.0)
            await stream_hand(c, 2.0)  # the hand keeps gripping through the outage
            lost = [e for e in rt.control.events if e["type"] == "operator_lost" and e["time"] >= outage_at]
            held_during = not rt.control.engaged
            tool_at_hold = rt.robot.tool_position().copy()
            # Back: the same held grip moves nothing ...
            await stream_hand(c, 1.5, step=(0.0, 0.05, 0.0))
            back = rt.control.live
            stayed = np.linalg.norm(rt.robot.tool_position() - tool_at_hold)
            engaged_on_old_grip = rt.control.engaged
            # ... a fresh grip does.
            await stream_hand(c, 0.4, start=HAND0 + (0, 0.05, 0), grip=0.0)
            await stream_hand(c, 1.0, start=HAND0 + (0, 0.05, 0))
            return lost, held_during, back, stayed, engaged_on_old_grip, rt.control.engaged, outage_at
        finally:
            await c.close()

    with robot_on_a_link(turn, "good-4g", control=control) as (srv, wan):
        lost, held, back, stayed, old_grip, fresh_grip, outage_at = asyncio.run(main(srv, wan))
    assert lost, "the outage was not noticed"
    # Within the outage: the heartbeat timeout, plus the scheduling slack of a loaded
    # 2-core machine (its control and network threads run up to a few hundred ms late).
    noticed = lost[0]["time"] - outage_at
    assert noticed < timeout + 1.0, f"the hold came {noticed * 1e3:.0f} ms into the outage"
    assert held, "the arm still followed during the outage"
    assert back and not old_grip and stayed < 0.01
    assert fresh_grip


def came_under(session, cap: float, since: float, seconds: float = 8.0) -> float | None:
    """When the session's target first came under `cap`, watched for `seconds` from
    `since` (the whole time, so that what follows the drop is seen to its end)."""
    under_at = None
    while time.time() - since < seconds:
        if under_at is None and session.rate.target <= cap:
            under_at = time.time()
        time.sleep(0.05)  # sampling the encoder's target as the link slows
    return under_at


def check_the_drop(who, before, cap, drop_at, under_at, steady, shown, after, summary) -> None:
    """What a drop must do for any receiver: the target under the cap within 3 s, the
    freeze under 0.5 s beyond the machine's own lateness (how much the longest gap
    between frames in the steady seconds before the drop exceeds their usual one, the
    median: a loaded machine's stalls, which come as well after the drop; a picture that
    stops coming is one long gap), and the feedback saying the link had slowed. The freeze is the drop's:
    the longest gap between the frames `shown` (their times) from the drop to half a
    second past the last packet its queue dropped (a second at least), so a gap a loaded
    machine makes seconds later on a link long settled is not laid at the drop's door."""
    assert before["sent_kbps"] > 500, f"too little was sent to test a cap: {before}"
    assert under_at is not None and under_at - drop_at < 3.0, (cap, before, after)
    window_end = max(drop_at + 1.0, summary["up"]["last_overflow_at"] + 0.5)
    after_gaps = frame_gaps(shown, drop_at, window_end)
    longest, usual = max(after_gaps), max(steady)
    own = max(0.0, usual - float(np.median(steady)))  # the machine's own stall, seen before the drop
    print(
        f"{who}: cap {cap / 1e6:.2f} Mbit/s, target under it after {under_at - drop_at:.2f} s; longest gap "
        f"{longest * 1e3:.0f} ms after the drop, {usual * 1e3:.0f} ms before; {len(after_gaps) - 1} frames shown "
        f"in the {window_end - drop_at:.1f} s after it; uplink {summary['up']}"
    )
    assert longest < 0.5 + own, (
        f"longest freeze {longest * 1e3:.0f} ms after the drop, {usual * 1e3:.0f} ms before "
        f"(the usual gap {float(np.median(steady)) * 1e3:.0f} ms)"
    )
    assert after["capacity_cuts"] >= 1, after


def test_a_bandwidth_drop_brings_the_encoder_under_the_cap_without_a_long_freeze(turn):
    """The robot's uplink falls from 8 Mbit/s to 2 while the encoder sends a grainy
    picture at up to 4 Mbit/s: its target comes under the cap within 3 s, and the
    picture freezes for less than 500 ms: the longest gap between shown frames after
    the drop (the gaps to the first and from the last frame included) is under 0.5 s
    more than the machine's own stalls (the steady seconds' longest gap beyond their
    usual one). The sender reads the drop from the client's
    transport-wide feedback within the first frame after it (the target under the cap
    after 0.10 to 0.22 s seen) and pauses until the queue is short, before it
    overflows. Seen: the longest gap 0.17 to 0.25 s idle and beside a busy loop; 0.58
    and 0.63 s without the feedback (the queue overflowed, the NACK came a queue's
    length later), 1.15 to 1.59 s before the sender answered the overflow at all.
    A busy machine encodes fewer frames, and how many changes with what else runs: the
    cap is 40 % of what is being sent, so that it bites (a queue builds behind it) even
    when the machine sends less after the drop than before."""
    # 15 frames a second: what this machine renders beside the suite, and what the
    # encoder's rate control budgets each frame for.
    video = VideoSettings(eye_size=480, fps=15, bitrate_start=4_000_000, bitrate_min=300_000, bitrate_max=4_000_000)
    camera = {"eye_size": 480, "fps": 15, "grain": 64}

    async def main(srv, wan):
        c = TeleopClient(srv.url, srv.config.token)
        await c.connect(timeout=30)
        try:
            session = next(iter(srv.runtime.sessions.values()))
            assert await until(lambda: (session.link or {}).get("adaptive"), 10)
            await asyncio.sleep(3.0)  # three seconds of a steady link before it changes: the figure before
            before = dict(session.link)
            steady = gaps(c.frames, time.time() - 2.5, time.time())
            cap = drop_cap(before["sent_kbps"] * 1e3, video.bitrate_min)
            drop_at = time.time()
            wan.set_link(profile("lan").capped(cap))
            under_at = await asyncio.to_thread(came_under, session, cap, drop_at)
            after = [when for _, when in c.frames if drop_at <= when]
            return before, cap, under_at, drop_at, steady, after, dict(session.link), wan.summary()
        finally:
            await c.close()

    # A clean link but for its cap, so what moves the encoder is the cap alone.
    eight = profile("lan").capped(8e6)
    with robot_on_a_link(turn, eight, video=video, camera="test-pattern", camera_options=camera) as (srv, wan):
        before, cap, under_at, drop_at, steady, shown, after, summary = asyncio.run(main(srv, wan))
    check_the_drop("Python client", before, cap, drop_at, under_at, steady, shown, after, summary)
    # The cap did bite: a queue built up behind it (the feedback cuts the rate before
    # the queue overflows; where it does not, loss does after).
    assert summary["up"]["max_backlog_ms"] > 50 or summary["up"]["overflowed"] > 0, (summary, cap, before, after)
    if summary["up"]["overflowed"] > 0:  # it overflowed: the encoder paused while it drained
        assert after["drains"] >= 1, after


def test_a_bandwidth_drop_freezes_the_headset_pages_picture_less_than_half_a_second(turn, tmp_path):
    """The same drop with Chromium as the receiver: it sends transport-wide feedback
    (and no REMB) once it is negotiated, and the sender reads the squeeze from it. The
    picture the page presents (the times it reports for each frame) freezes for less
    than 500 ms more than the machine's own stalls (the steady seconds' longest gap
    beyond their usual one).
    Seen: the target under the cap after 0.10 to 0.20 s, the longest gap 0.25 to 0.45 s
    (12 runs; the queue overflowing by up to 23 packets: Chromium's feedback comes less
    often than the Python client's); with REMB alone, 0.66 and 0.71 s, and 0.52 and
    0.62 s."""
    assert available() is None, available()
    video = VideoSettings(eye_size=480, fps=15, bitrate_start=4_000_000, bitrate_min=300_000, bitrate_max=4_000_000)
    camera = {"eye_size": 480, "fps": 15, "grain": 64}
    eight = profile("lan").capped(8e6)
    with (
        robot_on_a_link(turn, eight, video=video, camera="test-pattern", camera_options=camera) as (srv, wan),
        BrowserOperator(log_path=tmp_path / "browser.log") as b,
    ):
        b.open(url=f"{srv.url}/?token={srv.config.token}")
        b.wait_video(frames=15)
        session = only_session(srv.runtime)
        assert "transport-wide-cc" in session.pc.remoteDescription.sdp
        assert wait_for(lambda: (session.link or {}).get("adaptive"), 10)
        time.sleep(3.0)  # three seconds of a steady link before it changes: the figure before
        before = dict(session.link)
        presented = lambda since, until: [row[5] for row in list(session.frame_latency) if since <= row[5] <= until]  # noqa: E731
        now = time.time()
        steady = frame_gaps(presented(now - 2.5, now), now - 2.5, now)
        cap = drop_cap(before["sent_kbps"] * 1e3, video.bitrate_min)
        drop_at = time.time()
        wan.set_link(profile("lan").capped(cap))
        under_at = came_under(session, cap, drop_at)
        time.sleep(1.0)  # the page reports its frames in batches
        after_at = drop_at + 8.0
        shown = presented(drop_at, after_at)
        after, summary = dict(session.link), wan.summary()
    check_the_drop("Chromium", before, cap, drop_at, under_at, steady, shown, after, summary)


def test_the_headset_page_connects_relay_only_through_turn_and_shows_the_link(turn, tmp_path):
    """Chromium with the page, told by the server to use TURN only: its candidates are
    relays, the video plays over the poor link, the HUD shows what the link does, and
    the emulated headset's grip moves the arm through it."""
    assert available() is None, available()
    with robot_on_a_link(turn, "poor-4g") as (srv, wan), BrowserOperator(log_path=tmp_path / "browser.log") as b:
        b.open(url=f"{srv.url}/?token={srv.config.token}")
        s = b.wait_video(frames=15)
        assert s["link"] == "connected"
        session = only_session(srv.runtime)
        assert candidate_types(session.pc.localDescription.sdp) == {"relay"}
        assert candidate_types(session.pc.remoteDescription.sdp) == {"relay"}  # the page's own
        # Chromium sends transport-wide feedback for the video, and every one is read.
        assert "transport-wide-cc" in session.pc.remoteDescription.sdp
        assert wait_for(lambda: session.delivery.feedbacks > 20, 10), session.delivery.feedbacks
        assert session.delivery.malformed == 0
        assert wait_for(lambda: (b.state()["stats"].get("inbound") or {}).get("candidate") == "relay", 10)
        quality = lambda: b.eval(expr="document.getElementById('hud-quality').textContent")["value"]  # noqa: E731
        assert wait_for(lambda: "Mb/s" in quality() and "rtt" in quality(), 15), quality()
        # It did cross the link (counted as it goes: a busy machine sends fewer frames).
        assert wait_for(lambda: wan.summary()["up"]["delivered"] > 200, 15), wan.summary()["up"]
        # The arm, in the headset, over the same link: a fresh grip and a 10 cm move up.
        b.enter_vr()
        robot, control = srv.runtime.robot, srv.runtime.control
        # A picture frozen past the frame-age hold pauses the arm until the next grip (Chromium's
        # stream over poor 4G freezes for seconds now and then): the operator grips again, and so
        # does this test, at most three times.
        tries = 0
        while tries < 3:
            tries += 1
            b.controller(hand="right", position=HAND0.tolist(), quaternion=[0, 0, 0, 1], buttons={"squeeze": 0})
            b.sleep(ms=500)
            start, pauses = robot.tool_position(), control.pauses
            grip_until_engaged(b, srv)
            b.move(hand="right", to=(HAND0 + [0.0, 0.10, 0.0]).tolist(), seconds=2.0)
            moved = wait_for(lambda z0=start[2]: robot.tool_position()[2] - z0 > 0.05, 8)
            if moved or control.pauses == pauses:
                break
        paused = f"{control.pauses - pauses} pauses"
        assert moved, (robot.tool_position() - start, paused, control.hold_reason, f"{tries} tries")


def test_teleop_serve_takes_turn_from_flags_and_the_environment_and_says_so(monkeypatch):
    import argparse

    from teleop_server import serve_cli
    from teleop_server.serve import banner

    parser = argparse.ArgumentParser()
    serve_cli.add_parser(parser.add_subparsers(dest="cmd"))
    argv = ["serve", "--http", "--turn", "turn:turn.example.org:3478?transport=udp", "--relay-only"]
    monkeypatch.delenv("TELEOP_TURN_CREDENTIAL", raising=False)
    monkeypatch.delenv("TELEOP_TURN_SECRET", raising=False)
    with pytest.raises(SystemExit, match="needs a username and credential"):
        serve_cli.config_from_args(parser.parse_args(argv))
    monkeypatch.setenv("TELEOP_TURN_SECRET", "from-the-environment")
    cfg = serve_cli.config_from_args(parser.parse_args(argv))
    assert cfg.ice.relay_only and cfg.ice.secret == "from-the-environment"
    cfg.token, cfg.supervisor_token, cfg.sgraph_token = "t", "s", "g"
    text = banner(cfg)
    assert "TURN turn:turn.example.org:3478?transport=udp (shared secret); relay only" in text
    assert "from-the-environment" not in text
    page = ice.browser_configuration(cfg.ice, "officer")
    assert page["iceTransportPolicy"] == "relay" and page["iceServers"][0]["username"].endswith(":officer")
    assert cfg.video.transport_feedback and "transport-wide feedback on" in text
    off = serve_cli.config_from_args(parser.parse_args([*argv, "--transport-feedback", "off"]))
    off.token, off.supervisor_token, off.sgraph_token = "t", "s", "g"
    assert not off.video.transport_feedback and "transport-wide feedback off" in banner(off)


def test_the_reliable_control_channel_does_not_hold_up_the_poses_on_a_lossy_link(turn):
    """On poor 4G (3 % loss) a lost message on the reliable channel waits for its
    retransmission and holds the association's window meanwhile. So heartbeats and
    frame reports, frequent and replaced by the next, go unreliably beside the poses;
    the reliable channel carries pings and commands only, and the poses arrive on time
    while it does. A command sent on the unreliable channel is refused; a stop is obeyed."""

    async def main(srv):
        c = TeleopClient(srv.url, srv.config.token)
        await c.connect(timeout=30)
        try:
            session = next(iter(srv.runtime.sessions.values()))
            await stream_hand(c, 1.0, grip=0.0)
            session.pose_oneway.clear()
            t0 = time.time()
            for k in range(int(8 * 60)):  # 8 s: poses at 60 Hz; pings and a command twice a second
                c.send_pose(right=hand(HAND0, grip=0.0), head=HEAD)
                if k % 30 == 0:
                    c.send_control({"type": "ping", "id": k, "t": time.time() * 1e3})
                    c.send_control({"type": "hello", "t": time.time() * 1e3})
                await asyncio.sleep(1 / 60)  # a headset sends at its frame rate: the server sees a real peer's pacing
            lost = [e for e in srv.runtime.control.events if e["type"] == "operator_lost" and e["time"] > t0]
            holder = srv.runtime.arbiter.holder
            # A command on the wrong channel, sent again until one gets through this lossy link.
            wrong = lambda: any("belongs on the control channel" in k for k in session.rejected)  # noqa: E731
            for _ in range(20):
                c.send_unreliable({"type": "release_control"})
                if await until(wrong, 0.5):
                    break
            kept = srv.runtime.arbiter.holder == holder
            # A stop on that channel is obeyed all the same.
            for _ in range(20):
                c.send_unreliable({"type": "estop"})
                if await until(lambda: srv.runtime.estops.engaged, 0.5):
                    break
            return list(session.pose_oneway), dict(session.received), lost, dict(session.rejected), kept
        finally:
            await c.close()

    with robot_on_a_link(turn, "poor-4g") as (srv, wan):
        oneway, received, lost, rejected, kept = asyncio.run(main(srv))
        summary = wan.summary()
        estopped = srv.runtime.estops.engaged
    assert summary["down"]["lost"] > 0  # the link did lose some of what the client sent
    assert received["heartbeat"] > 50 and received["hello"] >= 10 and len(oneway) > 400
    # One way is 75 ms and up to 30 ms of jitter on this link; poses held behind the
    # reliable channel's retransmissions wait seconds (seen: 4 kB commands at 30 Hz on
    # this link held them 3 s at the median). A loaded machine adds a few hundred ms at
    # the median and, in its stalls, seconds to the tail (p95 1.0 to 2.5 s seen in the
    # suite, 0.2 s at the median, each passing alone): the median tells the two apart.
    p50, p95 = (float(v) for v in np.percentile(oneway, [50, 95]))
    backlog = summary["up"]["max_backlog_ms"]
    assert p50 < 500, f"pose one-way p50 {p50:.0f}, p95 {p95:.0f} ms (uplink queue {backlog:.0f} ms)"
    assert lost == []
    assert kept and any("release_control belongs on the control channel" in k for k in rejected), rejected
    assert estopped, "a stop must be obeyed whichever channel brought it"


def test_the_python_client_notices_a_dead_relay_and_reconnects_as_the_page_does(turn):
    """A relay gone dead leaves aiortc's peer "connected" for many seconds; the client
    gives it up when neither video nor a message has come for its timeout, and comes
    back as the same operator once the relay carries again."""
    link_timeout = 1.5

    async def main(srv, wan):
        rt = srv.runtime
        c = TeleopClient(srv.url, srv.config.token, client_key="tab-1", link_timeout=link_timeout, reconnect=True)
        await c.connect(timeout=30)
        try:
            first = c.session_id
            held = await until(lambda: rt.arbiter.holder == first, 10)
            dead_at = time.time()
            wan.outage(8.0)
            noticed = await until(lambda: c.drops, link_timeout + 5)
            back = await until(lambda: c.reconnected.is_set(), 40)
            resumed = await until(lambda: rt.arbiter.holder == c.session_id, 10)
            return held, noticed, back, resumed, dead_at, list(c.drops), first, c.session_id
        finally:
            await c.close()

    with robot_on_a_link(turn, "good-4g") as (srv, wan):
        held, noticed, back, resumed, dead_at, drops, first, again = asyncio.run(main(srv, wan))
    assert held and noticed, "the dead relay was not noticed"
    when, why, peer_state = drops[0]
    print(f"\ndropped {when - dead_at:.1f} s into the outage ({why}); the peer said {peer_state!r}")
    assert "no video and no message" in why and peer_state == "connected"
    assert when - dead_at < link_timeout + 2.0
    assert back and resumed and again != first


def test_the_pose_link_goes_relay_only_through_turn_too(turn):
    """With `--control-process --pose-link` on a relay-only server, the hand samples' own
    peer takes TURN as the session's does (the link's candidates and the client's relay
    only), and the arm follows the samples it brings."""

    async def main(srv):
        c = TeleopClient(srv.url, srv.config.token)
        await c.connect(timeout=30)
        try:
            assert c.link_pc is not None, "no pose link opened"
            types = (candidate_types(c.link_pc.localDescription.sdp), candidate_types(c.link_pc.remoteDescription.sdp))
            session = next(iter(srv.runtime.sessions.values()))
            rt = srv.runtime
            tool0 = rt.robot.tool_position().copy()
            await stream_hand(c, 0.5, grip=0.0)  # released first: a fresh press follows
            await stream_hand(c, 2.0, step=(0.0, 0.08, 0.0))  # 8 cm up
            await stream_hand(c, 1.0, start=HAND0 + (0.0, 0.08, 0.0))
            return types, rt.robot.tool_position() - tool0, session.received["linked"]
        finally:
            await c.close()

    control = relaxed_control()
    control.process, control.pose_link = True, True
    with robot_on_a_link(turn, "lan", camera="test-pattern", eye_size=240, control=control) as (srv, wan):
        types, moved, linked = asyncio.run(main(srv))
    assert types == ({"relay"}, {"relay"}), types
    assert linked > 100, linked
    assert moved[2] > 0.06, f"the tool rose {moved[2] * 100:.1f} cm for 8 cm of hand"

"""The safety promises of docs/safety.md, tried against the running server: the e-stop,
motion only on a fresh and deliberate input, the external S-graph system's rights, a
server no client can starve, failures that are noticed, hostile input, credentials."""

import asyncio
import json
import logging
import threading
import time

import httpx
import numpy as np
import pytest
from helpers import local_config, until, wait_for

from teleop_clients.python_client import TeleopClient, hand
from teleop_server.serve import ServerThread

HEAD = {"p": [0.0, 1.6, 0.0], "q": [0.0, 0.0, 0.0, 1.0]}
HAND0 = np.array([0.2, 1.2, -0.4])
LEFT = [-0.2, 1.2, -0.4]
FORWARD = (0, 0, 0, -1.0)  # the left thumbstick pushed forward
NEUTRAL = (0, 0, 0, 0.0)


def run(coro):
    return asyncio.run(coro)


def auth(token: str) -> dict:
    return {"Authorization": f"Bearer {token}"}


async def connect(srv, **kw) -> TeleopClient:
    c = TeleopClient(srv.url, srv.config.token, **kw)
    await c.connect()
    return c


async def send_for(c: TeleopClient, seconds: float, grip=0.0, stick=NEUTRAL, rate=60.0, trigger=0.0):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        c.send_pose(right=hand(HAND0, grip=grip, trigger=trigger), left=hand(LEFT, axes=stick), head=HEAD)
        await asyncio.sleep(1 / rate)  # a headset sends at its frame rate: the server sees a real peer's pacing


def base_speed(rt) -> float:
    return float(np.abs(rt.robot.state().base_velocity).max())


# -- the e-stop ------------------------------------------------------------------------


def test_a_watchers_stop_holds_without_autonomy_until_that_page_resets_and_nothing_resumes_by_itself():
    with ServerThread(local_config(eye_size=240)) as srv:
        rt = srv.runtime
        assert rt.authority is None  # --autonomy none: the stop must hold all the same

        async def body():
            op = await connect(srv, name="officer")
            watcher = await connect(srv, name="watcher", control=False)
            assert await until(lambda: rt.arbiter.holder == op.session_id, 5)
            await send_for(op, 0.3)  # the stick seen at neutral, then pushed
            await send_for(op, 1.0, stick=FORWARD)
            driving = base_speed(rt)
            t_stop = time.monotonic()
            watcher.send_control({"type": "estop"})
            assert await until(lambda: rt.control.estopped, 2, period=0.001)
            latched_after = time.monotonic() - t_stop
            # The operator keeps the stick forward: the base brakes to rest and stays there.
            await send_for(op, 1.5, stick=FORWARD)
            stopped = base_speed(rt)
            op.send_control({"type": "take_control"})
            op.send_control({"type": "reset", "confirm": "reset"})  # not the operator's stop
            watcher.send_control({"type": "reset", "confirm": "nope"})  # not a deliberate reset
            await until(lambda: len(op.events_of("error")) >= 2 and watcher.events_of("error"), 3)
            still = rt.control.estopped
            watcher.send_control({"type": "reset", "confirm": "reset"})
            assert await until(lambda: not rt.control.estopped, 3)
            # Reset: the stick is still forward and the grip still held, and nothing moves.
            await send_for(op, 1.0, stick=FORWARD, grip=1.0)
            after_reset = base_speed(rt), rt.control.engaged, rt.control.base_waiting
            await send_for(op, 0.3, grip=0.0)  # neutral and released once, then deliberate again
            await send_for(op, 1.0, stick=FORWARD, grip=1.0)
            resumed = base_speed(rt), rt.control.engaged
            errors = [e["message"] for e in op.events_of("error")] + [e["message"] for e in watcher.events_of("error")]
            for c in (op, watcher):
                await c.close()
            return driving, latched_after, stopped, still, errors, after_reset, resumed

        driving, latched_after, stopped, still, errors, after_reset, resumed = run(body())
    assert driving > 0.3
    assert latched_after < 0.5  # one message on the reliable channel, handled on arrival
    assert stopped < 1e-3 and still
    assert any("e-stopped" in e for e in errors)
    assert any("only the one who pressed STOP" in e and "watcher" in e for e in errors)
    assert any("confirmation" in e for e in errors)
    assert after_reset[0] < 1e-3 and not after_reset[1] and after_reset[2] == "thumbstick"
    assert resumed[0] > 0.3 and resumed[1]


def test_the_api_stop_is_latched_for_its_credential_and_a_supervisor_resets_any_stop():
    with ServerThread(local_config(eye_size=240)) as srv:
        rt, url, cfg = srv.runtime, srv.url, srv.config

        async def body():
            page = await connect(srv, name="officer")
            page.send_control({"type": "estop"})
            assert await until(lambda: rt.estops.engaged, 3)
            async with httpx.AsyncClient() as http:
                out = {"stop": (await http.post(f"{url}/api/stop", headers=auth(cfg.token))).status_code}
                # The operator's API credential may not clear the page's stop, nor its own without confirming.
                out["unconfirmed"] = (await http.post(f"{url}/api/reset", json={}, headers=auth(cfg.token))).status_code
                out["own"] = (
                    await http.post(f"{url}/api/reset", json={"confirm": "reset"}, headers=auth(cfg.token))
                ).status_code
                out["still"] = rt.estops.engaged  # the page's stop remains
                out["sgraph_reset"] = (
                    await http.post(f"{url}/api/reset", json={"confirm": "reset"}, headers=auth(cfg.sgraph_token))
                ).status_code
                out["wrong_token"] = (
                    await http.post(f"{url}/api/reset", json={"confirm": "reset"}, headers=auth("wrong"))
                ).status_code
                out["supervisor"] = (
                    await http.post(f"{url}/api/reset", json={"confirm": "reset"}, headers=auth(cfg.supervisor_token))
                ).status_code
            out["cleared"] = not rt.estops.engaged
            await page.close()
            return out

        out = run(body())
    assert out == {
        "stop": 204,
        "unconfirmed": 422,
        "own": 204,
        "still": True,
        "sgraph_reset": 403,
        "wrong_token": 401,
        "supervisor": 204,
        "cleared": True,
    }


def test_a_new_holder_is_not_live_before_its_first_heartbeat():
    with ServerThread(local_config(eye_size=240)) as srv:
        rt = srv.runtime
        rt.control.set_holder("nobody-yet")
        assert wait_for(lambda: rt.control.hold_reason == "operator link lost", 5)
        assert not rt.control.live and rt.control.hold_reason == "operator link lost"
        rt.control.set_holder(None)


# -- the external S-graph system ---------------------------------------------------------


def test_the_external_s_graph_system_has_an_autonomys_rights_only(tmp_path):
    cfg = local_config(eye_size=240, autonomy="external", timeline=tmp_path / "timeline.jsonl")
    with ServerThread(cfg) as srv:
        url, h = srv.url, srv.runtime.authority.handover
        ext = auth(cfg.sgraph_token)
        post = lambda body, headers=ext: httpx.post(f"{url}/api/authority/events", json=body, headers=headers)
        out = {
            "operator_token": post({"event": "request_teleop"}, auth(cfg.token)).status_code,
            **{ev: post({"event": ev}).status_code for ev in ("reset", "take_over", "accept", "operator_lost")},
            "forged_source": post({"event": "arrived_home", "source": "operator officer"}).status_code,
        }
        h.event("operator_lost", "test: the operator's link drops")
        out["start_during_loss"] = post({"event": "start_autonomy", "args": {"level": 1}}).json()["accepted"]
        h.event("operator_back", "test: back")
        started = post({"event": "start_autonomy", "args": {"level": 1}}).json()
        asked = post({"event": "request_teleop", "args": {"reason": "person found"}}).json()
        sources = {e["source"] for e in h.timeline.entries if e.get("event") in ("start_autonomy", "request_teleop")}
        out["graph_by_operator"] = httpx.put(f"{url}/api/sgraph", json={}, headers=auth(cfg.token)).status_code
        out["read_by_operator"] = httpx.get(f"{url}/api/authority", headers=auth(cfg.token)).status_code
    assert out == {
        "operator_token": 403,
        "reset": 403,
        "take_over": 403,
        "accept": 403,
        "operator_lost": 403,
        "forged_source": 422,
        "start_during_loss": False,
        "graph_by_operator": 403,
        "read_by_operator": 200,
    }
    assert started["accepted"] and asked["accepted"]
    assert sources == {"external S-graph"}


# -- no client starves the server --------------------------------------------------------


def _progress_of_another_thread(fn) -> int:
    """How many rounds a busy thread beside `fn` got to run while fn ran: none while fn
    holds the interpreter throughout, as one large json.dumps does."""
    stop, started, rounds = threading.Event(), threading.Event(), [0]

    def beside():
        started.set()
        while not stop.is_set():
            rounds[0] += 1
            sum(range(50))

    t = threading.Thread(target=beside)
    t.start()
    started.wait()
    before = rounds[0]
    try:
        fn()
    finally:
        during = rounds[0] - before
        stop.set()
        t.join()
    return during


def test_full_latency_buffers_are_served_without_holding_the_interpreter():
    from teleop_server.control_loop import ControlTimes
    from teleop_server.messages import dumps_in_pieces, json_safe

    with ServerThread(local_config(eye_size=240)) as srv:
        rt = srv.runtime
        # Full buffers, as after a long benchmark: 20k control timings and tick times.
        for i in range(20000):
            rt.control.timings.append(ControlTimes(i, i + 0.001, i + 0.002))
            rt.control.tick_times.append(0.0001)
        r = httpx.get(f"{srv.url}/api/latency", headers=auth(srv.config.token), timeout=30)
        assert r.status_code == 200 and len(r.json()["control"]) == 20000
        records = rt.latency_records()
    records["control"] = records["control"] * 5
    safe = json_safe(records)
    assert json.loads(dumps_in_pieces(records)) == json.loads(json.dumps(safe))
    # Encoded at once the document keeps every other thread (the control loop, the event
    # loop) from running until it is done; in pieces they run between the pieces.
    at_once = _progress_of_another_thread(lambda: json.dumps(safe))
    in_pieces = _progress_of_another_thread(lambda: dumps_in_pieces(records))
    assert in_pieces > 10 * (at_once + 10), (in_pieces, at_once)


def test_sessions_are_capped_and_the_api_rate_limited():
    # A bucket a busy machine's server outruns: at the default 40 a second, one that
    # served fewer than that (the suite beside a busy loop did) never refused a request.
    cfg = local_config(eye_size=240, max_sessions=3, max_pending_sessions=2, api_rate=5.0, api_burst=20.0)
    with ServerThread(cfg) as srv:
        h = auth(cfg.token)
        codes = [httpx.post(f"{srv.url}/api/sessions", json={"name": "flood"}, headers=h).status_code for _ in range(4)]
        names = sorted(s.name for s in srv.runtime.sessions.values())
        pending = len(srv.runtime.sessions)

        async def bursts():
            """Bursts of 200 at once until one is refused (five at most)."""
            seen, t0 = [], time.monotonic()
            async with httpx.AsyncClient(timeout=30) as http:
                while 429 not in seen and len(seen) < 1000:
                    replies = await asyncio.gather(*(http.get(f"{srv.url}/api/health") for _ in range(200)))
                    seen += [r.status_code for r in replies]
            return seen, time.monotonic() - t0

        burst, took = run(bursts())
    assert codes == [200, 200, 429, 429] and pending == 2
    assert names == ["flood", "flood-2"]  # names are unique
    assert 429 in burst and burst.count(200) >= 20
    # No more let through than the bucket holds and refills (requests a second per address).
    assert burst.count(200) <= cfg.api_burst + cfg.api_rate * took + 1, (burst.count(200), took)


def test_a_holder_asking_again_for_control_costs_nothing(tmp_path):
    cfg = local_config(eye_size=240, autonomy="builtin", timeline=tmp_path / "t.jsonl")
    with ServerThread(cfg) as srv:
        rt = srv.runtime

        async def body():
            c = await connect(srv)
            assert await until(lambda: rt.authority.handover.commander == "operator", 5)
            n = rt.authority.handover.timeline.count
            for _ in range(50):
                c.send_control({"type": "take_control"})
            c.send_control({"type": "ping", "id": 1})
            assert await until(lambda: c.events_of("pong"), 5)
            _, added = rt.authority.handover.timeline.page(n, 500)
            await c.close()
            return [e for e in added if e.get("event") == "take_over"]

        assert run(body()) == []  # no take-over ran again: no fsync, no job planning


def test_many_pages_telemetry_plans_jobs_once_per_snapshot_period(tmp_path, monkeypatch):
    from teleop_server import autonomy_link

    monkeypatch.setattr(autonomy_link, "SNAPSHOT_TTL", 60.0)  # however slow the machine, one period
    cfg = local_config(eye_size=240, autonomy="builtin", timeline=tmp_path / "t.jsonl")
    with ServerThread(cfg) as srv:
        rt = srv.runtime
        auto = rt.authority.autonomy
        calls = []
        offered = auto.offered_jobs
        auto.offered_jobs = lambda: calls.append(1) or offered()
        for _ in range(20):  # twenty pages' telemetry at once
            rt.telemetry()
        assert len(calls) <= 1
        # The event and holder logs are bounded too.
        assert rt.control.events.maxlen and rt.arbiter.log.maxlen


def test_the_timeline_is_bounded_in_memory_and_on_disk_and_served_in_pages(tmp_path):
    from sgraph_link.timeline import Timeline

    tl = Timeline(tmp_path / "t.jsonl", keep=100, max_bytes=4000)
    for i in range(1000):
        tl.add("note", i=i)
    assert len(tl.entries) == 100 and tl.count == 1000
    first, page = tl.page(0, 30)
    assert first == 900 and [e["i"] for e in page] == list(range(900, 930))
    assert tl.page(990, 30)[1][-1]["i"] == 999
    files = sorted(p.name for p in tmp_path.iterdir())
    assert files == ["t.jsonl", "t.jsonl.1", "t.jsonl.2", "t.jsonl.3"]
    assert all(p.stat().st_size < 8000 for p in tmp_path.iterdir())
    tl.close()


# -- failures nobody noticed -----------------------------------------------------------


def test_a_dead_camera_holds_the_operator_shows_on_the_hud_and_makes_health_fail():
    with ServerThread(local_config(eye_size=240)) as srv:
        rt = srv.runtime

        async def body():
            c = await connect(srv)
            await send_for(c, 0.3)
            await send_for(c, 0.8, stick=FORWARD)
            moving = base_speed(rt)
            rt.camera.stop()  # the camera thread dies
            await send_for(c, 3.0, stick=FORWARD)
            out = {
                "moving": moving,
                "held": rt.control.hold_reason,
                "speed": base_speed(rt),
                "hud_age": c.events_of("telemetry")[-1]["frame_age_ms"],
                "told": [e["type"] for e in c.events if e.get("type") in ("video_stale", "faults")],
            }
            async with httpx.AsyncClient() as http:
                out["health"] = (await http.get(f"{srv.url}/api/health")).status_code
            await c.close()
            return out

        out = run(body())
    assert out["moving"] > 0.3
    assert out["held"] == "video stale" and out["speed"] < 1e-3
    assert out["hud_age"] > 1000
    assert "video_stale" in out["told"] and "faults" in out["told"]
    assert out["health"] == 503


def test_a_stopped_control_loop_stops_the_base_and_fails_health():
    with ServerThread(local_config(eye_size=240)) as srv:
        rt = srv.runtime
        assert httpx.get(f"{srv.url}/api/health").status_code == 200
        rt.robot.command_base(0.5, 0.0, 0.0, timeout=5.0)
        rt.control._loop.stop()  # the loop's thread is gone
        wait_for(lambda: httpx.get(f"{srv.url}/api/health").status_code == 503, 3)
        health = httpx.get(f"{srv.url}/api/health")
        time.sleep(1.0)  # a second of the real sim with the loop gone: the base must not move
        speed = base_speed(rt)
    assert health.status_code == 503 and "control" in health.json()["faults"]
    assert speed < 1e-3


def test_a_failing_loop_logs_its_traceback_once_then_a_count(caplog):
    from teleop_core.realtime import RealTimeLoop

    def broken():
        raise RuntimeError("IK exploded")

    loop = RealTimeLoop(broken, 0.002, "broken")
    with caplog.at_level(logging.ERROR, logger="teleop_core.realtime"):
        loop.start()
        time.sleep(0.5)  # the broken loop ticks for real: its errors are logged once, then counted
        loop.stop()
    assert loop.stats.ticks > 100
    assert 1 <= len([r for r in caplog.records if "broken tick failed" in r.getMessage()]) <= 2


def test_hold_waits_for_a_tick_in_progress_so_the_stop_is_never_overwritten():
    import threading

    from ik.arm_teleop import ArmTeleop
    from ik.bench import xr_sample
    from teleop_hardware import description as desc

    arm = ArmTeleop(q0=desc.ARM_READY)
    t = 0.0
    for k in range(20):  # engaged and moving
        t += 0.004
        arm.feed(xr_sample(t, np.array([0.0, 0.002 * k, 0.0]), np.eye(3), grip=k > 0))
        arm.tick(t)
    assert arm.retarget.engaged
    step = arm.ik.step
    inside = threading.Event()

    def slow_step(target):  # a tick in the middle of its IK when the hold arrives
        inside.set()
        time.sleep(0.1)  # a tick stays inside its IK while the hold arrives
        return step(target)

    arm.ik.step = slow_step
    arm.feed(xr_sample(t + 0.004, np.array([0.0, 0.05, 0.0]), np.eye(3), grip=True))
    ticker = threading.Thread(target=arm.tick, args=(t + 0.004,))
    ticker.start()
    inside.wait(2)
    arm.hold()
    ticker.join()
    assert not arm.retarget.engaged and arm._target is None and arm.needs_release


def test_a_calibration_file_with_nan_is_refused_and_drives_nothing(tmp_path):
    from pedal.mapping import Calibration

    path = tmp_path / "alice.json"
    path.write_text(
        json.dumps(
            {
                "operator": "alice",
                "balance_neutral": float("nan"),
                "balance_toes": 0.8,
                "balance_heels": -0.8,
                "rotation_neutral": 0.0,
                "rotation_left": 20000.0,
                "rotation_right": -20000.0,
            }
        )
    )
    with pytest.raises(ValueError, match="balance_neutral must be finite"):
        Calibration.load(path)
    path.write_text(path.read_text().replace("NaN", "0.9"))
    with pytest.raises(ValueError, match="heels < neutral < toes"):
        Calibration.load(path)


# -- hostile or broken input -------------------------------------------------------------


@pytest.mark.parametrize(
    "raw, reason",
    [
        (
            '{"type": "pose", "seq": 1, "t": 1e3, "hands": {"right": {"p": [1'
            + "0" * 400
            + ', 0, 0], "q": [0,0,0,1]}}}',
            "out of range",
        ),
        ('{"type": "pose", "seq": 1, "seq": 2, "t": 1000}', "a key is repeated"),
    ],
)
def test_huge_numbers_and_repeated_keys_are_rejected_with_a_reason(raw, reason):
    from teleop_server.messages import MessageError, parse_pose

    with pytest.raises(MessageError, match=reason):
        parse_pose(raw)


def test_a_ping_id_must_be_small():
    from teleop_server.messages import MessageError, parse_control

    assert parse_control('{"type": "ping", "id": 7}').body["id"] == 7
    with pytest.raises(MessageError, match="ping id"):
        parse_control(json.dumps({"type": "ping", "id": [[[[1]]]]}))


def test_hostile_messages_on_a_live_session_are_counted_and_the_session_lives_on():
    with ServerThread(local_config(eye_size=240)) as srv:

        async def body():
            c = await connect(srv)
            c.send_raw_pose('{"type": "pose", "seq": 1, "t": 1e3, "hands": {"right": {"p": [1' + "0" * 400 + "]}}}")
            c.send_control('{"type": "ping", "id": ' + "[" * 300 + "]" * 300 + "}")
            c.send_control('{"type": "heartbeat", "type": "estop"}')
            sess = srv.runtime.sessions[c.session_id]
            assert await until(lambda: sess.rejected.total >= 3, 5), dict(sess.rejected)
            c.send_control({"type": "ping", "id": 5})
            assert await until(lambda: c.events_of("pong"), 5)
            alive = c.pc.connectionState == "connected" and not srv.runtime.estops.engaged
            await c.close()
            return alive

        assert run(body())


def test_names_with_control_characters_are_refused():
    with ServerThread(local_config(eye_size=240)) as srv:
        h = auth(srv.config.token)
        r = httpx.post(f"{srv.url}/api/sessions", json={"name": "eve\n2026 INFO forged"}, headers=h)
        assert r.status_code == 422 and not srv.runtime.sessions


# -- credentials and transport -----------------------------------------------------------


def test_the_token_is_never_taken_from_a_query_string_and_never_logged(capfd):
    with ServerThread(local_config(eye_size=240)) as srv:
        token, url = srv.config.token, srv.url
        logging.getLogger("uvicorn.access").setLevel(logging.INFO)
        assert httpx.get(f"{url}/api/status?token={token}").status_code == 401
        r = httpx.get(f"{url}/?token={token}&name=officer")
        assert r.status_code in (302, 307) and token not in r.headers["location"]
        assert r.headers["location"] == "/client/index.html?name=officer"
        cookie = r.cookies.get("teleop_token")
        assert cookie == token and "httponly" in r.headers["set-cookie"].lower()
        assert "samesite=strict" in r.headers["set-cookie"].lower()
        assert httpx.get(f"{url}/api/status", cookies={"teleop_token": cookie}).status_code == 200
        page = httpx.get(f"{url}/client/index.html")
        assert "default-src 'self'" in page.headers["content-security-policy"]
        assert page.headers["x-frame-options"] == "DENY" and page.headers["referrer-policy"] == "no-referrer"
        assert httpx.get(f"{url}/api/docs").status_code == 401  # no token: refused before any route
        assert httpx.get(f"{url}/api/docs", cookies={"teleop_token": cookie}).status_code == 404  # and no Swagger UI
    logged = "".join(capfd.readouterr())
    assert "token=***" in logged and token not in logged


def test_plain_http_listens_on_this_machine_only_unless_told():
    from teleop_server.cli import build_parser
    from teleop_server.serve_cli import config_from_args

    parse = lambda *a: config_from_args(build_parser().parse_args(["serve", *a]))
    assert parse("--http").host == "127.0.0.1"
    assert parse().host == "0.0.0.0"
    assert parse("--http", "--host", "0.0.0.0").host == "0.0.0.0"


def test_the_tls_key_is_private_from_its_first_byte_and_tls_1_2_gets_no_cbc(tmp_path, monkeypatch):
    import os
    import socket
    import ssl

    from teleop_core import private_files
    from teleop_server.serve import TLS_CIPHERS, _uvicorn_config

    # The key is owner-only before it gets its name (and so before any other process
    # could open it), whatever the umask.
    modes = []
    real_replace = os.replace
    monkeypatch.setattr(
        private_files.os, "replace", lambda a, b: (modes.append(os.stat(a).st_mode & 0o777), real_replace(a, b))
    )
    old = os.umask(0)
    try:
        private_files.write_private(tmp_path / "key.pem", b"secret")
    finally:
        os.umask(old)
    assert modes == [0o600] and (tmp_path / "key.pem").stat().st_mode & 0o777 == 0o600
    # The server offers TLS 1.2 clients AEAD suites with forward secrecy only.
    cfg = local_config(eye_size=240, state_dir=tmp_path)
    cfg.http = False
    assert _uvicorn_config(cfg, app=object()).ssl_ciphers == TLS_CIPHERS
    offered = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    offered.set_ciphers(TLS_CIPHERS)
    tls12 = [c["name"] for c in offered.get_ciphers() if c["protocol"] == "TLSv1.2"]
    assert tls12 and all(("GCM" in n or "CHACHA20" in n) and n.startswith("ECDHE") for n in tls12), tls12
    with ServerThread(cfg) as srv:
        weak = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
        weak.check_hostname, weak.verify_mode = False, ssl.CERT_NONE
        weak.maximum_version = ssl.TLSVersion.TLSv1_2
        weak.set_ciphers("ECDHE-ECDSA-AES128-SHA:ECDHE-RSA-AES128-SHA")
        with pytest.raises(ssl.SSLError):
            with socket.create_connection(("127.0.0.1", srv.config.port), timeout=5) as sock:
                weak.wrap_socket(sock).close()
        good = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
        good.check_hostname, good.verify_mode = False, ssl.CERT_NONE
        good.maximum_version = ssl.TLSVersion.TLSv1_2
        with socket.create_connection(("127.0.0.1", srv.config.port), timeout=5) as sock:
            with good.wrap_socket(sock) as tls:
                assert "GCM" in tls.cipher()[0] or "CHACHA20" in tls.cipher()[0]


def test_pedal_names_are_refused_not_trimmed_and_the_emulator_link_is_not_in_tmp():
    from pedal.calibration import calibration_path
    from pedal.emulator import default_link

    assert calibration_path("alice").name == "alice.json"
    for bad in ("al.ice", "../alice", "al ice", ""):
        with pytest.raises(ValueError, match="operator name"):
            calibration_path(bad)
    link = default_link()
    assert not str(link).startswith("/tmp/") and oct(link.parent.stat().st_mode & 0o777) == "0o700"

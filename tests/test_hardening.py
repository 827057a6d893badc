"""Strangers on the network: a request without a token never reaches the routes, and no
body is read past its route's cap (`teleop_server.gate`)."""

import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import numpy as np
from helpers import local_config

from teleop_server.serve import ServerThread

BIG = 33 * 1024 * 1024
WRITE_ROUTES = [
    ("POST", "/api/console/command"),
    ("POST", "/api/sessions"),
    ("POST", "/api/sessions/x/answer"),
    ("POST", "/api/stop"),
    ("POST", "/api/reset"),
    ("POST", "/api/robot/power"),
    ("POST", "/api/robot/lease"),
    ("POST", "/api/authority/events"),
    ("PUT", "/api/sgraph"),
]


STRANGERS = """
import signal, socket, sys, threading
port, size = int(sys.argv[1]), int(sys.argv[2])
sent, done = [0], threading.Event()
head = (f"POST /api/console/command HTTP/1.1\\r\\nHost: x\\r\\nContent-Length: {size}\\r\\n\\r\\n").encode()
body = b"x" * size
def one():
    while not done.is_set() and sent[0] < 200:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=10) as s:
                s.sendall(head + body)
        except OSError:
            pass
        sent[0] += 1
signal.signal(signal.SIGTERM, lambda *_: done.set())
ts = [threading.Thread(target=one) for _ in range(3)]
[t.start() for t in ts]
[t.join() for t in ts]
print("sent", sent[0])
"""


def head(method: str, path: str, length: int | None, token: str | None = None, chunked: bool = False) -> bytes:
    lines = [f"{method} {path} HTTP/1.1", "Host: 127.0.0.1", "Content-Type: application/json"]
    if length is not None:
        lines.append(f"Content-Length: {length}")
    if chunked:
        lines.append("Transfer-Encoding: chunked")
    if token:
        lines.append(f"Authorization: Bearer {token}")
    return ("\r\n".join(lines) + "\r\n\r\n").encode()


def status_of(sock: socket.socket, timeout: float) -> int | None:
    """The status of the answer on this socket, or None if none came in time."""
    sock.settimeout(timeout)
    try:
        first = sock.recv(4096)
    except (TimeoutError, ConnectionResetError):
        return None
    return int(first.split(b" ")[1]) if first.startswith(b"HTTP/1.1 ") else None


def test_a_request_without_a_token_is_refused_from_its_headers_and_its_body_is_never_read():
    with ServerThread(local_config(eye_size=240)) as srv:
        port = int(srv.url.rsplit(":", 1)[1])
        for method, path in WRITE_ROUTES:
            # Only the headers go out: the answer must come without the 33 MB that they announce.
            with socket.create_connection(("127.0.0.1", port)) as s:
                s.sendall(head(method, path, BIG))
                assert status_of(s, 5.0) == 401, (method, path)
        assert gate_of(srv).refused.get(401, 0) >= len(WRITE_ROUTES)


def gate_of(srv):
    """The server's request gate, outermost in its middleware stack."""
    gate = srv.app.middleware_stack
    while not hasattr(gate, "refused"):
        gate = gate.app
    return gate


def _percentiles(ms: list[float]) -> tuple[float, float, float]:
    return tuple(float(np.percentile(ms, p)) for p in (50, 95, 99))


def test_strangers_33_mb_bodies_cost_the_event_loop_nothing_and_health_answers_beside_them():
    """The event loop's own CPU time, not a wall-clock bound: a busy machine slows every
    answer, but only a server that reads the strangers' bodies spends its loop on them
    (about 30 ms of the loop's CPU for each 33 MB body read, measured with the gate off)."""
    with ServerThread(local_config(eye_size=240)) as srv:
        port = int(srv.url.rsplit(":", 1)[1])
        loop_cpu = time.pthread_getcpuclockid(srv._thread.ident)  # the thread uvicorn's loop runs on

        def window(n: int) -> tuple[list[float], list[int], float, float]:
            """n health answers: their times (ms), their codes, the loop's CPU (ms) and the wall (s)."""
            times, codes = [], []
            c0, t0 = time.clock_gettime(loop_cpu), time.perf_counter()
            with httpx.Client(timeout=10) as c:
                for _ in range(n):
                    t = time.perf_counter()
                    codes.append(c.get(f"{srv.url}/api/health").status_code)
                    times.append((time.perf_counter() - t) * 1e3)
                    time.sleep(0.005)  # a monitor asks every few ms, as a watchdog would
            return times, codes, (time.clock_gettime(loop_cpu) - c0) * 1e3, time.perf_counter() - t0

        quiet = window(400)
        # The strangers are another process, as they would be: their own CPU time is not
        # the server's interpreter's.
        flood = subprocess.Popen(
            [sys.executable, "-c", STRANGERS, str(port), str(BIG)], stdout=subprocess.PIPE, text=True
        )
        from helpers import wait_for

        assert wait_for(lambda: gate_of(srv).refused.get(401, 0) > 0, 20)  # the flood has begun
        before = gate_of(srv).refused.get(401, 0)
        flooded = window(400)
        strangers = gate_of(srv).refused.get(401, 0) - before  # those that came within the window
        flood.terminate()
        flood.communicate(timeout=30)
        q, f = _percentiles(quiet[0]), _percentiles(flooded[0])
        # What the loop spends anyway (the server's own work, 400 health answers) is the
        # quiet window's rate over the flooded window's length; the rest is the strangers'.
        extra_ms = flooded[2] - quiet[2] / quiet[3] * flooded[3]
        per_stranger = extra_ms / max(strangers, 1)
        print(
            f"/api/health p50/p95/p99 ms: quiet {q[0]:.1f}/{q[1]:.1f}/{q[2]:.1f}, beside {strangers} "
            f"unauthenticated 33 MB POSTs {f[0]:.1f}/{f[1]:.1f}/{f[2]:.1f}; the event loop's CPU "
            f"{quiet[2]:.0f} ms quiet, {flooded[2]:.0f} ms flooded: {per_stranger:.2f} ms a stranger"
        )
        assert strangers >= 10, strangers
        # Every ask answered: 200, or 429 past the rate limit's burst (one address asking 200 times a second).
        assert set(quiet[1]) <= {200, 429} and set(flooded[1]) <= {200, 429}, (set(quiet[1]), set(flooded[1]))
        assert flooded[1].count(200) >= quiet[1].count(200) // 2, (quiet[1].count(200), flooded[1].count(200))
        assert per_stranger < 5.0, (per_stranger, extra_ms, strangers, quiet[2:], flooded[2:])


def test_an_authenticated_body_past_its_cap_is_refused_unread():
    with ServerThread(local_config(eye_size=240)) as srv:
        port, token = int(srv.url.rsplit(":", 1)[1]), srv.app.state.runtime.config.token
        with socket.create_connection(("127.0.0.1", port)) as s:
            s.sendall(head("POST", "/api/console/command", BIG, token))
            assert status_of(s, 5.0) == 413
        # Streamed without a length: refused once the bytes pass the cap.
        with socket.create_connection(("127.0.0.1", port)) as s:
            s.sendall(head("POST", "/api/console/command", None, token, chunked=True))
            chunk = b"x" * 65536
            try:
                for _ in range(8):
                    s.sendall(f"{len(chunk):x}\r\n".encode() + chunk + b"\r\n")
            except OSError:
                pass
            assert status_of(s, 5.0) == 413
        # A body within its cap still works.
        r = httpx.post(f"{srv.url}/api/stop", headers={"Authorization": f"Bearer {token}"}, timeout=10)
        assert r.status_code == 204
        assert httpx.get(f"{srv.url}/api/health", timeout=10).status_code in (200, 503)


def test_a_consoles_stop_is_reset_only_by_the_console_the_server_issued_its_id_to():
    from test_console import events

    with ServerThread(local_config(eye_size=240)) as srv:
        rt, cfg = srv.runtime, srv.runtime.config

        def post(token, **body):
            return httpx.post(
                f"{srv.url}/api/console/command", headers={"Authorization": f"Bearer {token}"}, json=body, timeout=10
            )

        mine = events(srv, cfg.token, 1)[0]["console_id"]
        tab = events(srv, cfg.token, 1)[0]["console_id"]  # a duplicated tab: its own id
        assert mine != tab
        assert post(cfg.token, type="estop", console="cSHARED").status_code == 403  # an id nobody issued
        assert post(cfg.token, type="estop", console=mine).status_code == 200
        assert rt.estops.engaged
        # The observer with the same id, another tab of the same credential: refused.
        assert post(cfg.observer_token, type="reset", console=mine, confirm="reset").status_code == 403
        assert post(cfg.token, type="reset", console=tab, confirm="reset").status_code == 403
        assert rt.estops.engaged
        # A reconnect keeps the id it asked for; the console that pressed resets.
        with httpx.stream(
            "GET",
            f"{srv.url}/api/console/events?console={mine}",
            headers={"Authorization": f"Bearer {cfg.token}"},
            timeout=10,
        ) as r:
            first = next(line for line in r.iter_lines() if line.startswith("data: "))
        assert f'"console_id":"{mine}"' in first
        assert post(cfg.token, type="reset", console=mine, confirm="reset").status_code == 200
        assert not rt.estops.engaged


def test_a_timeline_on_a_full_disk_changes_no_transition_and_every_page_is_told(tmp_path):
    """/dev/full fails every write with ENOSPC: the authority and the e-stop go on, and
    every page is told of the stop and of the timeline's fault; the robot is not held."""
    import asyncio

    from helpers import until

    from teleop_clients.python_client import TeleopClient

    cfg = local_config(eye_size=240, autonomy="builtin", timeline=Path("/dev/full"))
    with ServerThread(cfg) as srv:
        rt = srv.runtime
        head = {"Authorization": f"Bearer {cfg.token}"}

        async def body():
            c = TeleopClient(srv.url, cfg.token)
            await c.connect()
            r = httpx.post(f"{srv.url}/api/stop", headers=head, timeout=10)
            out = {"stop": r.status_code}
            out["told"] = await until(lambda: any(e.get("engaged") for e in c.events_of("estop")), 10)
            out["fault"] = await until(
                lambda: any("timeline" in (e.get("faults") or {}) for e in c.events_of("telemetry")), 10
            )
            await c.close()
            return out

        out = asyncio.run(body())
        assert out == {"stop": 204, "told": True, "fault": True}, out
        assert rt.estops.engaged and rt.authority.handover.state.estopped
        assert "timeline stopped writing /dev/full" in rt.authority.handover.timeline.error
        assert rt.authority.handover.timeline.count > 0  # kept in memory
        assert not rt.control.faulted  # the timeline holds nothing


def test_the_timeline_stops_before_its_disk_is_full(tmp_path):
    from sgraph_link.timeline import Timeline

    tl = Timeline(tmp_path / "t.jsonl")
    tl.add("a")
    tl.min_free = 2**62  # more than any disk has free: as a disk about to fill
    tl.add("b")
    assert "MB left on its disk" in tl.error and tl.count == 2
    assert [e["kind"] for e in Timeline.load(tmp_path / "t.jsonl")] == ["a"]


def test_a_map_click_never_takes_the_robot_from_the_headset_and_the_supervisor_takes_it_only_confirmed(tmp_path):
    import asyncio

    from helpers import until
    from test_console import events

    from teleop_clients.python_client import TeleopClient

    cfg = local_config(eye_size=240, autonomy="builtin", timeline=tmp_path / "t.jsonl")
    with ServerThread(cfg) as srv:
        rt = srv.runtime
        h = rt.authority.handover

        def click(token, **body):
            body["console"] = events(srv, token, 1)[0]["console_id"]
            return httpx.post(
                f"{srv.url}/api/console/command", headers={"Authorization": f"Bearer {token}"}, json=body, timeout=10
            )

        async def body():
            c = TeleopClient(srv.url, cfg.token)  # the headset: it holds control and commands
            await c.connect()
            assert await until(lambda: rt.arbiter.holder is not None and h.commander == "operator", 15), h.commander
            out = {}
            for kind in ({"type": "select_job", "node": "p0"}, {"type": "release", "level": 1}):
                r = await asyncio.to_thread(click, cfg.token, **kind)
                out[kind["type"]] = (r.status_code, "headset" in r.json()["detail"])
            out["still_operator"] = h.commander == "operator"
            r = await asyncio.to_thread(click, cfg.supervisor_token, type="release", level=1)
            out["unconfirmed"] = (r.status_code, h.commander)
            r = await asyncio.to_thread(click, cfg.supervisor_token, type="release", level=1, confirm="take")
            out["confirmed"] = r.status_code
            await until(lambda: any(e.get("event") == "release" for e in c.events_of("authority")), 10)
            seen = [e.get("event", e["type"]) for e in c.events if e.get("type") in ("notice", "authority")]
            out["told_first"] = "notice" in seen and "release" in seen[seen.index("notice") :]
            out["told_first"] = out["told_first"] and "release" not in seen[: seen.index("notice")]
            out["after"] = h.commander
            await c.close()
            return out

        out = asyncio.run(body())
        assert out == {
            "select_job": (409, True),
            "release": (409, True),
            "still_operator": True,
            "unconfirmed": (409, "operator"),
            "confirmed": 200,
            "told_first": True,
            "after": "autonomy",
        }, out


def test_a_start_without_a_first_frame_stops_what_it_started_and_exits_with_the_reason_every_time(tmp_path):
    """A camera whose calibration is for another size gives no frame: `teleop serve` on the
    MuJoCo robot stops everything it had started, in order, and exits 1 with the reason as
    its last line; never by a signal. Twenty starts, two at a time."""
    import os
    from concurrent.futures import ThreadPoolExecutor

    from test_usb_cameras import record

    from teleop_cameras.calibration import EyeCalibration, StereoCalibration
    from teleop_server.serve import free_port

    video = record(tmp_path / "pair.avi", frames=10)
    eye = EyeCalibration(np.array([[300.0, 0, 639.5], [0, 300.0, 359.5], [0, 0, 1]]), np.zeros(4), 0.2)
    StereoCalibration((1280, 720), eye, eye, np.eye(3), np.array([-0.07, 0, 0]), 0.3).save(tmp_path / "c.json")
    env = os.environ | {"MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}

    def start(k: int):
        cmd = [sys.executable, "-m", "teleop_server.cli", "serve", "--http", "--port", str(free_port())]
        cmd += ["--camera", f"file:{video}", "--camera-calibration", str(tmp_path / "c.json")]
        cmd += ["--first-frame-timeout", "1", "--state-dir", str(tmp_path / f"state{k}"), "--exit-with-parent"]
        p = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=120, env=env)
        lines = [line for line in p.stdout.splitlines() if line.strip()]
        return p.returncode, lines[-1] if lines else "", p.stdout

    with ThreadPoolExecutor(2) as pool:
        runs = list(pool.map(start, range(20)))
    codes = [code for code, _, _ in runs]
    print("exit codes:", codes)
    for code, last, out in runs:
        assert code == 1, f"exit {code}\n{out[-3000:]}"  # not a signal (negative), not a success
        assert "did not start, the robot stopped" in last and "the calibration is for (1280, 720)" in last, last
        assert "stopping what had started" in out


def test_the_report_escapes_what_others_wrote(tmp_path):
    from teleop_rehearsals.report import write_html

    evil = '<script>alert("x")</script>'
    report = {
        "handovers": [{"time": 1.0, "event": "request_teleop", "reason": evil, "commander": "nobody", "level": 2}],
        "hazards_found": {evil: {"label": evil, "status": "found"}},
        "bottles_in_box": {},
        "time_per_level_s": {},
        "fault_results": {},
        "latency": {"glass_to_glass_ms": {}},
        "duration_s": 1.0,
        "distance_driven_m": 0.0,
        "graph": {"places": 1, "objects": 1},
        "safety_events": [],
        "commander_conflicts": 0,
        "faults_injected": [],
    }
    write_html(report, tmp_path)
    page = (tmp_path / "report.html").read_text()
    assert "<script>" not in page and "&lt;script&gt;alert(&quot;x&quot;)&lt;/script&gt;" in page


def test_an_ice_file_with_wrong_types_or_a_long_ttl_is_refused(tmp_path):
    import pytest

    from teleop_webrtc import ice

    def settings(text):
        path = tmp_path / "ice.toml"
        path.write_text(text)
        path.chmod(0o600)
        return ice.settings_from(path, env={})

    with pytest.raises(ice.IceConfigError, match="relay_only is true or false"):
        settings('turn = "turn:127.0.0.1:3478"\nusername = "u"\ncredential = "c"\nrelay_only = "no"\n')
    with pytest.raises(ice.IceConfigError, match="ttl is a whole number"):
        settings('turn = "turn:127.0.0.1:3478"\nsecret = "s"\nttl = "3600"\n')
    with pytest.raises(ice.IceConfigError, match="a day at most"):
        settings('turn = "turn:127.0.0.1:3478"\nsecret = "s"\nttl = 9999999\n')
    assert settings('turn = "turn:127.0.0.1:3478"\nsecret = "s"\nttl = 3600\n').ttl == 3600


def test_the_rate_limit_forgets_the_longest_quiet_address_not_everyone():
    cfg = local_config(eye_size=240, api_rate=0.01, api_burst=3.0)
    with ServerThread(cfg) as srv:
        port = int(srv.url.rsplit(":", 1)[1])

        def health_from(address: str) -> int:
            with socket.create_connection(("127.0.0.1", port), source_address=(address, 0)) as s:
                s.sendall(b"GET /api/health HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n")
                return status_of(s, 5.0)

        # One address spends its burst and is refused...
        codes = [health_from("127.0.0.2") for _ in range(6)]
        assert 429 in codes, codes
        # ...then 1,100 others appear (loopback addresses of this machine only), while it
        # goes on asking now and then.
        for i in range(1100):
            health_from(f"127.1.{i // 250}.{1 + i % 250}")
            if i % 100 == 0:
                assert health_from("127.0.0.2") == 429
        # It stays limited: the table lost the addresses quiet longest, not everyone.
        assert health_from("127.0.0.2") == 429


def test_console_streams_are_capped_per_credential_and_a_closed_one_frees_its_place():
    cfg = local_config(eye_size=240, max_streams_per_credential=3)
    with ServerThread(cfg) as srv:

        def open_stream(token, path="/api/console/events"):
            c = httpx.Client(timeout=10)
            r = c.send(
                c.build_request("GET", srv.url + path, headers={"Authorization": f"Bearer {token}"}), stream=True
            )
            return c, r

        held = [open_stream(cfg.observer_token) for _ in range(2)]
        held.append(open_stream(cfg.observer_token, "/api/console/video.mjpg"))
        assert all(r.status_code == 200 for _, r in held)
        c, r = open_stream(cfg.observer_token)
        assert r.status_code == 429 and "3 streams" in r.read().decode()
        c.close()
        other = open_stream(cfg.token)  # another credential has its own
        assert other[1].status_code == 200
        held[0][1].close()
        held[0][0].close()

        def frees():
            c, r = open_stream(cfg.observer_token)
            ok = r.status_code == 200
            r.close()
            c.close()
            return ok

        from helpers import wait_for

        assert wait_for(frees, 10, period=0.5)
        for c, r in [*held[1:], other]:
            r.close()
            c.close()

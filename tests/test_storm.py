"""A storm of malformed messages costs the one who sends it only: the operator's own
session stays open and in control, every malformed message is counted as refused, and
control answers right after (`teleop_webrtc.sctp_link`)."""

import asyncio
import json
import time

from helpers import local_config, until

from teleop_clients.python_client import TeleopClient
from teleop_server.serve import ServerThread

STORMS = 20
MESSAGES = 480


def storm(n: int, now_ms: float) -> list[tuple[str, str | bytes]]:
    """Binary, deep nesting, 30 KB strings, NaN, a 5,000-digit integer, a teleport."""
    out: list[tuple[str, str | bytes]] = []
    for i in range(n):
        k = i % 6
        if k == 0:
            out.append(("pose", b"\x00\xff" * 50))
        elif k == 1:
            out.append(("control", '{"type": "ping", "id": ' + "[" * 200 + "]" * 200 + "}"))
        elif k == 2:
            out.append(("control", json.dumps({"type": "ping", "id": "x" * 30000})))
        elif k == 3:
            out.append(("pose", '{"type": "pose", "seq": 1, "t": NaN, "hands": {}}'))
        elif k == 4:
            out.append(("control", '{"type": "release_to_autonomy", "level": ' + "9" * 5000 + "}"))
        else:
            hands = {"right": {"p": [1e6, 0, 0], "q": [0, 0, 0, 1], "grip": 1}}
            out.append(("pose", json.dumps({"type": "pose", "seq": i, "t": now_ms, "hands": hands})))
    return out


def control_refusals(session) -> int:
    return sum(v for k, v in session.rejected.items() if k.startswith("control"))


async def one_storm(srv) -> dict:
    rt = srv.runtime
    c = TeleopClient(srv.url, srv.config.token, link_timeout=None)
    await c.connect()
    try:
        held = await until(lambda: rt.arbiter.holder == c.session_id, 10)
        session = rt.sessions[c.session_id]
        messages = storm(MESSAGES, time.time() * 1e3)
        on_control = sum(1 for ch, _ in messages if ch == "control")
        t0 = time.monotonic()
        for ch, m in messages:
            if ch == "pose":
                c.send_raw_pose(m)
            else:
                c.send_control(m)
            await asyncio.sleep(0)  # let the peer's tasks send what was queued
        # Every malformed message on the reliable channel arrives and is refused, unless
        # the session is closed first (what the storm used to do).
        await until(lambda: control_refusals(session) >= on_control or session.closed.is_set(), 90)
        drained = time.monotonic() - t0
        refused = control_refusals(session)
        # The storm spent its sender's control budget (the session's rate limit): a ping
        # right after it may be refused as over the rate, as any sender's would; the
        # client asks again, as a client whose ping went unanswered does.
        pong = False
        for _ in range(10):
            c.send_control({"type": "ping", "id": 7})
            if pong := await until(lambda: c.events_of("pong"), 1.0):
                break
        return {
            "held": held,
            "open": not session.closed.is_set() and c.session_id in rt.sessions,
            "in_control": rt.arbiter.holder == c.session_id,
            "refused": refused,
            "on_control": on_control,
            "pong": pong,
            "seconds": drained,
        }
    finally:
        await c.close()
        await until(lambda: c.session_id not in rt.sessions, 10)


def test_a_storm_of_malformed_messages_leaves_the_operators_session_open_and_in_control_every_time():
    # A short session timeout: the storm used to silence its own link for seconds.
    cfg = local_config(eye_size=240, session_timeout=3.0)
    results = []
    with ServerThread(cfg) as srv:
        for _ in range(STORMS):
            results.append(asyncio.run(one_storm(srv)))
    seconds = sorted(r["seconds"] for r in results)
    p50, worst = seconds[len(seconds) // 2], seconds[-1]
    print(f"\n{STORMS} storms of {MESSAGES}: drained in p50 {p50:.1f} s, worst {worst:.1f} s")
    bad = [(i, r) for i, r in enumerate(results) if not (r["held"] and r["open"] and r["in_control"] and r["pong"])]
    assert not bad, f"{len(bad)} of {STORMS} storms cost the operator the session: {bad[:3]}"
    assert all(r["refused"] == r["on_control"] for r in results), "a malformed message was not counted as refused"

"""The handover through the real server: the autonomy asks, the operator's page answers,
takes over, releases; an external S-graph system drives the same handover over HTTP."""

import asyncio
import time

import httpx
import numpy as np
from helpers import local_config, until

from teleop_clients.python_client import TeleopClient, hand
from teleop_server.config import ServerConfig
from teleop_server.serve import ServerThread

HEAD = {"p": [0.0, 1.6, 0.0], "q": [0.0, 0.0, 0.0, 1.0]}
HAND0 = np.array([0.2, 1.2, -0.4])


def cfg(tmp_path, **kw) -> ServerConfig:
    return local_config(eye_size=240, timeline=tmp_path / "timeline.jsonl", **kw)


def test_request_accept_teleoperate_release_take_over_and_e_stop(tmp_path):
    with ServerThread(cfg(tmp_path, autonomy="builtin", start_level=1)) as srv:
        rt = srv.runtime
        h = rt.authority.handover

        async def body():
            c = TeleopClient(srv.url, srv.config.token, name="officer")
            await c.connect()
            out = {"commander_at_join": h.commander}
            assert await until(lambda: c.events_of("handover_request"), 40), "the autonomy never asked"
            req = c.events_of("handover_request")[0]
            out["request"] = req
            c.send_control({"type": "handover_answer", "request": req["id"], "answer": "accept"})
            assert await until(lambda: h.commander == "operator", 10)
            start = rt.robot.tool_position()
            # The operator raises the hand 10 cm as a person watching the HUD would: only
            # while the arm follows (still during a pause, whose hand motion is dropped;
            # gripping again when asked, after a hold), then holds it there.
            p, grip, end = HAND0.copy(), 0.0, time.monotonic() + 30
            for _ in range(5):  # released first: the clutch engages on a fresh press
                c.send_pose(right=hand(p, grip=0.0), head=HEAD)
                await asyncio.sleep(1 / 60)  # a headset sends at its frame rate: the server sees a real peer's pacing
            still = 0
            while time.monotonic() < end and still < 20:
                control = rt.control
                grip = 0.0 if (control.arm.needs_release and grip == 1.0) else 1.0
                if control.engaged and control.hold_reason is None and p[1] - HAND0[1] < 0.1:
                    p = p + [0, 0.0025, 0]  # 15 cm/s
                resting = float(np.abs(rt.robot.state().arm_dq).max()) < 0.01
                still = still + 1 if p[1] - HAND0[1] >= 0.1 and resting else 0
                c.send_pose(right=hand(p, grip=grip), head=HEAD)
                await asyncio.sleep(1 / 60)  # a headset sends at its frame rate: the server sees a real peer's pacing
            out["lifted"] = rt.robot.tool_position()[2] - start[2]
            # Release at level 2, choosing the next job.
            c.send_control({"type": "release_to_autonomy", "level": 2})
            assert await until(lambda: h.commander == "autonomy" and h.state.level == 2, 10)
            jobs = rt.authority.snapshot().get("jobs") or []
            out["jobs"] = jobs
            target = jobs[0]["target"]
            c.send_control({"type": "select_job", "job": target})
            assert await until(
                lambda: any(
                    e["kind"] == "job" and e["target"] == target and e["level"] == 2 for e in h.timeline.entries
                ),
                5,
            )
            # The autonomy sets off on the job (on a loaded machine, maybe after a while).
            await until(lambda: float(np.abs(rt.robot.state().base_velocity).max()) > 0.05, 15)
            out["moving_under_autonomy"] = float(np.abs(rt.robot.state().base_velocity).max())
            # Teleoperation first: one action takes the robot back, and the base stops.
            c.send_control({"type": "take_control"})
            assert await until(lambda: h.commander == "operator", 10)
            await until(lambda: float(np.abs(rt.robot.state().base_velocity).max()) < 1e-3, 5)
            out["after_take_over"] = float(np.abs(rt.robot.state().base_velocity).max())
            # E-stop holds everything until reset.
            c.send_control({"type": "estop"})
            assert await until(lambda: h.state.estopped, 10)
            c.send_control({"type": "take_control"})
            assert await until(lambda: any("e-stopped" in e["message"] for e in c.events_of("error")), 10)
            out["commander_while_stopped"] = h.commander
            out["errors"] = [e["message"] for e in c.events_of("error")]
            c.send_control({"type": "reset", "confirm": "reset"})
            assert await until(lambda: not h.state.estopped, 10)
            # The telemetry (5 Hz, late on a loaded machine) comes to say so.
            await until(
                lambda: (a := c.events_of("telemetry")[-1]["authority"])["level"] == 4 or a["commander"] == "nobody", 10
            )
            out["telemetry_authority"] = c.events_of("telemetry")[-1]["authority"]
            # The graph and the timeline through the API.
            auth = {"Authorization": f"Bearer {srv.config.token}"}
            async with httpx.AsyncClient() as http:
                out["graph"] = (await http.get(f"{srv.url}/api/sgraph", headers=auth)).json()
                out["timeline"] = (await http.get(f"{srv.url}/api/timeline", headers=auth)).json()
            await c.close()
            return out

        out = asyncio.run(body())
    assert out["commander_at_join"] == "autonomy"  # joining does not grab a robot the autonomy drives
    assert out["request"]["object"] == "bottle_1" and "bottle" in out["request"]["reason"]
    assert out["lifted"] > 0.05, out  # the hand 10 cm up: the tool too (here near the edge of its reach)
    assert out["jobs"] and out["moving_under_autonomy"] > 0.05
    assert out["after_take_over"] < 1e-3
    assert out["commander_while_stopped"] == "nobody" and any("e-stopped" in e for e in out["errors"])
    assert out["telemetry_authority"]["level"] == 4 or out["telemetry_authority"]["commander"] == "nobody"
    assert {"p0"} <= {n["id"] for n in out["graph"]["nodes"]} and any(
        n["id"] == "bottle_1" for n in out["graph"]["nodes"]
    )
    events = [e["event"] for e in out["timeline"]["entries"] if e["kind"] == "authority" and e["accepted"]]
    for ev in ("start_autonomy", "request_teleop", "accept", "release", "take_over", "estop", "reset"):
        assert ev in events, events
    # The timeline on disk has every entry.
    assert len((tmp_path / "timeline.jsonl").read_text().splitlines()) >= len(out["timeline"]["entries"])


def test_an_external_s_graph_system_drives_the_same_handover(tmp_path):
    with ServerThread(cfg(tmp_path, autonomy="external")) as srv:
        rt = srv.runtime
        h = rt.authority.handover
        auth = {"Authorization": f"Bearer {srv.config.sgraph_token}"}  # the external system's own credential
        base = srv.url

        async def body():
            c = TeleopClient(base, srv.config.token, name="officer")
            await c.connect()
            out = {"after_join": h.commander}  # the robot was holding: the operator has it
            c.send_control({"type": "release_to_autonomy", "level": 1})  # the operator releases, from the page
            out["released"] = await until(lambda: h.commander == "autonomy", 5)
            async with httpx.AsyncClient() as http:
                r = await http.post(
                    f"{base}/api/authority/events",
                    headers=auth,
                    json={
                        "event": "request_teleop",
                        "args": {"reason": "container on the shelf", "object": "jar_3", "node": "n7"},
                    },
                )
                out["request"] = r.json()
                assert await until(lambda: c.events_of("handover_request"), 5)
                req = c.events_of("handover_request")[0]
                c.send_control({"type": "handover_answer", "request": req["id"], "answer": "decline"})
                assert await until(lambda: h.state.pending is None, 5)
                out["after_decline"] = h.commander
                doc = {
                    "format": "behavior-oriented-sgraph/1",
                    "counters": {"place": 1, "frontier": 0},
                    "nodes": [
                        {
                            "id": "n7",
                            "kind": "place",
                            "pose": [1, 2, 0],
                            "grid": None,
                            "objects": [],
                            "time": 0,
                            "link_ok": True,
                        }
                    ],
                    "edges": [],
                }
                out["put"] = (await http.put(f"{base}/api/sgraph", headers=auth, json=doc)).json()
                out["get"] = (await http.get(f"{base}/api/sgraph", headers=auth)).json()
                out["bad_event"] = (
                    await http.post(f"{base}/api/authority/events", headers=auth, json={"event": "launch"})
                ).status_code
                out["no_token"] = (await http.get(f"{base}/api/authority")).status_code
                # A long poll with nothing new waits its time out. On a loaded machine the operator's
                # heartbeat can lapse and come back meanwhile, which rightly ends the wait early with
                # that entry: ask again from past it (a few times at most) until a quiet one.
                out["long_poll"] = None
                for _ in range(5):
                    t0 = time.monotonic()
                    n = h.timeline.count
                    waited = (await http.get(f"{base}/api/timeline?since={n}&wait=0.5", headers=auth)).json()
                    out["long_poll"] = (waited["entries"], time.monotonic() - t0)
                    if not waited["entries"]:
                        break
                    assert all(e["event"] in ("operator_lost", "operator_back") for e in waited["entries"]), waited
            await c.close()
            return out

        out = asyncio.run(body())
    assert out["after_join"] == "operator"
    assert out["released"]
    assert out["request"]["accepted"] and out["request"]["state"]["pending"]["object"] == "jar_3"
    assert out["after_decline"] == "autonomy"
    assert out["put"]["places"] == 1 and out["get"]["nodes"][0]["id"] == "n7"
    assert out["bad_event"] == 422 and out["no_token"] == 401
    assert out["long_poll"][0] == [] and out["long_poll"][1] >= 0.45

"""The operator console: its server side (the pushed stream, the commands and who may
send them) and the real page in headless Chromium following the autonomy in the sim lab."""

import json
import math

import cv2
import httpx
import numpy as np
import pytest
from helpers import local_config, wait_for

from sgraph_link import graph_view
from sgraph_link.graph import SituationalGraph
from teleop_clients.browser_operator import BrowserOperator, available
from teleop_hardware.camera import LensModel
from teleop_server.flat_view import FlatView
from teleop_server.serve import ServerThread

if available():
    raise RuntimeError(f"the console's browser tests need Chromium and the page's npm packages: {available()}")


def small_graph(places: int) -> SituationalGraph:
    sg = SituationalGraph()
    ids = [sg.add_place(1.0 * i, 0.5 * (i % 2)) for i in range(places)]
    for a, b in zip(ids, ids[1:]):
        sg.add_behavior(a, b, "goTo", 1.0)
        sg.add_behavior(b, a, "goTo", 1.0)
    f = sg.add_frontier(places + 1.0, 0.0, 10, 1.2, ids[-1])
    sg.add_behavior(ids[-1], f, "goTo", 1.0, rule="h1", reward=12.0)
    sg.add_object("bottle_1", "bottle", [2.0, 1.0, 0.8], seen_from=ids[1])
    sg.add_behavior(ids[1], "bottle_1", "requestTeleop", 3.0, rule="h4", reward=50.0)
    return sg


# -- the parts ----------------------------------------------------------------------
def test_a_graph_diff_carries_a_screen_from_one_view_to_the_next():
    sg = small_graph(5)
    before = graph_view.light_view(sg)
    assert graph_view.diff(before, graph_view.light_view(sg)) is None  # nothing changed: nothing sent
    p = sg.add_place(9.0, 3.0)
    sg.add_behavior("p4", p, "goTo", 2.0)
    sg.node("bottle_1")["status"] = "handled"
    sg.remove(sg.nodes("frontier")[0])
    after = graph_view.light_view(sg)
    change = graph_view.diff(before, after)
    assert set(change["nodes"]) == {p, "bottle_1"}  # only what is new or changed
    assert change["removed_nodes"] == ["f0"] and "p4>f0:goTo" in change["removed_edges"]
    assert graph_view.apply(before, json.loads(json.dumps(change))) == after


def test_the_flat_view_puts_a_direction_where_a_pinhole_camera_would():
    lens = LensModel.ideal(480)
    eye = np.zeros((480, 480, 3), np.uint8)
    theta, phi = math.radians(30), math.radians(40)  # 30 degrees off the axis
    r = lens.focal * theta
    cv2.circle(eye, (round(lens.cx + r * math.cos(phi)), round(lens.cy + r * math.sin(phi))), 4, (255, 255, 255), -1)
    flat = FlatView(lens, 640, 400, 100.0)
    ys, xs = np.nonzero(flat.render(eye)[:, :, 0] > 128)
    want = flat.pixel_of(theta, phi)
    assert abs(xs.mean() - want[0]) < 2.0 and abs(ys.mean() - want[1]) < 2.0, (xs.mean(), ys.mean(), want)
    with pytest.raises(ValueError):
        FlatView(lens, hfov_deg=180.0)  # a pinhole view cannot show a hemisphere


# -- the server side -------------------------------------------------------------------
def events(srv, token, count: int, timeout: float = 20.0):
    """The first `count` messages of a console's stream."""
    out = []
    with httpx.stream(
        "GET", srv.url + "/api/console/events", headers={"Authorization": f"Bearer {token}"}, timeout=timeout
    ) as r:
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/event-stream")
        for line in r.iter_lines():
            if line.startswith("data: "):
                out.append(json.loads(line[6:]))
                if len(out) >= count:
                    break
    return out


_issued: dict = {}


def console_id(srv, token, name: str = "desk1") -> str:
    """The id the server issued a console (on its stream), one per test name for a console."""
    key = (srv.url, token, name)
    if key not in _issued:
        _issued[key] = events(srv, token, 1)[0]["console_id"]
    return _issued[key]


def command(srv, token, **body):
    body["console"] = console_id(srv, token, body.get("console", "desk1"))
    return httpx.post(
        srv.url + "/api/console/command", headers={"Authorization": f"Bearer {token}"}, json=body, timeout=10
    )


def test_the_stream_pushes_graph_changes_and_commands_are_checked_by_credential(tmp_path):
    cfg = local_config(eye_size=240, autonomy="external", timeline=tmp_path / "timeline.jsonl")
    with ServerThread(cfg) as srv:
        rt = srv.runtime
        sg_auth = {"Authorization": f"Bearer {cfg.sgraph_token}"}
        assert httpx.put(srv.url + "/api/sgraph", headers=sg_auth, json=small_graph(3).to_dict()).status_code == 200
        first = events(srv, cfg.token, 1)[0]
        assert first["type"] == "full" and first["can_command"] and first["role"] == "operator"
        # A place added by the external system reaches a connected console as a diff.
        grown = small_graph(4)
        with httpx.stream(
            "GET", srv.url + "/api/console/events", headers={"Authorization": f"Bearer {cfg.observer_token}"}
        ) as r:
            seen, put = {}, False
            for line in r.iter_lines():
                if not line.startswith("data: "):
                    continue
                m = json.loads(line[6:])
                if m["type"] == "full":
                    assert m["role"] == "observer" and not m["can_command"]
                    seen = dict(m["graph"]["nodes"])
                elif "graph" in m:
                    seen.update(m["graph"]["nodes"])
                    for k in m["graph"]["removed_nodes"]:
                        seen.pop(k)
                if not put and seen:
                    assert httpx.put(srv.url + "/api/sgraph", headers=sg_auth, json=grown.to_dict()).status_code == 200
                    put = True
                if "p3" in seen:
                    break
        assert seen == graph_view.light_view(grown)[0]

        # Who may send what: the observer stops and resets its own stop, nothing else.
        h = rt.authority.handover
        before = h.state
        for body in (
            {"type": "take_over"},
            {"type": "release", "level": 1},
            {"type": "answer", "request": "1", "answer": "accept"},
            {"type": "select_job", "node": "p1"},
        ):
            r = command(srv, cfg.observer_token, **body)
            assert r.status_code == 403, (body, r.text)
        assert h.state == before
        assert command(srv, cfg.observer_token, type="jump").status_code == 422
        assert command(srv, cfg.observer_token, type="estop", console="obs").status_code == 200
        assert rt.estops.engaged and rt.control.estopped
        # the operator's console cannot clear the observer's stop; its own (none) resets nothing
        assert command(srv, cfg.token, type="reset", console="desk1", confirm="reset").status_code == 403
        assert command(srv, cfg.observer_token, type="reset", console="obs").status_code == 403  # no confirmation
        assert rt.estops.engaged
        assert command(srv, cfg.observer_token, type="reset", console="obs", confirm="reset").status_code == 200
        assert not rt.estops.engaged
        # every command on the timeline says who sent it
        assert command(srv, cfg.token, type="take_over", name="desk").status_code == 200
        assert h.commander == "operator"
        assert any(e.get("source") == "console desk (operator)" for e in h.timeline.entries)
        assert command(srv, cfg.token, type="release", level=7).status_code == 422
        # no credential, no stream
        assert httpx.get(srv.url + "/api/console/events", timeout=5).status_code == 401
        exported = httpx.get(
            srv.url + "/api/console/timeline.jsonl", headers={"Authorization": f"Bearer {cfg.token}"}
        ).text.splitlines()
        assert len(exported) == h.timeline.count and all(json.loads(x)["kind"] for x in exported)


# -- the page ---------------------------------------------------------------------------
def console_url(srv, token, name="desk"):
    return f"{srv.url}/console?token={token}&name={name}"


def js(browser, expr):
    return browser.eval(expr=expr).get("value")


def test_the_console_follows_the_autonomy_answers_it_reallocates_a_job_and_stops_the_robot(tmp_path):
    cfg = local_config(eye_size=240, autonomy="builtin", start_level=1, timeline=tmp_path / "timeline.jsonl")
    with ServerThread(cfg) as srv, BrowserOperator(log_path=tmp_path / "console.log") as b:
        rt = srv.runtime
        h, autonomy = rt.authority.handover, rt.authority.autonomy
        b.open(url=console_url(srv, cfg.token), xr=False, page_only=True, width=1400, height=900)
        b.wait_for(expr="window.teleopConsole && window.teleopConsole.stats.fulls > 0")

        def console_nodes(kind):
            return js(
                b, f"Object.entries(teleopConsole.model.nodes).filter(([k, n]) => n.kind === '{kind}').map(([k]) => k)"
            )

        # The graph grows on the console while the autonomy explores.
        assert wait_for(lambda: len(console_nodes("place")) >= 2, 60, 0.5), "no places reached the console"
        assert set(console_nodes("place")) <= set(autonomy.graph.nodes("place"))
        assert js(b, "teleopConsole.stats.drawn.place") >= 2

        # A request appears with a picture, and is accepted from the console.
        b.wait_for(expr="!document.getElementById('request-card').hidden", ms=120000, timeout=130)
        req = h.state.pending
        assert req is not None
        assert wait_for(
            lambda: js(b, "document.getElementById('request-picture').src.startsWith('data:image/jpeg')"), 10
        )
        assert wait_for(lambda: js(b, "teleopConsole.stats.drawn.asked") == req.object, 10)  # shown on the map
        b.click(selector="#accept")
        assert wait_for(lambda: h.commander == "operator" and h.state.pending is None, 10), js(
            b, "document.getElementById('hold').textContent"
        )
        assert any(
            e.get("source") == "console desk (operator)" and e.get("event") == "accept" for e in h.timeline.entries
        )

        # Release to level 2 with a job chosen by clicking its node on the map: a frontier,
        # which, once explored, leaves the graph and the console.
        assert wait_for(lambda: console_nodes("frontier"), 30, 0.5), "no frontier on the console"
        target = console_nodes("frontier")[0]
        js(b, f"teleopConsole.centreOn('{target}')")
        b.sleep(ms=300)
        x, y = js(b, f"teleopConsole.screenOf('{target}')")
        b.mouse_click(x=x, y=y)
        assert wait_for(lambda: h.commander == "autonomy" and h.state.level == 2, 10), h.state
        assert wait_for(lambda: autonomy.job is not None and autonomy.job.target == target, 15), autonomy.job
        b.wait_for(
            expr=f"teleopConsole.model.intent && teleopConsole.model.intent.job && "
            f"teleopConsole.model.intent.job.target === '{target}' && teleopConsole.stats.drawn.plan >= 1"
        )
        assert wait_for(
            lambda: any(e["kind"] == "job_done" and e.get("target") == target for e in h.timeline.entries), 90, 0.5
        ), "the chosen job was not carried out"
        assert wait_for(lambda: target not in console_nodes("frontier"), 10, 0.2), "the explored frontier stayed"
        assert target not in autonomy.graph.g

        # The console's e-stop holds the robot until that console resets it.
        b.click(selector="#estop")
        assert wait_for(lambda: rt.estops.engaged and rt.control.estopped, 5)
        assert wait_for(lambda: float(np.abs(rt.robot.state().base_velocity).max()) < 0.05, 5)
        b.wait_for(
            expr="document.getElementById('estop-state').textContent.startsWith('E-STOPPED')"
            " && !document.getElementById('reset-estop').hidden"
        )
        assert h.state.estopped
        asked = b.click_and_confirm(selector="#reset-estop")["asked"]
        assert "reset" in asked.lower()
        assert wait_for(lambda: not rt.estops.engaged, 5)
        b.screenshot(path=str(tmp_path / "console.png"))


def test_an_observer_console_has_no_command_controls_and_its_forged_commands_are_refused(tmp_path):
    cfg = local_config(eye_size=240, autonomy="external", timeline=tmp_path / "timeline.jsonl")
    with ServerThread(cfg) as srv, BrowserOperator(log_path=tmp_path / "observer.log") as b:
        rt = srv.runtime
        h = rt.authority.handover
        b.open(url=console_url(srv, cfg.observer_token, "watcher"), xr=False, page_only=True)
        b.wait_for(expr="window.teleopConsole && window.teleopConsole.stats.fulls > 0")
        assert js(b, "teleopConsole.model.role") == "observer"
        for control in ("take-over", "release-1", "release-2", "release-3", "accept", "decline", "jobs"):
            assert js(b, f"document.getElementById('{control}') === null"), f"the observer's page has #{control}"
        assert js(b, "document.querySelectorAll('.command').length") == 0
        assert js(b, "document.getElementById('estop') !== null")  # anyone may stop the robot
        before = h.state
        for body in ("{type: 'take_over'}", "{type: 'release', level: 1}", "{type: 'release', level: 2, job: 'p0'}"):
            status = js(b, f"teleopConsole.command({body}).then((r) => r.status)")
            assert status == 403, body
        assert h.state == before
        b.click(selector="#estop")
        assert wait_for(lambda: rt.estops.engaged, 5)
        b.click_and_confirm(selector="#reset-estop")
        assert wait_for(lambda: not rt.estops.engaged, 5)


def test_the_console_benchmark_measures_update_latency_and_frame_rate(tmp_path):
    from teleop_benchmarks import console as bench

    doc = bench.building_doc(130)
    assert sum(nd["kind"] == "place" for nd in doc["nodes"]) == 130 and len(doc["edges"]) > 2.5 * 130
    figures = bench.run(quick=True, out_dir=tmp_path)
    for n in bench.QUICK_SIZES:
        p50, p95 = figures[f"places_{n}.update_latency_ms_p50"], figures[f"places_{n}.update_latency_ms_p95"]
        assert 0 < p50 <= p95 < 5000, (n, p50, p95)  # drawn after the change, and not lost
        assert figures[f"places_{n}.fps"] > 5
        # With no lab map, the console fits its view to the graph: the whole building is on the screen.
        assert figures[f"places_{n}.nodes_on_screen_after_fitting"] == figures[f"places_{n}.nodes"], figures
    assert (tmp_path / "console.png").stat().st_size > 10_000

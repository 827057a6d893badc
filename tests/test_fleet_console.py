"""The fleet console in a real browser (headless Chromium) on a real station with two
robot servers: both robots on the one map, a request declined and a level set from the
page and done by the robot by its own rules (refused for a robot an operator holds), a
job given by a click on the map, confirmed."""

import httpx
from helpers import local_config, wait_for

from teleop_clients.browser_operator import BrowserOperator
from teleop_fleet.station import Station
from teleop_fleet.station_http import StationServer
from teleop_server.serve import ServerThread, free_port


def _robot(name: str, zport: int, tmp_path) -> ServerThread:
    cfg = local_config(
        eye_size=160,
        camera="test-pattern",
        autonomy="builtin",
        start_level=1,
        state_dir=tmp_path / name,
        station=f"tcp/127.0.0.1:{zport}",
        robot_name=name,
    )
    return ServerThread(cfg)


def test_the_fleet_console_answers_sets_levels_and_gives_jobs_through_the_robots_rules(tmp_path):
    zport = free_port()
    with StationServer(Station(f"tcp/127.0.0.1:{zport}")) as st:
        with _robot("spot1", zport, tmp_path) as a, _robot("spot2", zport, tmp_path) as b:
            ha, hb = a.runtime.authority.handover, b.runtime.authority.handover
            # spot1's autonomy asks for the operator (as it does on finding a person).
            assert wait_for(lambda: ha.commander == "autonomy" and a.runtime.authority.autonomy.recorder.current, 20)
            asked = ha.request_teleop("person person_9 found", None, None)
            assert asked.accepted, asked.reason
            request = ha.state.pending.id
            with BrowserOperator(log_path=tmp_path / "console.log") as page:
                page.open(url=f"{st.url}/?token={st.token}", xr=False, page_only=True, width=1200, height=800)
                page.wait_for(expr="window.fleet && Object.keys(window.fleet.doc.robots).length === 2", ms=30000)
                page.wait_for(expr=f"document.querySelector('button[data-request=\"{request}\"]')", ms=15000)
                # Declined from the page: the robot's own handover took it, from the station.
                page.click(selector=f'button[data-request="{request}"]')
                assert wait_for(lambda: ha.state.pending is None and ha.commander == "autonomy", 30), ha.state
                page.wait_for(expr="document.getElementById('said').textContent.includes('declined')", ms=30000)
                (decline,) = [e for e in ha.timeline.entries if e["kind"] == "authority" and e["event"] == "decline"]
                assert decline["accepted"] and decline["source"] == "station fleet console", decline
                # A level set from the page, confirmed.
                page.click_and_confirm(selector='button[data-robot="spot2"][data-level="2"]')
                assert wait_for(lambda: hb.state.level == 2, 30), hb.state
                # Dismissed, nothing happens.
                page.click_and_decline(selector='button[data-robot="spot2"][data-level="3"]')
                assert hb.state.level == 2
                # An operator holds spot2: the console neither sets its level nor gives it a job.
                hb.event("take_over", "operator officer")
                page.click_and_confirm(selector='button[data-robot="spot2"][data-level="1"]')
                page.wait_for(
                    expr="document.getElementById('said').textContent.includes('only they release')", ms=30000
                )
                assert hb.commander == "operator" and hb.state.level == 4
                # A job clicked on the map goes to the chosen robot, once confirmed.
                assert wait_for(lambda: _a_job(st, "spot1"), 30), st.station.document()["jobs"]
                job = _a_job(st, "spot1")
                assert job is not None
                page.eval(expr="document.getElementById('robot-choice').value = 'spot1'")
                at = page.eval(expr=f"window.fleet.where({job!r})")["value"]
                page.mouse_click(x=at["x"], y=at["y"], confirm=True)
                assert wait_for(lambda: st.station.document()["robots"]["spot1"]["job"] == job, 30)
            # Accepting is the headset's: the station refuses it; a robot it cannot reach is refused too.
            auth = {"Authorization": f"Bearer {st.token}"}
            r = httpx.post(
                f"{st.url}/api/fleet/answer", json={"robot": "spot1", "request": "r9", "answer": "accept"}, headers=auth
            )
            assert r.status_code == 409 and "headset" in r.json()["detail"], r.text
            r = httpx.post(
                f"{st.url}/api/fleet/level", json={"robot": "nobody", "level": 1, "confirm": True}, headers=auth
            )
            assert r.status_code == 409, r.text
            assert httpx.get(f"{st.url}/api/fleet").status_code == 401  # the token, always


def _a_job(st: StationServer, robot: str) -> str | None:
    """A job on the map that `robot` offers and nobody holds."""
    for j in st.station.document()["jobs"]:
        if robot in j["offered_by"] and not j["held_by"] and "x" in j:
            return j["id"]
    return None

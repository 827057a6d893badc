"""The fleet as it is deployed: `teleop station` and two `teleop serve --station` robot
servers (the MuJoCo Spot, each exploring its own copy of the lab at level 1), each a
process of its own on loopback, every one stopping with its parent."""

import json
import os
import subprocess
import sys

import httpx
from helpers import wait_for

from teleop_server.serve import free_port

TOKEN = "station-test-token"


def _start(cmd: list[str], log, env=None) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "teleop_server.cli", *cmd], stdout=log, stderr=subprocess.STDOUT, env=env
    )


def _fleet(http_port: int) -> dict:
    try:
        r = httpx.get(
            f"http://127.0.0.1:{http_port}/api/fleet", headers={"Authorization": f"Bearer {TOKEN}"}, timeout=5
        )
        return r.json() if r.status_code == 200 else {}
    except httpx.HTTPError:
        return {}


def test_a_station_and_two_robot_servers_share_one_graph_and_split_the_work(tmp_path):
    zport, hport = free_port(), free_port()
    env = dict(os.environ, TELEOP_STATION_TOKEN=TOKEN, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    procs = []
    log = open(tmp_path / "fleet.log", "w")
    try:
        station = ["station", "--listen", f"tcp/127.0.0.1:{zport}", "--http-port", str(hport), "--exit-with-parent"]
        procs.append(_start(station, log, env))
        for name in ("spot1", "spot2"):
            serve = ["serve", "--exit-with-parent", "--http", "--host", "127.0.0.1", "--port", str(free_port())]
            serve += ["--robot", "sim", "--camera", "test-pattern", "--eye-size", "160", "--fps", "10"]
            serve += ["--autonomy", "builtin", "--start-level", "1", "--state-dir", str(tmp_path / name)]
            serve += ["--station", f"tcp/127.0.0.1:{zport}", "--robot-name", name]
            procs.append(_start(serve, log, env))

        def both_exploring() -> bool:
            doc = _fleet(hport)
            robots = doc.get("robots", {})
            places = {n.get("robot") for n in doc.get("nodes", []) if n.get("kind") == "place"}
            return (
                set(robots) == {"spot1", "spot2"}
                and places == {"spot1", "spot2"}
                and all(not r["lost"] and r["job"] for r in robots.values())
            )

        assert wait_for(both_exploring, 120, period=1.0), json.dumps(_fleet(hport).get("robots"))
        doc = _fleet(hport)
        jobs = [r["job"] for r in doc["robots"].values()]
        assert len(set(jobs)) == 2, ("no two robots on one job", jobs)
        objects = [n for n in doc["nodes"] if n["kind"] == "object"]
        assert objects and all(set(n["seen_by"]) <= {"spot1", "spot2"} for n in objects)
        # A robot's server gone: it is lost at the station, and its job goes free.
        procs[2].terminate()
        procs[2].wait(timeout=30)
        assert wait_for(lambda: _fleet(hport).get("robots", {}).get("spot2", {}).get("lost"), 15)
        assert wait_for(lambda: _fleet(hport)["robots"]["spot2"]["job"] is None, 10)
    finally:
        for p in procs:
            if p.poll() is None:
                p.terminate()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
        log.close()

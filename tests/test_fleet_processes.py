"""The fleet as it is deployed: `teleop station` and two `teleop serve --station` robot
servers (the MuJoCo Spot, each exploring its own copy of the lab at level 1), each a
process of its own, every one stopping with its parent: one robot on loopback, the other
in a network namespace of its own (a host of the test's making) whose way to the station
crosses a veth pair and the test network's good-4G profile, over UDP (the same link on
loopback where the test may not make a namespace)."""

import contextlib
import json
import os
import subprocess
import sys

import httpx
from helpers import wait_for

from teleop_netlab import namespace
from teleop_netlab.impaired_link import ImpairedLink
from teleop_server.serve import free_port

TOKEN = "station-test-token"


def _start(cmd: list[str], log, env=None, prefix=()) -> subprocess.Popen:
    return subprocess.Popen(
        [*prefix, sys.executable, "-m", "teleop_server.cli", *cmd], stdout=log, stderr=subprocess.STDOUT, env=env
    )


@contextlib.contextmanager
def _over_good_4g(station_udp_port: int):
    """A namespace of its own and the good-4G link from its side to the station's UDP
    endpoint: (the prefix that runs a command in it, the endpoint a robot there joins).
    Where this process may not make one (not root), the same link on loopback."""
    with contextlib.ExitStack() as stack:
        prefix, host = [], "127.0.0.1"
        if namespace.available():
            ns = stack.enter_context(namespace.NetworkNamespace())
            prefix, host = ns.run_prefix, ns.host_ip
        net = stack.enter_context(ImpairedLink(("127.0.0.1", station_udp_port), "good-4g", seed=5, listen=host))
        yield prefix, f"udp/{host}:{net.port}", net


def _fleet(http_port: int) -> dict:
    try:
        r = httpx.get(
            f"http://127.0.0.1:{http_port}/api/fleet", headers={"Authorization": f"Bearer {TOKEN}"}, timeout=5
        )
        return r.json() if r.status_code == 200 else {}
    except httpx.HTTPError:
        return {}


def test_a_station_and_two_robot_servers_share_one_graph_and_split_the_work(tmp_path):
    zport, uport, hport = free_port(), free_port(), free_port()
    env = dict(os.environ, TELEOP_STATION_TOKEN=TOKEN, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    procs = []
    log = open(tmp_path / "fleet.log", "w")
    try:
        station = ["station", "--listen", f"tcp/127.0.0.1:{zport}", "--listen", f"udp/127.0.0.1:{uport}"]
        procs.append(_start([*station, "--http-port", str(hport), "--exit-with-parent"], log, env))
        with _over_good_4g(uport) as (in_namespace, far_endpoint, net):
            for name, endpoint, prefix in (
                ("spot1", f"tcp/127.0.0.1:{zport}", ()),
                ("spot2", far_endpoint, in_namespace),
            ):
                serve = ["serve", "--exit-with-parent", "--http", "--host", "127.0.0.1", "--port", str(free_port())]
                serve += ["--robot", "sim", "--camera", "test-pattern", "--eye-size", "160", "--fps", "10"]
                serve += ["--autonomy", "builtin", "--start-level", "1", "--state-dir", str(tmp_path / name)]
                serve += ["--station", endpoint, "--robot-name", name]
                procs.append(_start(serve, log, env, prefix))
            _share_the_work(procs, hport)
            # spot2's only way to the station was the namespace's veth and the good-4G link, both
            # ways (the namespace reaches nothing but the link's address).
            assert net.up.delivered > 0 and net.down.delivered > 0, (net.up, net.down)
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


def _share_the_work(procs: list, hport: int) -> None:
    """Both robots at the station, each on a job of its own; one gone, its job freed."""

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

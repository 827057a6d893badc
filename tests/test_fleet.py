"""The fleet over Zenoh at its real boundary: a real router (the station) and real
client sessions (the robots' links) on loopback; the link cut by a TCP relay between
them; the station stopped and started again; credentials and access control enforced
by Zenoh itself. The allocation's rules on their own."""

import threading

import pytest
from helpers import wait_for
from tcp_relay import TcpRelay

from teleop_fleet import wire
from teleop_fleet.allocation import Offer, RobotSlot, allocate
from teleop_fleet.link import FleetLink, FleetSettings
from teleop_fleet.station import Station
from teleop_server.serve import free_port

ARM = frozenset({"arm", "gripper"})


# -- allocation ---------------------------------------------------------------------
def _stable(robots, offers, out) -> bool:
    """Each robot's job is the best it offered that no robot with a better claim took."""
    taken = set(out.values())
    for r in robots:
        mine = [o for o in offers if o.robot == r.name and o.needs <= r.capabilities and r.available]
        if not mine:
            continue
        best_free = max((o.value for o in mine if o.job not in taken or out.get(r.name) == o.job), default=0.0)
        got = next((o.value for o in mine if o.job == out.get(r.name)), 0.0)
        if best_free > 0 and got < best_free - 1e-9:
            return False
    return True


def test_allocation_gives_each_job_to_one_robot_that_can_do_it():
    robots = [RobotSlot("spot", ARM | {"doors"}), RobotSlot("base", frozenset()), RobotSlot("held", ARM, False)]
    offers = [
        Offer("spot", "bottle_1", 50.0, 5.0, ARM),
        Offer("base", "bottle_1", 50.0, 1.0, ARM),  # nearer, but without an arm
        Offer("spot", "f1", 12.0, 3.0),
        Offer("base", "f1", 12.0, 2.0),
        Offer("base", "f2", 12.0, 6.0),
        Offer("held", "f2", 30.0, 0.0),  # an operator holds it: no job
    ]
    out = allocate(robots, offers)
    assert out == {"spot": "bottle_1", "base": "f1"}
    assert len(set(out.values())) == len(out)
    assert _stable(robots, offers, out)
    # The same without the capability check would hand the bottle to the base: the rule bites.
    no_rules = [RobotSlot(r.name, ARM, r.available) for r in robots]
    assert allocate(no_rules, offers)["base"] == "bottle_1"
    # A robot lost: its job goes to another, and what it had is kept for nobody.
    robots[0] = RobotSlot("spot", ARM, available=False)
    again = allocate(robots, offers, keep=out)
    assert "spot" not in again and again["base"] == "f1"


def test_allocation_keeps_a_robot_on_its_job_and_never_doubles_at_scale():
    import random

    rng = random.Random(4)
    robots = [RobotSlot(f"r{i}", ARM if i % 2 else frozenset()) for i in range(20)]
    offers = [
        Offer(r.name, f"j{j}", rng.uniform(5, 60), rng.uniform(0, 40), ARM if j % 7 == 0 else frozenset())
        for r in robots
        for j in rng.sample(range(500), 50)
    ]
    out = allocate(robots, offers)
    assert len(out) == 20 and len(set(out.values())) == 20
    assert all(r.capabilities >= next(o.needs for o in offers if o.job == out[r.name]) for r in robots)
    assert _stable(robots, offers, out)
    better = [Offer("r0", "new", 500.0, 0.0)]  # a better job appears: r0 keeps what it has
    assert allocate(robots, offers + better, keep=out)["r0"] == out["r0"]


def test_the_station_applies_each_change_once_and_in_order():
    r = wire.Receiver()
    assert [e["seq"] for e in r.offer({"seq": 1})] == [1]
    assert r.offer({"seq": 3}) == [] and r.gap  # 2 is missing: 3 waits
    assert r.offer({"seq": 1}) == [] and r.duplicates == 1
    assert [e["seq"] for e in r.offer({"seq": 2})] == [2, 3] and not r.gap


def _node(seq: int, nid: str, **node) -> dict:
    return {"epoch": "e1", "seq": seq, "kind": "node", "node": {"id": nid, **node}}


def test_what_one_robot_finds_the_others_are_told_and_an_answer_is_not_undone():
    """The base (no arm) saw a bottle and had a person declined; the Spot, on its own map
    (its odometry 10 m east of the lab's frame), has seen neither: it is told of both in its
    own frame, its graph asks about the bottle (it has the arm) and not the person. A Spot
    that then sees the person itself, new, does not undo the base's answer."""
    from sgraph_link import affordances
    from sgraph_link.recording import GraphRecorder
    from teleop_fleet.fleet_state import FleetState

    fleet = FleetState(offsets={"spot": (10.0, 0.0, 0.0)})
    fleet.on_state("spot", {"capabilities": ["arm", "gripper"], "jobs": []}, 0.0)
    fleet.on_state("base", {"capabilities": [], "jobs": []}, 0.0)
    fleet.on_change("base", _node(1, "bottle_1", kind="object", x=12.0, y=1.0, z=0.8, label="bottle", status="new"))
    fleet.on_change(
        "base", _node(2, "person_1", kind="object", x=13.0, y=2.0, z=0.0, label="person", status="declined")
    )
    told = {o["id"]: o for o in fleet.shared("spot")}
    assert set(told) == {"bottle_1", "person_1"} and fleet.shared("base") == []
    assert (told["bottle_1"]["x"], told["bottle_1"]["y"], told["bottle_1"]["z"]) == (2.0, 1.0, 0.8)  # its frame
    assert told["person_1"]["status"] == "declined" and told["bottle_1"]["by"] == ["base"]

    rules = affordances.for_robot(affordances.load(), {"arm": True, "gripper": True, "doors": True})
    spot = GraphRecorder(rules=rules)
    assert spot.add_reported(list(told.values())) == []  # no place yet: it waits for the next report
    spot.graph.add_place(-6.0, 1.0, 0.0)
    assert spot.add_reported(list(told.values())) == []  # its graph has not reached them yet
    spot.graph.add_place(1.0, 1.0, 0.0)
    place, _ = spot.graph.nearest_place(1.0, 1.0)
    assert sorted(spot.add_reported(list(told.values()))) == ["bottle_1", "person_1"]
    asked = {v for _, v, k, _ in spot.graph.edges(place) if k == "requestTeleop"}
    assert asked == {"bottle_1"}, "the bottle is asked about; the declined person is not"
    # The Spot sees the person itself and says so (new): the station keeps the base's answer,
    # and tells the Spot until the Spot says it too.
    fleet.on_change("spot", _node(1, "person_1", kind="object", x=3.0, y=2.0, z=0.0, label="person", status="new"))
    merged = {n: d for n, d in fleet.graph.nodes(data=True)}
    assert merged["person_1"]["status"] == "declined" and merged["person_1"]["seen_by"] == {"base", "spot"}
    assert [o["id"] for o in fleet.shared("spot")] == ["bottle_1", "person_1"]
    fleet.on_change("spot", _node(2, "person_1", kind="object", x=3.0, y=2.0, z=0.0, label="person", status="declined"))
    assert [o["id"] for o in fleet.shared("spot")] == ["bottle_1"]
    # A robot's own later status is never lowered by a report: handled stays handled.
    spot.graph.node("bottle_1")["status"] = "handled"
    spot.add_reported([told["bottle_1"] | {"status": "requested"}])
    assert spot.graph.node("bottle_1")["status"] == "handled"


# -- over Zenoh ---------------------------------------------------------------------
class Robot:
    """A robot's server as the link sees it (the FleetHost protocol): a graph that grows."""

    def __init__(self, name: str, caps=("arm", "gripper")):
        self.name, self.caps = name, list(caps)
        self.nodes: dict[str, dict] = {}
        self.jobs: list[dict] = []
        self.commands: list[dict] = []
        self.lock = threading.Lock()

    def add_place(self, i: int, x: float, y: float) -> None:
        with self.lock:
            self.nodes[f"p{i}"] = {"kind": "place", "x": x, "y": y}

    def fleet_state(self) -> dict:
        return {
            "pose": [0.0, 0.0, 0.0],
            "capabilities": self.caps,
            "level": 1,
            "commander": "autonomy",
            "link": "ok",
            "jobs": list(self.jobs),
        }

    def fleet_nodes(self) -> dict:
        with self.lock:
            return {k: dict(v) for k, v in self.nodes.items()}

    def fleet_command(self, command: dict) -> None:
        self.commands.append(command)


def _link(robot: Robot, port: int, password=None, period=0.1, proto="tcp") -> FleetLink:
    link = FleetLink(robot, FleetSettings(f"{proto}/127.0.0.1:{port}", robot.name, password, period=period))
    link.start()
    return link


def _applied(station: Station, name: str) -> list[int]:
    with station.lock:
        return [seq for who, seq in station.fleet.applied if who == name]


def test_two_robots_merge_into_one_graph_and_get_distinct_jobs():
    port = free_port()
    station = Station(f"tcp/127.0.0.1:{port}").start()
    spot, base = Robot("spot"), Robot("base", caps=())
    for i in range(5):
        spot.add_place(i, i, 0.0)
        base.add_place(i, i, 5.0)
    spot.nodes["bottle_1"] = {"kind": "object", "x": 2.0, "y": 1.0, "label": "bottle", "status": "new"}
    base.nodes["bottle_1"] = {"kind": "object", "x": 2.0, "y": 1.0, "label": "bottle", "status": "new"}
    spot.jobs = [
        {"target": "bottle_1", "kind": "object", "x": 2.0, "y": 1.0, "reward": 50, "cost": 3, "needs": ["arm"]},
        {"target": "f1", "kind": "frontier", "x": 6.0, "y": 2.0, "reward": 12, "cost": 6, "needs": []},
    ]
    base.jobs = [{"target": "f9", "kind": "frontier", "x": 6.3, "y": 2.2, "reward": 12, "cost": 2, "needs": []}]
    links = [_link(spot, port), _link(base, port)]
    try:
        assert wait_for(lambda: len(station.document()["nodes"]) == 11, 15), station.document()["nodes"]
        doc = station.document()
        bottle = next(n for n in doc["nodes"] if n["id"] == "bottle_1")
        assert bottle["seen_by"] == ["base", "spot"], "one object, seen by both"
        assert {n["robot"] for n in doc["nodes"] if n["kind"] == "place"} == {"spot", "base"}
        # The frontiers 0.4 m apart are one job: the base (cheaper) gets it, the Spot the
        # bottle (the base has no arm); each robot is told what the other holds.
        commands = station.allocate()
        assert commands["spot"]["job"] == "bottle_1" and commands["base"]["job"] == "f9", commands
        assert commands["spot"]["leave"] == ["f1"]
        assert wait_for(lambda: spot.commands and spot.commands[-1]["job"] == "bottle_1", 5)
    finally:
        for link in links:
            link.stop()
        station.stop()


def test_a_link_cut_for_20_s_loses_nothing_and_doubles_nothing():
    port = free_port()
    station = Station(f"tcp/127.0.0.1:{port}").start()
    relay = TcpRelay(port)
    spot = Robot("spot")
    link = _link(spot, relay.port)
    try:
        for i in range(10):
            spot.add_place(i, i, 0.0)
        assert wait_for(lambda: len(_applied(station, "spot")) == 10, 15)
        relay.cut()
        for i in range(10, 60):  # the robot goes on at its level: its graph grows, its log too
            spot.add_place(i, i, 1.0)
        assert wait_for(lambda: link.log.last == 60, 5)
        assert not wait_for(lambda: len(_applied(station, "spot")) > 10, 20, period=0.5), "nothing got through the cut"
        relay.restore()
        assert wait_for(lambda: len(_applied(station, "spot")) == 60, 30), _applied(station, "spot")[-5:]
        for i in range(60, 65):
            spot.add_place(i, i, 2.0)
        assert wait_for(lambda: len(_applied(station, "spot")) == 65, 10)
        assert _applied(station, "spot") == list(range(1, 66)), "once each, in order"
        with station.lock:
            assert station.fleet.robot("spot").receiver.duplicates >= 0
    finally:
        link.stop()
        relay.close()
        station.stop()


def test_a_station_restarted_mid_mission_rebuilds_its_state_from_the_robots():
    port = free_port()
    station = Station(f"tcp/127.0.0.1:{port}").start()
    spot = Robot("spot")
    link = _link(spot, port)
    try:
        for i in range(20):
            spot.add_place(i, i, 0.0)
        assert wait_for(lambda: len(_applied(station, "spot")) == 20, 15)
        station.stop()
        for i in range(20, 30):  # the robot goes on without its station
            spot.add_place(i, i, 1.0)
        station = Station(f"tcp/127.0.0.1:{port}").start()
        assert wait_for(lambda: len(station.document()["nodes"]) == 30, 30), len(station.document()["nodes"])
        assert _applied(station, "spot") == list(range(1, 31))
    finally:
        link.stop()
        station.stop()


def test_a_robots_credential_is_its_own(tmp_path):
    """Each robot joins with its own password and may use its own keys only: a wrong
    password is refused at the door, and a robot's state forged under another robot's
    keys is dropped by the station's access control."""
    import zenoh

    from teleop_fleet.zenoh_config import robot_config, zenoh_config

    creds = tmp_path / "robots.txt"
    creds.write_text("spot:spot-secret\nbase:base-secret\n")
    creds.chmod(0o600)
    port = free_port()
    station = Station(f"tcp/127.0.0.1:{port}", credentials=creds).start()
    spot = Robot("spot")
    link = _link(spot, port, password="spot-secret")
    try:
        spot.add_place(0, 1.0, 1.0)
        joined = wait_for(lambda: len(_applied(station, "spot")) == 1, 15)
        assert joined, ("the right credential gets in", link.connected, station.queries, station.document()["robots"])
        # And stays in: what it says a while later still arrives (its session has learnt that
        # the station listens, through the access control).
        t_joined = station.clock.monotonic()
        assert wait_for(lambda: station.fleet.robots["spot"].heard_at > t_joined + 2.0, 10), "its states stopped"
        spot.add_place(1, 2.0, 1.0)
        assert wait_for(lambda: len(_applied(station, "spot")) == 2, 10), "its later changes stopped"
        with pytest.raises(zenoh.ZError):
            zenoh.open(zenoh_config(robot_config(f"tcp/127.0.0.1:{port}", "base", "spot-secret")))
        link.stop()  # the robot's own states would overwrite what the next session says as it
        forger = zenoh.open(zenoh_config(robot_config(f"tcp/127.0.0.1:{port}", "spot", "spot-secret")))
        try:
            forger.put(wire.key("base", "state"), wire.encode({"pose": [9, 9, 0], "capabilities": ["arm"]}))
            forger.put(wire.key("spot", "state"), wire.encode({"pose": [1, 2, 0], "marker": "own"}))
            assert wait_for(lambda: station.document()["robots"].get("spot", {}).get("pose") == [1, 2, 0], 5)
            assert "base" not in station.document()["robots"], "the forged state was dropped"
        finally:
            forger.close()
    finally:
        link.stop()
        station.stop()


def test_over_tls_a_robot_talks_to_its_station_and_no_other(tmp_path):
    """The station's certificate from the mission's CA: a robot given that CA joins; a
    robot given another CA refuses the station (it is not the one it was told of)."""
    import zenoh

    from teleop_fleet.certs import make_station_certificates
    from teleop_fleet.zenoh_config import robot_config, zenoh_config

    files = make_station_certificates(tmp_path / "station")
    other = make_station_certificates(tmp_path / "other")
    port = free_port()
    station = Station(f"tls/127.0.0.1:{port}", tls=files).start()
    spot = Robot("spot")
    link = FleetLink(spot, FleetSettings(f"tls/localhost:{port}", "spot", ca=files.ca, period=0.1))
    link.start()
    try:
        spot.add_place(0, 1.0, 1.0)
        assert wait_for(lambda: len(_applied(station, "spot")) == 1, 20), "the robot with the station's CA joins"
        with pytest.raises(zenoh.ZError):
            zenoh.open(zenoh_config(robot_config(f"tls/localhost:{port}", "spot", ca=other.ca)))
    finally:
        link.stop()
        station.stop()
    with pytest.raises(ValueError, match="loopback only"):
        Station("tcp/0.0.0.0:7447")  # without TLS, never beyond this machine


def test_over_the_good_4g_profile_every_change_arrives_once_in_order():
    """The robot's link to the station over UDP through the test network's good-4G
    profile (30 ms each way, jitter, 0.5 % loss): a change the link loses is asked for
    again from the robot's log; each arrives once, in order, and late by the link."""
    from teleop_netlab.impaired_link import ImpairedLink

    port = free_port()
    station = Station(f"udp/127.0.0.1:{port}").start()
    with ImpairedLink(("127.0.0.1", port), "good-4g", seed=3) as net:
        spot = Robot("spot")
        link = _link(spot, net.port, proto="udp")
        try:
            for i in range(200):
                spot.add_place(i, i * 0.1, 0.0)
                if i % 20 == 0:  # the graph grows as the robot explores, not all at once
                    assert wait_for(lambda n=i: link.log.last >= n + 1, 5)
            assert wait_for(lambda: len(_applied(station, "spot")) == 200, 30), len(_applied(station, "spot"))
            assert _applied(station, "spot") == list(range(1, 201))
            lag = station.stats()["lag_ms"]
            assert lag["p50"] >= 25.0, ("the link's delay is in the path", lag)
            assert net.up.packets > 0 and net.down.packets > 0
        finally:
            link.stop()
    station.stop()


def test_the_fleet_bench_measures_a_station_in_its_own_process():
    """`teleop bench fleet`'s parts, short: the figures come from a real station process
    and real links through a region's router (every change the robots made applied at the
    station), and the allocation runs."""
    import math

    from teleop_benchmarks import fleet

    times = fleet.allocation_times(robots_list=(2, 20), places_list=(500,), repeats=1)
    assert set(times) == {"allocate_2x500_ms", "allocate_all_2x500_ms", "allocate_20x500_ms", "allocate_all_20x500_ms"}
    # The robots join a region's router, which joins the station's (federation).
    run = fleet.station_under_load(3, 4.0, relay=True)
    name = "station_3_robots_through_a_relay"
    # Three robots, a place every 2 s each (and an object with the first): all of it applied.
    assert run[f"{name}.changes_applied"] >= 3 * 3, run
    assert math.isfinite(run[f"{name}.change_to_station_ms"]["p50"])
    # The robots dialled the relay's port only: what the station applied came through it (a
    # process of its own, measured; its CPU over 4 s may be under the clock's 10 ms tick).
    assert run[f"{name}.bytes_per_minute_per_robot"] > 0 and run[f"{name}.relay_rss_mb_max"] > 10, run

"""The Behavior-Oriented Situational Graph: recording, affordances, JSON, planning."""

import json

import numpy as np
import pytest

from sgraph_link import affordances, planning
from sgraph_link.graph import FRONTIER, PLACE, SituationalGraph
from sgraph_link.grid import FREE, OCCUPIED, UNKNOWN, Grid, frontiers, plan_path
from sgraph_link.recording import GraphRecorder, RecorderSettings
from teleop_hardware.robot import DetectedObject, LocalGrid, PerceptionEvent

RES = 0.1


def world_map() -> Grid:
    """A 10 x 10 m room (x, y in -1..9) with one opening in its west wall at y 3..5."""
    g = Grid.empty(-3.0, -3.0, 14.0, 14.0, RES)
    r, c = np.mgrid[0 : g.shape[0], 0 : g.shape[1]]
    x, y = g.centre(r, c)
    inside = (x > -1) & (x < 9) & (y > -1) & (y < 9)
    wall = (~inside) & (x > -1.2) & (x < 9.2) & (y > -1.2) & (y < 9.2)
    g.cells[inside] = FREE
    g.cells[wall] = OCCUPIED
    opening = (x <= -1) & (x > -1.2) & (y > 3) & (y < 5)
    g.cells[opening] = FREE  # beyond it: unknown
    return g


def event(world: Grid, x, y, objects=(), half=2.0, t=0.0) -> PerceptionEvent:
    """What a robot at (x, y) would perceive: the world within `half` metres, the rest unknown."""
    local = Grid.empty(x - half, y - half, 2 * half, 2 * half, RES)
    r, c = np.mgrid[0 : local.shape[0], 0 : local.shape[1]]
    lx, ly = local.centre(r, c)
    wr, wc = world.index(lx, ly)
    ok = world.inside(wr, wc)
    local.cells[ok] = world.cells[wr[ok], wc[ok]]
    return PerceptionEvent(t, np.array([x, y, 0.0]), list(objects), LocalGrid(local.x0, local.y0, RES, local.cells))


def fig3_graph() -> GraphRecorder:
    """The paper's Fig. 3, built from perception events as the robot drives n1 -> n2 -> n3 -> n4."""
    w = world_map()
    rec = GraphRecorder(settings=RecorderSettings(map_origin=(-3.0, -3.0), map_size=(14.0, 14.0)))
    container = DetectedObject("container_1", "chemical_container", np.array([6.0, 2.0, 0.8]))
    door = DetectedObject("door_1", "door", np.array([8.0, 8.0, 1.0]), {"open": False})
    rec.record(event(w, 0.0, 0.0, t=0))
    rec.record(event(w, 0.0, 1.0, t=1))  # 1 m on: still n1
    rec.record(event(w, 0.0, 4.0, t=2))  # n2: sees the opening to the west
    rec.record(event(w, 4.0, 4.0, [container], t=3))  # n3
    rec.record(event(w, 4.0, 8.0, [door], t=4))  # n4
    return rec


def test_fig3_example_from_events():
    rec = fig3_graph()
    sg = rec.graph
    places = sg.nodes(PLACE)
    assert places == ["p0", "p1", "p2", "p3"]  # n1..n4
    assert [sg.xy(p) for p in places] == [(0, 0), (0, 4), (4, 4), (4, 8)]
    go = {(u, v) for u, v, k, _ in sg.edges() if k == "goTo" and sg.node(v)["kind"] == PLACE}
    assert go == {("p0", "p1"), ("p1", "p0"), ("p1", "p2"), ("p2", "p1"), ("p2", "p3"), ("p3", "p2")}
    fr = sg.nodes(FRONTIER)
    assert len(fr) == 1 and sg.node(fr[0])["source"] == "p1"
    fx, fy = sg.xy(fr[0])
    assert -1.3 < fx < -0.5 and 3.0 < fy < 5.0  # at the opening
    behaviors = {(u, v, k) for u, v, k, _ in sg.edges() if sg.node(v)["kind"] != PLACE}
    assert behaviors == {("p1", fr[0], "goTo"), ("p2", "container_1", "requestTeleop"), ("p3", "door_1", "openDoor")}
    assert sg.node("p2")["objects"] == ["container_1"] and sg.node("p3")["objects"] == ["door_1"]
    assert sg.node("p1")["grid"].shape == (40, 40)


def test_json_round_trip_is_lossless():
    sg = fig3_graph().graph
    text = sg.to_json()
    back = SituationalGraph.from_json(text)
    assert back.to_json() == text
    assert back.node("p1")["grid"] == sg.node("p1")["grid"]
    assert sorted(back.g.edges(keys=True, data=True), key=str) == sorted(sg.g.edges(keys=True, data=True), key=str)
    assert back.add_place(9, 9) == "p4"  # the id counters survive too
    with pytest.raises(ValueError):
        SituationalGraph.from_dict({"nodes": [], "edges": []})
    json.loads(text)  # strict JSON


def test_two_metre_rule():
    w = world_map()
    rec = GraphRecorder(settings=RecorderSettings(map_origin=(-3.0, -3.0), map_size=(14.0, 14.0)))
    rec.record(event(w, 1.0, 1.0))
    assert rec.record(event(w, 1.0, 2.95)).new_place is None  # 1.95 m: the same place
    res = rec.record(event(w, 1.0, 3.05))  # 2.05 m from p0: a new place
    assert res.new_place == "p1" and rec.graph.g.has_edge("p0", "p1", key="goTo")
    assert rec.record(event(w, 1.0, 2.2)).place == "p1"  # the nearest place wins
    assert len(rec.graph.nodes(PLACE)) == 2


def test_a_door_once_open_loses_its_open_door_edge():
    rec = fig3_graph()
    rec.graph.node("door_1")["extra"]["open"] = True
    rec.refresh()
    assert not rec.graph.g.edges["p3", "door_1", "openDoor"]["valid"]
    assert ("p3", "door_1", "openDoor") not in {(u, v, k) for u, v, k, _ in rec.graph.edges()}


class DoorRobot:
    """Only what the openDoor behaviour touches: a door that opens, or the robot's refusal."""

    def __init__(self, progress):
        self.progress, self.asked = progress, []

    def stop_base(self):
        pass

    def open_door(self, door_id, position=None):
        self.asked.append((door_id, position))

    def door_progress(self, door_id):
        return self.progress.pop(0) if len(self.progress) > 1 else self.progress[0]


def test_the_open_door_behaviour_waits_for_the_robot_and_fails_with_its_reason():
    from sgraph_link.behaviors import DONE, FAILED, RUNNING, OpenDoor

    robot = DoorRobot(["opening", "opening", "open"])
    b = OpenDoor(robot, "door_1", position=(1.0, 2.0, 1.0), duration=0.5)
    assert [b.tick(t) for t in (0.0, 0.6, 0.7, 0.8)] == [RUNNING, RUNNING, DONE, DONE]
    assert robot.asked == [("door_1", (1.0, 2.0, 1.0))]  # shown where the door is, asked once
    stalled = OpenDoor(DoorRobot(["opening", "failed: the robot says STATUS_STALLED"]), "door_1", duration=0.5)
    assert [stalled.tick(t) for t in (0.0, 0.1)] == [RUNNING, FAILED]
    assert "STATUS_STALLED" in stalled.failure
    slow = OpenDoor(DoorRobot(["opening"]), "door_1", duration=0.5, timeout=5.0)
    assert slow.tick(0.0) == RUNNING and slow.tick(6.0) == FAILED and "not open" in slow.failure


def hand_built() -> SituationalGraph:
    """A(0,0) B(3,0) C(3,4) D(0,4); a hazard H at B, frontiers F1 (narrow, near C) and F2 (wide, at D)."""
    sg = SituationalGraph()
    for name, (x, y) in {"A": (0, 0), "B": (3, 0), "C": (3, 4), "D": (0, 4)}.items():
        sg.add_place(x, y, node_id=name)
    for u, v, c in (("A", "B", 3), ("B", "C", 4), ("A", "D", 4), ("D", "C", 5)):
        sg.add_behavior(u, v, "goTo", c)
        sg.add_behavior(v, u, "goTo", c)
    sg.add_object("H", "bottle", (3.5, 0.5, 0.8), seen_from="B")
    sg.add_behavior("B", "H", "requestTeleop", 2.0, ["H"], rule="h4", reward=50)
    f1 = sg.add_frontier(3.5, 4.5, size=10, width=0.5, source="C")
    f2 = sg.add_frontier(-0.5, 4.5, size=40, width=3.0, source="D")
    sg.add_behavior("C", f1, "goTo", 1.0, rule="h1", reward=12)
    sg.add_behavior("D", f2, "goTo", 1.0, rule="h1", reward=12)
    return sg


def test_dijkstra_plan_matches_the_hand_calculation():
    sg = hand_built()
    steps = planning.plan(sg, "A", "f0")
    assert steps == [("A", "B", "goTo"), ("B", "C", "goTo"), ("C", "f0", "goTo")]  # 3 + 4 + 1 = 8 (via D: 10)
    assert planning.plan_cost(sg, steps) == 8.0
    sg.set_valid("B", "C", "goTo", False)  # an invalid edge is not travelled
    assert planning.plan(sg, "A", "f0") == [("A", "D", "goTo"), ("D", "C", "goTo"), ("C", "f0", "goTo")]


def test_job_selection_matches_the_hand_calculation():
    sg = hand_built()
    # fast: H 50 - (3 + 2) = 45; f0 12 * 0.5 - (7 + 1) = -2; f1 12 * 3 - (4 + 1) = 31.
    jobs = {j.target: j for j in planning.jobs(sg, "A", "fast")}
    assert jobs["H"].value == pytest.approx(45) and jobs["f0"].value == pytest.approx(-2)
    assert jobs["f1"].value == pytest.approx(31)
    assert planning.select_job(sg, "A", "fast").target == "H"
    sg.node("H")["status"] = "handled"
    sg.set_valid("B", "H", "requestTeleop", False)
    # With the hazard handled, fast mode goes for the wide frontier ...
    assert planning.select_job(sg, "A", "fast").target == "f1"
    # ... thorough mode (every frontier alike, distance counts double) for the near one from C:
    # f0 12 - 2 * (0 + 1) = 10 against f1 12 - 2 * (9 + 1) = -8.
    assert planning.select_job(sg, "C", "thorough").target == "f0"
    assert planning.select_job(sg, "C", "fast").target == "f1"  # 36 - 10 = 26 > 6 - 1 = 5


def test_a_new_rule_needs_no_code(tmp_path):
    rules = tmp_path / "rules.toml"
    rules.write_text(
        (affordances.DEFAULT_RULES.read_text())
        + """
[[rule]]
name = "h5"
description = "a waste box: worth a look"
target = "object"
labels = ["waste_box"]
behavior = "requestTeleop"
cost = 1.0
reward = 5.0
"""
    )
    w = world_map()
    rec = GraphRecorder(
        rules=affordances.load(rules), settings=RecorderSettings(map_origin=(-3.0, -3.0), map_size=(14.0, 14.0))
    )
    rec.record(event(w, 4, 4, [DetectedObject("box", "waste_box", np.array([5.0, 4.0, 0.0]))]))
    e = rec.graph.g.edges["p0", "box", "requestTeleop"]
    assert e["rule"] == "h5" and e["reward"] == 5.0
    with pytest.raises(ValueError):
        bad = tmp_path / "bad.toml"
        bad.write_text('[[rule]]\nname = "x"\ntarget = "place"\nbehavior = "goTo"\n')
        affordances.load(bad)


def test_frontiers_and_paths_on_a_grid():
    w = world_map()
    fs = frontiers(w, clearance=0.35, min_cells=3)
    assert len(fs) == 1 and fs[0].x < -1.0 and 3 < fs[0].y < 5
    path = plan_path(w, (0.0, 0.0), (8.0, 8.0))
    assert path is not None and path[-1] == (8.0, 8.0)
    w.cells[w.index(np.full(200, 4.0), np.linspace(-1.0, 8.0, 200))] = OCCUPIED  # a wall with a 1 m gap
    assert plan_path(w, (0.0, 0.0), (8.0, 8.0)) is not None
    w.cells[w.index(np.full(20, 4.0), np.linspace(8.0, 9.0, 20))] = OCCUPIED  # closed
    assert plan_path(w, (0.0, 0.0), (8.0, 8.0)) is None
    assert (w.cells == UNKNOWN).any()


@pytest.mark.parametrize(
    "capabilities, requests",
    [
        ({"arm": True, "gripper": True, "doors": True}, {"bottle_1", "person_1"}),
        ({"arm": False, "gripper": False, "doors": False}, {"person_1"}),
    ],
)
def test_a_robot_is_offered_only_the_jobs_it_can_do(capabilities, requests):
    """A chemical container asks for the operator to carry it with the arm: a base without
    one asks only for the person; a robot without doors gets no job to open one."""
    from sgraph_link import affordances
    from sgraph_link.graph import SituationalGraph

    sg = SituationalGraph()
    place = sg.add_place(1.0, 1.0)
    for obj, label, extra in (
        ("bottle_1", "bottle", {}),
        ("person_1", "person", {}),
        ("door_1", "door", {"open": False}),
    ):
        sg.add_object(obj, label, (1.5, 1.5, 0.0), extra, seen_from=place)
    rules = affordances.for_robot(affordances.load(), capabilities)
    afforded = affordances.evaluate(sg, place, rules)
    asked = {a.target for a in afforded if a.behavior == "requestTeleop"}
    assert asked == requests
    assert any(a.behavior == "openDoor" for a in afforded) == capabilities["doors"]

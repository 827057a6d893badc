"""The autonomy in the simulated drug lab, with no operator: it explores, finds the
hazards and asks for the operator; answers come straight to the authority."""

import math

import pytest

from sgraph_link.authority import AUTONOMY, NOBODY
from sgraph_link.autonomy import Autonomy, run_offline
from sgraph_link.graph import FRONTIER, OBJECT, PLACE
from sgraph_link.handover import Handover
from sim.robot import SimRobot


@pytest.fixture
def lab():
    robot = SimRobot()
    yield robot
    robot.close()


def test_explores_finds_the_hazards_and_asks_for_each(lab, tmp_path):
    handover = Handover(long_loss_after=1e9)
    from sgraph_link.timeline import Timeline

    handover.timeline = Timeline(tmp_path / "timeline.jsonl")
    auto = Autonomy(lab, handover)
    handover.event("start_autonomy", "test", level=1)
    asked = []
    sim_time = 0.0
    while sim_time < 500:
        sim_time += run_offline(lab, auto, 5.0, until=lambda: handover.state.pending is not None)
        req = handover.state.pending
        if req is not None:
            asked.append(req.object)
            if auto.graph.node(req.object)["label"] == "person":
                handover.event("decline", "operator", id=req.id)
            else:
                handover.event("accept", "operator", id=req.id)
                assert handover.commander == "operator"
                lab.run_for(1.0)  # the operator's intervention
                handover.event("release", "operator", level=1)
        if auto.idle_reason == "nothing worth doing" and handover.commander == AUTONOMY:
            break
    g = auto.graph
    assert set(asked) == {"bottle_1", "bottle_2", "person_1"}, asked
    assert {"bottle_1", "bottle_2", "person_1"} <= set(g.nodes(OBJECT))
    assert len(g.nodes(PLACE)) >= 8
    assert g._counters[FRONTIER] >= 5 and not g.nodes(FRONTIER)  # frontiers were found, then explored
    assert g.node("bottle_1")["status"] == "handled" and g.node("person_1")["status"] == "declined"
    # After each release the autonomy carried on with a new job.
    entries = handover.timeline.entries
    releases = [i for i, e in enumerate(entries) if e.get("event") == "release" and e["accepted"]]
    assert len(releases) == 2
    for i in releases:
        assert any(e["kind"] == "job" for e in entries[i + 1 :])
    # Every place stays at least 2 m from every other (the 2 m rule, in the real lab).
    places = [g.xy(p) for p in g.nodes(PLACE)]
    assert min(math.dist(a, b) for i, a in enumerate(places) for b in places[i + 1 :]) > 2.0 - 1e-6
    assert len((tmp_path / "timeline.jsonl").read_text().splitlines()) == len(entries)


def test_a_long_comms_loss_sends_it_back_to_the_last_good_node(lab):
    handover = Handover(long_loss_after=3.0)
    # A radio shadow behind the partition: the link is good only in the hall.
    auto = Autonomy(lab, handover, link_ok=lambda: lab.state().base_pose[0] < 13.8)
    handover.event("start_autonomy", "test", level=1)
    in_back_room = lambda: lab.state().base_pose[0] > 15.0  # noqa: E731
    sim_time = 0.0
    while not in_back_room() and sim_time < 400:
        sim_time += run_offline(lab, auto, 5.0, until=lambda: in_back_room() or handover.state.pending is not None)
        req = handover.state.pending
        if req is not None:
            handover.event("decline", "operator", id=req.id)
    assert in_back_room(), "the autonomy never went through the back door"
    good = auto.last_good_place
    gx, gy = auto.graph.xy(good)
    assert gx < 13.8
    handover.event("operator_lost", "heartbeat")
    x_lost = lab.state().base_pose[0]
    run_offline(lab, auto, 2.0)  # a short loss: the robot holds
    assert handover.commander == NOBODY
    assert abs(lab.state().base_pose[0] - x_lost) < 0.3
    run_offline(
        lab,
        auto,
        60.0,
        until=lambda: (
            handover.state.returning is False and handover.commander == NOBODY and handover.state.link == "long"
        ),
    )
    x, y, _ = lab.state().base_pose
    assert math.hypot(x - gx, y - gy) < 0.6, f"stopped at ({x:.2f}, {y:.2f}), last good node {good} at ({gx}, {gy})"
    events = [e["event"] for e in handover.timeline.entries if e["kind"] == "authority" and e["accepted"]]
    assert events[-3:] == ["operator_lost", "long_loss", "arrived_home"]
    handover.event("operator_back", "heartbeat")
    assert handover.commander == AUTONOMY  # it was the autonomy's: it carries on


def test_a_failed_approach_to_a_hazard_is_tried_again_later_a_few_times(lab):
    """One stalled approach must not hide a chemical (or a person) for good: the target is
    set aside for a while, then tried again, at most a few times."""
    from sgraph_link.autonomy import JOB_TRIES, RETRY_AFTER_S

    handover = Handover(long_loss_after=1e9)
    auto = Autonomy(lab, handover)
    handover.event("start_autonomy", "test", level=1)
    run_offline(lab, auto, 60.0, until=lambda: "bottle_1" in auto.graph.g)
    assert "bottle_1" in auto.graph.g
    lab.command_base = lambda *a, **k: None  # the base takes no command now: every drive stalls

    def failures():
        done = [e for e in handover.timeline.entries if e["kind"] == "job_done" and e["target"] == "bottle_1"]
        return sum(e["status"] in ("failed", "unreachable") for e in done)

    failed_at, t_end = [], lab.state().time + JOB_TRIES * (RETRY_AFTER_S + 15.0) + 20.0
    while lab.state().time < t_end:
        run_offline(lab, auto, t_end - lab.state().time, until=lambda: failures() > len(failed_at))
        if failures() > len(failed_at):
            failed_at.append(lab.state().time)  # on the robot's clock
    assert len(failed_at) == JOB_TRIES, failed_at
    assert all(b - a >= RETRY_AFTER_S for a, b in zip(failed_at, failed_at[1:])), failed_at
    assert handover.state.pending is None and auto.graph.node("bottle_1")["status"] == "new"


def test_the_scan_sees_the_wall_free_up_to_it_and_nothing_behind_it(lab):
    """The lidar's local grid from the start by the west wall (x = 0, 0.2 m thick): the
    cells between the robot and the wall free, the cell at its face occupied, the cells
    behind it unknown; and more walls and floor seen all round."""
    from sim.perception import SimPerception

    grid = SimPerception(lab).perceive().grid
    x, y = lab.state().base_pose[:2]
    row = int((y - grid.y0) // grid.resolution)
    col = lambda wx: int((wx - grid.x0) // grid.resolution)  # noqa: E731
    along = grid.cells[row]
    assert (along[col(0.25) : col(x - 0.5)] == 0).all(), along[col(0.25) : col(x - 0.5)]  # free up to the wall
    assert along[col(0.1)] == 100  # its face (x = 0.1)
    assert (along[: col(-0.3)] == -1).all()  # behind it: never seen
    assert (grid.cells == 100).sum() > 100 and (grid.cells == 0).sum() > 1000

"""The mission rehearsal through the real stack (server, autonomy, the real page in
headless Chromium with an emulated Quest 3, the pty pedal): the bottles gripped through
clutch control and carried to the waste box, with the pedal unplugged mid-drive and the
operator's link dropped mid-carry on the way; a person in a headset answering the
autonomy; the same mission with the sim behind the Spot API; and the fleet's, a Spot and
a robot of another make joined to one station."""

import json

import pytest

from teleop_rehearsals.mission import MissionConfig, run
from teleop_rehearsals.report import safety_and_link_holds
from teleop_rehearsals.work_folder import work_folder


def test_a_rehearsals_working_folder_goes_when_it_ends_and_stays_where_it_stopped_on_an_error():
    """Removed after a rehearsal that ended well; kept after one that ended on an error or
    stopped on an exception (its path in the log)."""
    kept = []
    for outcome in ("well", "error", "exception"):
        report: dict = {}
        try:
            with work_folder("teleop-test-rehearsal-", report) as work:
                (work / "pedal").write_text("a link")
                kept.append(work)
                if outcome == "error":
                    report["error"] = "RuntimeError: the bottle fell"
                if outcome == "exception":
                    raise RuntimeError("the sim died")
        except RuntimeError:
            pass
    try:
        assert [w.exists() for w in kept] == [False, True, True]
    finally:
        for w in kept[1:]:
            (w / "pedal").unlink()
            w.rmdir()


def test_brief_link_holds_are_told_apart_from_safety_events():
    def ev(t, name):
        return {"time": t, "event": name, "source": "s"}

    handovers = [
        ev(1, "operator_lost"),
        ev(1.5, "operator_back"),  # a late heartbeat
        ev(10, "operator_lost"),
        ev(14, "long_loss"),
        ev(30, "operator_back"),  # a real loss
        ev(40, "estop"),
        ev(50, "operator_lost"),
    ]  # and one never back
    safety, holds = safety_and_link_holds(handovers, long_loss_after=4.0)
    assert [h["held_s"] for h in holds] == [0.5]
    assert [h["event"] for h in safety] == ["long_loss", "estop", "operator_lost"]


def test_the_whole_mission(tmp_path):
    """Both bottles into the box (one asked for, one teleoperation first with a level-2
    hand-back), the person found and declined; on the way with the first bottle, both
    faults: the pedal unplugged mid-drive and the operator's link dropped mid-carry. The
    record of it all gives the same figures again."""
    cfg = MissionConfig(
        out_dir=tmp_path,
        until="hazards",  # the lab's last frontiers after the person are the autonomy's alone
        time_limit=900,
        faults=("unplug-pedal", "drop-link"),
        record=True,
    )
    report = run(cfg)
    assert "error" not in report, report.get("error")
    assert report["bottles_in_box"] == {"bottle_1": True, "bottle_2": True}
    # Each grasp was checked; a miss is tried again, at most three times, and counted.
    assert set(report["grasp_attempts"]) == {"bottle_1", "bottle_2"}
    assert all(1 <= n <= 3 for n in report["grasp_attempts"].values()), report["grasp_attempts"]
    assert {"bottle_1", "bottle_2", "person_1"} <= set(report["hazards_found"])
    assert report["hazards_found"]["person_1"]["status"] == "declined"
    events = [h["event"] for h in report["handovers"]]
    # The autonomy found the first bottle and asked; the operator accepted, worked and handed back.
    for ev in ("start_autonomy", "request_teleop", "accept", "release", "decline", "take_over"):
        assert ev in events, events
    assert events.count("request_teleop") >= 2
    assert events.index("request_teleop") < events.index("accept") < events.index("release")
    assert any(h["event"] == "release" and h["level"] == 2 for h in report["handovers"])
    # Pedal unplugged mid-drive: zero commanded within the pedal's timeout (0.2 s) and a
    # late tick or two, and the base stopped promptly in the robot's own time (physics that
    # a busy machine cannot run in real time stretches the wall-clock stop, not this one).
    unplug = report["fault_results"]["unplug-pedal"]
    assert unplug["moving_before_m_s"] > 0.1, unplug
    assert unplug["zero_commanded_after_s"] is not None and unplug["zero_commanded_after_s"] < 1.0, unplug
    assert unplug["stopped"] and unplug["stopped_after_sim_s"] < 1.0, unplug
    # Link dropped mid-carry: held at once, the long loss sent the robot to the last good
    # node, and the operator resumed on reconnect.
    drop = report["fault_results"]["drop-link"]
    assert drop["noticed"] and drop["held_on_loss"] and drop["returned_home"]
    assert drop["bottle_still_held"], "the arm must hold the bottle through the link loss"
    i_long = events.index("long_loss")
    assert "arrived_home" in events[i_long:] and "operator_back" in events[i_long:]
    assert report["commander_conflicts"] == 0
    # The one safety event is the long loss the dropped link made.
    assert [e["event"] for e in report["safety_events"]] == ["long_loss"], report["safety_events"]
    # The emulated headset shares two cores with the server and the sim: a late heartbeat
    # may hold the robot for a moment, and then it must go on by itself.
    assert all(h["held_s"] < 3.0 for h in report["link_holds"]), report["link_holds"]
    assert report["time_per_level_s"]["level 4 (operator)"] > 10
    logged = [json.loads(line) for line in (tmp_path / "timeline.jsonl").read_text().splitlines()]
    accepted = [e for e in logged if e["kind"] == "authority" and e["accepted"]]
    assert len(accepted) >= len(report["handovers"])  # every handover is in the timeline file
    # The report, as data and as a page with the map.
    assert json.loads((tmp_path / "report.json").read_text())["mission"] == "drug-lab"
    assert "Timeline of authority" in (tmp_path / "report.html").read_text()
    assert (tmp_path / "map.png").stat().st_size > 20000
    # The same figures again from the mission's record alone (teleop replay).
    from teleop_recording.manifest import verify
    from teleop_rehearsals.replay import replay

    (record,) = (tmp_path / "record").iterdir()
    assert verify(record) == []
    again = replay(record, tmp_path / "replay")
    replayed = [h["event"] for h in again["handovers"]]
    assert replayed[: len(events)] == events, (replayed, events)  # then the page closing
    assert {k: v["status"] for k, v in again["hazards_found"].items()} == {
        k: v["status"] for k, v in report["hazards_found"].items()
    }
    assert abs(again["distance_driven_m"] - report["distance_driven_m"]) < 0.1 * report["distance_driven_m"] + 0.2
    level4 = "level 4 (operator)"
    assert abs(again["time_per_level_s"][level4] - report["time_per_level_s"][level4]) < 3.0


def test_a_person_in_a_headset_answers_the_autonomy_over_https(tmp_path, capsys):
    """`teleop mission --operator person`: the server on HTTPS, the autonomy at level 1, and
    a headset client (the real aiortc peer) that accepts the first request and hands back."""
    import asyncio
    import threading

    from helpers import until, wait_for

    from teleop_clients.python_client import TeleopClient, hand
    from teleop_server.serve import free_port

    port, token = free_port(), "officer-1"
    cfg = MissionConfig(
        out_dir=tmp_path / "mission",
        operator="person",
        host="127.0.0.1",
        port=port,
        token=token,
        state_dir=tmp_path,
        loopback_ice=True,
        eye_size=240,
        time_limit=120,
    )
    box, stop = {}, threading.Event()
    mission = threading.Thread(target=lambda: box.update(report=run(cfg, stop)), daemon=True)
    mission.start()

    async def person():
        url = f"https://127.0.0.1:{port}"
        assert await until(lambda: f"{url}/?token={token}" in capsys.readouterr().out, 60), "no banner"
        c = TeleopClient(url, token, name="officer", verify=False)
        await c.connect()
        assert await until(lambda: c.events_of("handover_request"), 55), "the autonomy never asked"
        req = c.events_of("handover_request")[0]
        c.send_control({"type": "handover_answer", "request": req["id"], "answer": "accept"})
        assert await until(lambda: any(e.get("event") == "accept" for e in c.events_of("authority")), 10)
        for _ in range(90):  # the officer looks around for a second and a half, hands still
            c.send_pose(right=hand([0.2, 1.2, -0.4]), head={"p": [0, 1.6, 0], "q": [0, 0, 0, 1]})
            await asyncio.sleep(1 / 60)  # a headset sends at its frame rate: the server sees a real peer's pacing
        c.send_control({"type": "release_to_autonomy", "level": 1})
        assert await until(lambda: any(e.get("event") == "release" for e in c.events_of("authority")), 10)
        decoded = c.decoded
        await c.close()
        return req, decoded

    req, decoded = asyncio.run(person())
    assert decoded > 10, "the headset must have seen the video"

    def home_after_release() -> bool:  # the mission's timeline file, as it is written
        lines = (tmp_path / "mission" / "timeline.jsonl").read_text().splitlines()
        events = [e.get("event") for e in map(json.loads, lines) if e.get("kind") == "authority"]
        return "release" in events and "arrived_home" in events[events.index("release") :]

    wait_for(home_after_release, 60, period=0.5)
    stop.set()  # as Ctrl-C would
    mission.join(timeout=60)
    report = box["report"]
    assert report["ended"] == "stopped" and "error" not in report
    assert req["object"] in report["hazards_found"]
    events = [h["event"] for h in report["handovers"]]
    assert events.index("request_teleop") < events.index("accept") < events.index("release")
    assert report["time_per_level_s"]["level 4 (operator)"] > 1.0
    assert report["time_per_level_s"]["level 1 (autonomy)"] > 3.0 and report["distance_driven_m"] > 1.0
    # The person closed the page: the robot held, and after the long loss went back to
    # the last good node and waited there.
    after = events[events.index("release") :]
    assert "operator_lost" in after and after.index("operator_lost") < after.index("long_loss") < after.index(
        "arrived_home"
    )
    assert (tmp_path / "mission" / "report.html").exists() and (tmp_path / "mission" / "map.png").exists()


def test_the_fleets_mission_a_spot_through_its_api_and_a_robot_of_another_make_without_an_arm(tmp_path):
    """`teleop mission drug-lab --robots spot,ros2`: the Spot (the sim in its own process
    behind the Spot API, the server on the Spot backend through the unmodified SDK, as with
    a real robot) and `teleop sim ros2`'s wheeled base (no arm, over DDS, in its own
    process) each in a copy of the lab, both joined to one station. The operator powers the
    Spot on from the page and releases it to the autonomy. The base explores and asks about
    the person it finds (declined at the fleet console, through the station), never about a
    bottle (nothing to grasp with), and opens no door; the Spot carries both bottles through
    its API, whichever robot saw them first, and is not asked about a person the base's
    operator already answered. A report per robot and one for the mission, its map the
    station's."""
    from teleop_rehearsals import fleet_mission

    report = fleet_mission.run(MissionConfig(out_dir=tmp_path, until="hazards", time_limit=600), ("spot", "ros2"))
    assert "error" not in report, report.get("error")
    assert report["bottles_in_box"] == {"bottle_1": True, "bottle_2": True}
    found = report["hazards_found"]
    assert {"bottle_1", "bottle_2", "person_1"} <= set(found), found
    assert found["person_1"]["status"] == "declined"
    assert all(found[b]["status"] in ("handled", "declined") for b in ("bottle_1", "bottle_2")), found
    assert {h["found_by"] for h in found.values()} <= {"spot", "ros2"}, found
    base, spot = (json.loads((tmp_path / n / "report.json").read_text()) for n in ("ros2", "spot"))
    assert base["robot"] == "ros2" and spot["robot"] == "spot"
    # Nothing commanded the Spot before the operator took it and released it to the autonomy.
    events = [h["event"] for h in spot["handovers"]]
    assert events[0] == "take_over" and events.index("release") < events.index("request_teleop"), events
    assert events.index("request_teleop") < events.index("accept") < len(events) - 1 - events[::-1].index("release")
    assert spot["distance_driven_m"] > 1.0
    assert spot["spot_api"]["arm_trajectories_taken"] > 50 and spot["spot_api"]["fault"] is None, spot["spot_api"]
    assert "powers the Spot on" in " ".join(e["text"] for e in report["narrative"] + spot["narrative"])
    asked = [h for h in base["handovers"] if h["event"] == "request_teleop"]
    asked_spot = [h["reason"] for h in spot["handovers"] if h["event"] == "request_teleop"]
    assert all("bottle" not in h["reason"] for h in asked), "the base is never asked to carry a bottle"
    # The person was asked about once in the fleet: by whichever robot reached it first.
    people = [r for r in [h["reason"] for h in asked] + asked_spot if "person" in r]
    assert len(people) == 1, people
    if found["person_1"]["found_by"] == "ros2":
        declined = [h for h in base["handovers"] if h["event"] == "decline"]
        assert declined and declined[0]["source"].startswith("station"), base["handovers"]
        assert report["robots"]["ros2"]["declined_at_the_station"] == 1
    base_jobs = [json.loads(line) for line in (tmp_path / "ros2" / "timeline.jsonl").read_text().splitlines()]
    assert not [e for e in base_jobs if e["kind"] == "job" and e["behavior"] == "openDoor"], "it has no door behaviour"
    assert report["robots"]["ros2"]["distance_driven_m"] > 5.0 and report["robots"]["spot"]["places"] > 3
    assert report["station"]["changes_applied"] > 50
    assert (tmp_path / "map.png").stat().st_size > 20000
    assert (tmp_path / "spot" / "report.html").exists() and (tmp_path / "ros2" / "report.html").exists()


def test_a_base_without_an_arm_carries_no_bottle():
    with pytest.raises(ValueError, match="no arm"):
        MissionConfig(robot="ros2")  # the bottles by default: nothing to carry them with


def test_a_fleet_is_a_spot_beside_the_base_with_the_scripted_operator():
    from teleop_rehearsals import fleet_mission

    with pytest.raises(ValueError, match="robots: one of"):
        fleet_mission.run(MissionConfig(), ("ros2", "ros2"))
    with pytest.raises(ValueError, match="scripted operator"):
        fleet_mission.run(MissionConfig(operator="person"), ("sim", "ros2"))

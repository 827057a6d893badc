"""`teleop mission drug-lab --robots spot,ros2`: the field experiment with two robots of
two makes and one control station.

The Spot (the sim in this process, or behind the Spot API in its own) and the wheeled
base of another make without an arm (`teleop sim ros2` over DDS) each explore a copy of
the lab in a sim of their own (two processes cannot share one physics world; the robots
never meet), each with its own server and autonomy, both joined to the station (a Zenoh
router in this process). The station merges their graphs, gives each a job no other
holds, and tells each robot what the others found: a bottle the base saw is a request
to the Spot, which has the arm. The scripted operator wears the headset on the Spot and
carries the bottles; the base's requests (the person) it answers at the fleet console,
through the station. A report per robot and one for the mission.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import time
from pathlib import Path

from teleop_rehearsals import mission as single
from teleop_rehearsals.report import mission_figures, write_report
from teleop_rehearsals.work_folder import work_folder

FLEETS = (("sim", "ros2"), ("spot", "ros2"))


class FleetConsoleOperator:
    """The scripted operator at the fleet console: the requests of the robots it does not
    wear the headset on, answered through the station's API (as a click on the console's
    request does); and whether those robots are done."""

    def __init__(self, station_url: str, token: str, robots: dict, cfg, mlog):
        self.url, self.token, self.robots, self.cfg, self.mlog = station_url, token, robots, cfg, mlog
        self.answered: set[tuple[str, str]] = set()

    def tick(self) -> None:
        import httpx

        for name, rt in self.robots.items():
            s = rt.authority.handover.state
            if s.pending is None or (name, s.pending.id) in self.answered:
                continue
            self.answered.add((name, s.pending.id))
            self.mlog.say(f"{name} asks: {s.pending.reason} -> declined at the fleet console (nothing to carry)")
            r = httpx.post(
                f"{self.url}/api/fleet/answer",
                json={"robot": name, "request": s.pending.id, "answer": "decline", "by": "scripted operator"},
                headers={"Authorization": f"Bearer {self.token}"},
                timeout=15,
            )
            if r.status_code != 200:
                self.mlog.say(f"the station did not decline {name}'s request: {r.status_code} {r.text}")

    def over(self) -> bool:
        return all(
            single._over(self.cfg, rt.authority.handover.state, rt.authority.autonomy) for rt in self.robots.values()
        )


def run(cfg, robots: tuple[str, ...]) -> dict:
    """The mission with the Spot and the base; returns the mission's report (also in out_dir,
    each robot's in out_dir/<robot>)."""
    robots = tuple(robots)
    if robots not in FLEETS:
        raise ValueError(f"robots: one of {[','.join(f) for f in FLEETS]}, not {','.join(robots)!r}")
    if cfg.operator != "scripted":
        raise ValueError("the fleet's mission runs with the scripted operator")
    return _run(cfg, robots)


@contextlib.contextmanager
def _station():
    from teleop_core.ports import free_port
    from teleop_fleet.station import Station
    from teleop_fleet.station_http import StationServer

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with StationServer(Station(endpoint)) as srv:
        yield endpoint, srv


def _fleet_config(cfg, name: str, robot: str, work: Path, out: Path, endpoint: str):
    """One robot's server as the single mission runs it, joined to the station."""
    rcfg = dataclasses.replace(cfg, robot=robot, bottles=cfg.bottles if robot != "ros2" else (), faults=())
    (work / name).mkdir(parents=True, exist_ok=True)
    (out / name).mkdir(parents=True, exist_ok=True)
    timeline = out / name / "timeline.jsonl"
    timeline.unlink(missing_ok=True)
    scfg = single._server_config(rcfg, work / name, timeline, out / name)
    if robot == "ros2":
        scfg.inputs = []  # the pedal is on the Spot's operator's feet
    scfg.station, scfg.robot_name = endpoint, name
    return rcfg, scfg, timeline


def _run(cfg, robots: tuple[str, str]) -> dict:
    ended: dict = {}
    with work_folder("teleop-fleet-mission-", ended) as work:
        report = _run_in(cfg, robots, work)
        ended["error"] = report.get("error")
    return report


def _run_in(cfg, robots: tuple[str, str], work: Path) -> dict:
    from teleop_rehearsals.scripted_operator import Feet, bottle_in_box
    from teleop_server.runtime import TeleopRuntime
    from teleop_server.serve import ServerThread

    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    mlog = single.MissionLog()  # the operator's narration, grasps and faults, and the Spot's trail
    logs = {"spot": mlog, "ros2": single.MissionLog()}
    (work / "spot").mkdir(parents=True)
    feet = Feet(work / "spot" / "pedal")
    with _station() as (endpoint, station):
        scfg_s = _fleet_config(cfg, "spot", robots[0], work, out, endpoint)
        scfg_r = _fleet_config(cfg, "ros2", "ros2", work, out, endpoint)
        with (
            single._robot_and_lab(scfg_s[0], work / "spot") as (spot, spot_lab),
            single._robot_and_lab(scfg_r[0], work / "ros2") as (base, base_lab),
        ):
            rt_s = TeleopRuntime(scfg_s[1], robot=spot)
            rt_r = TeleopRuntime(scfg_r[1], robot=base)
            t0 = time.time()
            with (
                ServerThread(scfg_s[1], runtime=rt_s) as srv,
                ServerThread(scfg_r[1], runtime=rt_r),
                single._trail(spot_lab, logs["spot"]),
                single._trail(base_lab, logs["ros2"]),
            ):
                console = FleetConsoleOperator(station.url, station.token, {"ros2": rt_r}, scfg_r[0], mlog)
                ended = _operate(
                    scfg_s[0],
                    (srv, rt_s, spot_lab, feet, mlog, console, out, t0),
                    # What the mission ended with, before the page closes (not part of it).
                    lambda: (
                        time.time(),
                        rt_s.status(),
                        rt_r.status(),
                        station.station.document(),
                        _api(scfg_s[0].robot, rt_s),
                    ),
                )
                result, (t_over, status_s, status_r, fleet_doc, spot_api) = ended
                fleet_stats = station.station.stats()
            per_robot = {}
            for name, rcfg, rt, lab, st in (
                ("spot", scfg_s, rt_s, spot_lab, status_s),
                ("ros2", scfg_r, rt_r, base_lab, status_r),
            ):
                rep = mission_figures(rcfg[0], rt, logs[name], st, lab, t0, rcfg[2], bottle_in_box, t_over)
                if name == "spot":
                    rep["spot_api"] = spot_api  # as the robot ended, before the server let it go
                if name == "ros2":
                    rep["bottles_in_box"] = {}  # carried by the Spot, in the Spot's lab
                    rep["narrative"] = []  # the operator's is the Spot's
                write_report(rep, rt.authority.autonomy, logs[name].trail, out / name)
                per_robot[name] = rep
            report = _mission_report(cfg, robots, per_robot, fleet_doc, fleet_stats, logs, t0, t_over)
    feet.close()
    report.update(result)
    (out / "report.json").write_text(json.dumps(report, indent=1, default=float) + "\n")
    _draw_fleet(fleet_doc, logs, out / "map.png")
    return report


def _api(robot: str, rt) -> dict | None:
    """What went through the Spot API (None for the in-process sim)."""
    from teleop_rehearsals.report import spot_api_figures

    return spot_api_figures(rt.robot) if robot == "spot" else None


def _operate(spot_cfg, parts: tuple, at_end) -> tuple[dict, tuple]:
    """The scripted operator in the Spot's headset (powering a Spot behind its API on and
    releasing it first), the fleet console beside it, until the mission is over; then
    `at_end()` while the page is still open. Returns (an error if any, what at_end gave)."""
    from teleop_clients.browser_operator import BrowserOperator

    srv, rt, lab, feet, mlog, console, out, t0 = parts
    result: dict = {}
    h, auto = rt.authority.handover, rt.authority.autonomy
    with BrowserOperator(log_path=out / "browser.log") as b:
        op = single._into_the_headset(spot_cfg, b, srv, rt, lab, feet, mlog, t0)
        mlog.say("operator in the Spot's headset; both robots explore at level 1, joined to the station")
        try:
            single._mission(spot_cfg, op, h, auto, lab, mlog, t0, feet, b, fleet=console)
        except Exception as e:
            mlog.say(f"mission stopped: {type(e).__name__}: {e}")
            result["error"] = f"{type(e).__name__}: {e}"
        mlog.say("mission over")
        return result, at_end()


def _mission_report(cfg, robots, per_robot: dict, doc: dict, stats: dict, logs: dict, t0: float, t_over: float):
    """The mission's report: what the fleet found (and who found it first), what each robot
    did, the bottles in the box (the Spot's lab), the station's figures."""
    hazards = {
        n["id"]: {
            "label": n.get("label"),
            "status": n.get("status"),
            "found_by": n.get("found_by"),
            "seen_by": n.get("seen_by", []),
        }
        for n in doc["nodes"]
        if n.get("kind") == "object" and n.get("label") in ("bottle", "person", "chemical_container")
    }
    robots_out = {
        name: {
            "robot": rep["robot"],
            "distance_driven_m": rep["distance_driven_m"],
            "places": rep["graph"]["places"],
            "requests": sum(h["event"] == "request_teleop" for h in rep["handovers"]),
            "declined_at_the_station": sum(
                h["event"] == "decline" and h["source"].startswith("station") for h in rep["handovers"]
            ),
            "time_per_level_s": rep["time_per_level_s"],
            "safety_events": rep["safety_events"],
        }
        for name, rep in per_robot.items()
    }
    return {
        "mission": "drug-lab",
        "robots": robots_out,
        "fleet": list(robots),  # the Spot's kind (sim or spot: behind the Spot API), and the base's
        "duration_s": t_over - t0,
        "hazards_found": hazards,
        "bottles_in_box": per_robot["spot"]["bottles_in_box"],
        "station": {"changes_applied": stats["applied"], "change_lag_ms": stats["lag_ms"]},
        "grasp_attempts": per_robot["spot"]["grasp_attempts"],
        "narrative": per_robot["spot"]["narrative"],
    }


def _draw_fleet(doc: dict, logs: dict, path: Path) -> None:
    """The station's one map: each robot's places and trail in its colour, the objects."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = {"spot": "#d4772a", "ros2": "#2a7fd4"}
    fig, ax = plt.subplots(figsize=(10, 7.8), dpi=110)
    for name, mlog in logs.items():
        if mlog.trail:
            xs, ys = zip(*[(x, y) for x, y, _ in mlog.trail])
            ax.plot(xs, ys, "-", color=colours.get(name, "#555"), lw=1.2, alpha=0.7, label=f"{name}'s trail")
    for n in doc["nodes"]:
        if n.get("kind") == "place":
            ax.plot(n["x"], n["y"], "o", color=colours.get(n.get("robot"), "#555"), ms=4)
        elif n.get("kind") == "object" and n.get("label") in ("bottle", "person", "door", "chemical_container"):
            ax.plot(n["x"], n["y"], "s", color="#c22", ms=6)
            who = n.get("found_by") or ""
            ax.annotate(f"{n.get('label')} ({n.get('status')}, found by {who})", (n["x"], n["y"]), fontsize=7)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, the lab's frame)")
    ax.set_ylabel("y (m)")
    ax.set_title("The fleet's mission: one map at the station, two robots")
    ax.legend(loc="upper right", fontsize=8)
    fig.savefig(path)
    plt.close(fig)

"""The built-in S-graph autonomy: perceive, record, choose, execute, ask.

Ticked on the robot's clock (a thread in the server, or a loop stepping the sim in
tests). Every tick it may record a perception event; when the authority gives it
command it picks work by its level (1: job selection, 2: the operator's job, 3: the
operator's behavior at the current place), plans over the graph and runs the
behaviors. A hazard makes it ask for the operator and wait; a long comms loss makes
it return to the last place where the link was good, and stop there.
"""

from __future__ import annotations

import functools
import logging
import math
import threading

from sgraph_link import affordances, planning
from sgraph_link.authority import AUTONOMY
from sgraph_link.behaviors import FAILED, RUNNING, GoTo, OpenDoor, RequestTeleop, Sequence
from sgraph_link.graph import FRONTIER, OBJECT, PLACE
from sgraph_link.grid import line_is_free, plan_path
from sgraph_link.handover import Handover
from sgraph_link.recording import GraphRecorder

log = logging.getLogger(__name__)

STANDOFF = {"person": 1.6, "door": 1.1, "bottle": 1.1}
# A job that failed (no progress, no route) is set aside for a while, then tried again a
# few times: one stalled approach must not hide a person or a chemical for good.
RETRY_AFTER_S = 20.0
JOB_TRIES = 3


def _locked(method):
    """The autonomy's thread, the network thread and the control loop all reach it: one
    lock keeps the graph whole while it is read or changed."""

    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        with self.lock:
            return method(self, *args, **kwargs)

    return wrapper


class Autonomy:
    """Perceives, records the graph, picks work by level, plans, drives and asks for the operator."""

    def __init__(
        self,
        robot,
        handover: Handover,
        recorder: GraphRecorder | None = None,
        mode: str = "fast",
        perceive_every: float = 0.2,
        link_ok=None,
    ):
        self.lock = threading.RLock()
        self.robot = robot
        self.handover = handover
        # Only what this robot can do: no request to grasp for a base without an arm.
        caps = robot.capabilities().snapshot()
        self.recorder = recorder or GraphRecorder(rules=affordances.for_robot(affordances.load(), caps))
        self.graph = self.recorder.graph
        self.mode = mode
        self.perceive_every = perceive_every
        # Whether the operator's link is good where the robot is now (the authority's view by
        # default; a radio model can say more).
        self.link_ok = link_ok or (lambda: self.handover.state.link == "ok")
        self._last_perceive = -math.inf
        self.executor = None
        self.job: planning.Job | None = None
        self.failed: dict[str, tuple[int, float]] = {}  # target -> (failures, robot time of the last)
        self.last_good_place: str | None = None
        self.selected_job: str | None = None  # level 2: the operator's choice of target
        # In a fleet: the job the station gave this robot, and the targets other robots hold.
        self.fleet_job: str | None = None
        self.fleet_leave: set[str] = set()
        self.selected_behavior: tuple[str, str] | None = None  # level 3: (target, behavior) at the current place
        self.idle_reason = "not started"
        self.distance = 0.0
        self._was_commanding = False
        self.timeline = handover.timeline
        handover.listen(self._on_transition)

    # -- the operator's choices (levels 2 and 3) ---------------------------------------
    @_locked
    def select_job(self, target: str) -> None:
        if target not in self.graph.g:
            raise KeyError(f"no node {target!r} in the graph")
        self.selected_job = target
        self.timeline.add("job_selected", target=target)

    @_locked
    def select_behavior(self, target: str, behavior: str) -> None:
        place = self.recorder.current
        if place is None or not self.graph.g.has_edge(place, target, key=behavior):
            raise KeyError(f"no {behavior} to {target} at the current place")
        self.selected_behavior = (target, behavior)

    @_locked
    def _on_transition(self, t, source) -> None:
        req = t.before.pending
        if t.event == "accept" and req and req.object in self.graph.g:
            self.graph.node(req.object)["status"] = "handled"
        elif t.event == "decline" and req and req.object in self.graph.g:
            self.graph.node(req.object)["status"] = "declined"
        elif t.event == "take_over" and req and req.object in self.graph.g:
            self.graph.node(req.object)["status"] = "handled"
        elif (
            t.event == "take_over"
            and self.job is not None
            and self.job.target in self.graph.g
            and self.graph.node(self.job.target)["kind"] == OBJECT
            and self.graph.node(self.job.target)["status"] == "new"
        ):
            # Teleoperation first: taken over on the way to a hazard, the operator deals with it.
            self.graph.node(self.job.target)["status"] = "handled"
        else:
            return
        self.recorder.refresh()

    # -- the loop --------------------------------------------------------------------
    @_locked
    def tick(self) -> None:
        now = self.robot.state().time
        self.handover.tick(now)
        if now - self._last_perceive >= self.perceive_every:
            self._last_perceive = now
            self._perceive()
        s = self.handover.state
        if s.commander != AUTONOMY or s.estopped:
            if self.executor is not None:
                self.executor.cancel()
                self.executor, self.job = None, None
            if self._was_commanding:
                self.robot.stop_base()
            self._was_commanding = False
            return
        self._was_commanding = True
        if self.executor is None:
            self._choose(s, now)
        if self.executor is not None:
            status = self.executor.tick(now)
            if status != RUNNING:
                self._finish(status)

    def _perceive(self) -> None:
        ev = self.robot.perceive()
        link_ok = bool(self.link_ok())
        res = self.recorder.record(ev, link_ok=link_ok)
        if link_ok:
            self.last_good_place = res.place
        if res.new_place:
            self.timeline.add("place", node=res.new_place, pose=[float(v) for v in ev.pose])
        for o in res.new_objects:
            n = self.graph.node(o)
            self.timeline.add("object", node=o, label=n["label"], position=n["position"], seen_from=res.place)

    def _choose(self, s, now: float) -> None:
        here = self.recorder.current
        if here is None:
            self.idle_reason = "no place yet"
            return
        if s.returning:
            target = self.last_good_place or here
            self._start_goto_place(here, target, job=planning.Job(target, "goTo", here, 0.0, 0.0))
            return
        job = None
        if s.level == 1:
            exclude = self._set_aside(now) | self.fleet_leave
            if self.fleet_job is not None and self.fleet_job not in exclude:
                job = self._job_for(here, self.fleet_job)
            job = job or planning.select_job(self.graph, here, self.mode, exclude=exclude)
        elif s.level == 2 and self.selected_job:
            job = self._job_for(here, self.selected_job)
            self.selected_job = None
        elif s.level == 3 and self.selected_behavior:
            target, behavior = self.selected_behavior
            self.selected_behavior = None
            job = planning.Job(target, behavior, here, 0.0, 0.0)
        if job is None:
            self.idle_reason = "nothing worth doing" if s.level == 1 else f"waiting for the operator (level {s.level})"
            return
        self.idle_reason = ""
        self._start(here, job)

    def _job_for(self, here: str, target: str) -> planning.Job | None:
        for j in planning.jobs(self.graph, here, self.mode):
            if j.target == target:
                return j
        if target in self.graph.g and self.graph.node(target)["kind"] == PLACE:
            return planning.Job(target, "goTo", here, 0.0, 0.0)
        return None

    def _start(self, here: str, job: planning.Job) -> None:
        node = self.graph.node(job.target)
        waypoints = self._route(here, job.place)
        steps = []
        if node["kind"] in (FRONTIER, PLACE):
            # A frontier is a place to look from: near it is enough (it may hug a wall).
            drive = self._drive(
                waypoints, self.graph.xy(job.target), tolerance=0.6 if node["kind"] == FRONTIER else 0.25
            )
        else:
            approach = self._standoff(job.place, job.target)
            drive = self._drive(waypoints, approach, face=self.graph.xy(job.target))
        if drive is None:
            self._unreachable(job)
            return
        steps.append(drive)
        if node["kind"] == OBJECT:
            if job.behavior == "openDoor":
                steps.append(OpenDoor(self.robot, job.target, position=node.get("position")))
            elif job.behavior == "requestTeleop":
                label = node["label"]
                steps.append(
                    RequestTeleop(
                        lambda: self.handover.request_teleop(
                            f"{label} {job.target} found", job.target, self.recorder.current
                        )
                    )
                )
        self.job = job
        self.executor = Sequence(steps)
        self.timeline.add(
            "job",
            target=job.target,
            behavior=job.behavior,
            reward=job.reward,
            cost=job.cost,
            level=self.handover.state.level,
        )

    def _failed(self, target: str) -> None:
        tries, _ = self.failed.get(target, (0, 0.0))
        self.failed[target] = (tries + 1, self.robot.state().time)

    def _set_aside(self, now: float) -> set[str]:
        """Targets not to pick now: failed too often, or too recently."""
        return {t for t, (n, at) in self.failed.items() if n >= JOB_TRIES or now - at < RETRY_AFTER_S}

    def _unreachable(self, job) -> None:
        self._failed(job.target)
        self.timeline.add("job_done", target=job.target, behavior=job.behavior, status="unreachable")
        if self.graph.node(job.target)["kind"] == FRONTIER:
            self.graph.remove(job.target)

    def _start_goto_place(self, here: str, target: str, job) -> None:
        route = self._route(here, target)
        drive = self._drive(route, self.graph.xy(target))
        if drive is None:  # cannot plan back: hold where we are
            self.handover.event("arrived_home", "autonomy")
            return
        self.job = job
        self.executor = Sequence([drive])
        self.timeline.add("job", target=target, behavior="goTo", reason="return to the last good node")

    def _route(self, here: str, place: str) -> list:
        """Waypoints through the places of the cheapest plan from here to `place`."""
        x, y, _ = self.robot.state().base_pose
        pts = []
        hx, hy = self.graph.xy(here)
        if math.hypot(hx - x, hy - y) > 0.8 and here != place:
            pts.append((hx, hy))
        if here != place:
            for _, v, _ in planning.plan(self.graph, here, place):
                pts.append(self.graph.xy(v))
        return pts

    def _drive(self, route: list, goal, face=None, tolerance: float = 0.25) -> GoTo:
        """A goTo along the plan's places to `goal`; each leg follows a path on the map
        that keeps the robot's body clear of walls and door frames (the navigation
        stack's job on a real Spot)."""
        x, y, _ = self.robot.state().base_pose
        pts = plan_path(self.recorder.map, (x, y), tuple(goal))
        if pts is None:  # through the plan's places, leg by leg
            pts, at = [], (x, y)
            for target in route + [tuple(goal)]:
                leg = plan_path(self.recorder.map, at, target)
                if leg is None:
                    return None  # no way through known free space wide enough for the robot
                pts += leg
                at = target
        return GoTo(self.robot, pts, face=face, final_tolerance=tolerance)

    def _standoff(self, place: str, target: str) -> tuple[float, float]:
        """A free spot facing the object, at its label's distance, reachable in a line."""
        node = self.graph.node(target)
        tx, ty = self.graph.xy(target)
        px, py = self.graph.xy(place)
        r = STANDOFF.get(node["label"], 1.2)
        grid = self.recorder.map
        base = math.atan2(py - ty, px - tx)
        best = None
        for k in range(16):
            a = base + (k // 2 + 1) * (math.pi / 8) * (1 if k % 2 else -1) if k else base
            cx, cy = tx + r * math.cos(a), ty + r * math.sin(a)
            if grid.value_at(cx, cy) != 0:
                continue
            if not line_is_free(grid, (px, py), (cx, cy), clearance_cells=3):
                continue
            d = math.hypot(cx - px, cy - py)
            if best is None or d < best[0]:
                best = (d, (cx, cy))
        return best[1] if best else (tx + r * math.cos(base), ty + r * math.sin(base))

    def _finish(self, status: str) -> None:
        job, seq = self.job, self.executor
        self.executor, self.job = None, None
        for step in seq.steps:
            if isinstance(step, GoTo):
                self.distance += step.travelled
        s = self.handover.state
        self.timeline.add(
            "job_done",
            target=job.target,
            behavior=job.behavior,
            status=status,
            **({"why": seq.failure} if status == FAILED else {}),
        )
        if s.returning and status != RUNNING:
            self.handover.event("arrived_home", "autonomy")
            return
        if status == FAILED:
            self._failed(job.target)
            if job.target in self.graph.g and self.graph.node(job.target)["kind"] == FRONTIER:
                self.graph.remove(job.target)
            return
        node = self.graph.node(job.target) if job.target in self.graph.g else None
        if node is None:
            return
        if node["kind"] == FRONTIER:
            self.graph.remove(job.target)
        elif job.behavior == "openDoor":
            node["extra"]["open"] = True
            self.recorder.refresh()
        elif job.behavior == "requestTeleop" and node["status"] == "new":
            node["status"] = "requested"
            self.recorder.refresh()

    # -- reporting -------------------------------------------------------------------
    @_locked
    def offered_jobs(self, limit: int = 6) -> list[dict]:
        """What the operator can hand back to at level 2, best first."""
        here = self.recorder.current
        best: dict = {}  # one offer per target and behavior: the best way to it
        for j in planning.jobs(self.graph, here, self.mode) if here else []:
            key = (j.target, j.behavior)
            if key not in best or j.value > best[key].value:
                best[key] = j
        jobs = list(best.values())
        return [
            {
                "target": j.target,
                "behavior": j.behavior,
                "value": round(j.value, 1),
                "reward": round(j.reward, 1),
                "cost": round(j.cost, 1),
            }
            for j in sorted(jobs, key=lambda j: -j.value)[:limit]
        ]

    @_locked
    def behaviors_here(self) -> list[dict]:
        """What the operator can pick at level 3: the behaviors from the current place."""
        here = self.recorder.current
        if here is None:
            return []
        return [
            {"target": v, "behavior": k, "cost": round(d["cost"], 1)}
            for _, v, k, d in self.graph.edges(here)
            if not (k == "goTo" and self.graph.node(v)["kind"] == PLACE and v == here)
        ]

    @_locked
    def intent(self) -> dict:
        """What the autonomy is doing and why, for a supervisor: the job with its reward and
        cost, the plan's behavior edges and the path it drives, and the mission's progress."""
        job, here = self.job, self.recorder.current
        out: dict = {
            "job": None,
            "plan": [],
            "path": [],
            "idle": self.idle_reason,
            "here": here,
            "last_good_place": self.last_good_place,
        }
        if job is not None:
            out["job"] = {
                "target": job.target,
                "behavior": job.behavior,
                "place": job.place,
                "reward": round(job.reward, 2),
                "cost": round(job.cost, 2),
                "value": round(job.value, 2),
            }
            if here is not None and job.place in self.graph.g and here in self.graph.g:
                try:
                    steps = planning.plan(self.graph, here, job.place) if here != job.place else []
                except Exception:  # no plan through the graph (a return over the map alone)
                    steps = []
                out["plan"] = [[u, v, k] for u, v, k in steps] + (
                    [[job.place, job.target, job.behavior]] if job.target != job.place else []
                )
            for step in self.executor.steps if self.executor is not None else []:
                if isinstance(step, GoTo):
                    out["path"] = [[round(x, 2), round(y, 2)] for x, y in step.waypoints[step.i :]]
                    break
        asking = {label for r in self.recorder.rules if r.behavior == "requestTeleop" for label in r.labels}
        hazards = [o for o in (self.graph.node(n) for n in self.graph.nodes(OBJECT)) if o["label"] in asking]
        out["progress"] = {
            "frontiers_left": len(self.graph.nodes(FRONTIER)),
            "places": len(self.graph.nodes(PLACE)),
            "hazards_found": len(hazards),
            "hazards_handled": sum(o["status"] in ("handled", "declined") for o in hazards),
            "distance_m": round(self.distance, 1),
        }
        return out

    @_locked
    def graph_document(self) -> dict:
        return self.graph.to_dict()

    @_locked
    def status(self) -> dict:
        return {
            "job": None if self.job is None else {"target": self.job.target, "behavior": self.job.behavior},
            "idle": self.idle_reason,
            "mode": self.mode,
            "graph": self.graph.summary(),
            "last_good_place": self.last_good_place,
            "distance_m": self.distance,
        }


def run_offline(robot, autonomy: Autonomy, seconds: float, until=None, tick_every: float = 0.05) -> float:
    """Step the sim on this thread as fast as it goes, ticking the autonomy on sim time;
    stops early when `until()` is true. Returns the sim time spent."""
    dt = robot.model.opt.timestep
    steps = max(1, int(round(tick_every / dt)))
    t0 = robot.state().time
    while robot.state().time - t0 < seconds:
        robot.step(steps)
        autonomy.tick()
        if until is not None and until():
            break
    return robot.state().time - t0

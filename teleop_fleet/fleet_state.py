"""The mission as the station knows it: every robot's state, the merged S-graph (every
robot's places, objects, doors and requests in one map frame), the request queue and
the allocation. Pure logic: the Zenoh side (`station.py`) feeds it, with the time.

Each robot's changes come numbered (`wire.Receiver`): applied once and in order, a gap
waits for the robot's log. A robot's places keep its name (`spot/p12`); an object is
one node whoever saw it (the lab's ids), `seen_by` each robot that did, its status the
furthest any robot took it (a person one robot's operator declined is not asked about
again by another). What one robot found, the others are told (`shared`), so a robot with
an arm is asked about the bottle a robot without one saw.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import networkx as nx

from teleop_fleet.allocation import Offer, RobotSlot, allocate
from teleop_fleet.wire import Receiver

#: Seconds without a robot's state before it counts as lost (its jobs go to others).
LOST_AFTER = 3.0
#: Frontiers this close (m, map frame) are one job whoever offers them.
SAME_FRONTIER = 1.0
#: How far an object's status has gone: a robot that has not acted on it does not undo
#: another's answer.
STATUS_RANK = {"new": 0, "requested": 1, "handled": 2, "declined": 2}


def _rank(status) -> int:
    return STATUS_RANK.get(status, 0) if status is not None else -1


def _same_frontier(cells: dict, x: float, y: float) -> str:
    """The id of a frontier already offered within SAME_FRONTIER of (x, y), or a new one."""
    cx, cy = math.floor(x / SAME_FRONTIER), math.floor(y / SAME_FRONTIER)
    for i in (cx - 1, cx, cx + 1):
        for j in (cy - 1, cy, cy + 1):
            for fx, fy, f in cells.get((i, j), ()):
                if math.hypot(fx - x, fy - y) < SAME_FRONTIER:
                    return f
    jid = f"frontier@{x:.1f},{y:.1f}"
    cells.setdefault((cx, cy), []).append((x, y, jid))
    return jid


@dataclass
class RobotRecord:
    """One robot as the station has heard it."""

    name: str
    receiver: Receiver = field(default_factory=Receiver)
    state: dict = field(default_factory=dict)
    heard_at: float = -math.inf
    alive: bool = False  # its Zenoh session is there (its liveliness token)
    offset: tuple = (0.0, 0.0, 0.0)  # its odometry frame in the map frame: x, y, yaw
    objects: dict = field(default_factory=dict)  # object id -> the status the robot last gave

    def lost(self, now: float) -> bool:
        return not self.alive or now - self.heard_at > LOST_AFTER

    def to_map(self, x: float, y: float) -> tuple[float, float]:
        ox, oy, yaw = self.offset
        c, s = math.cos(yaw), math.sin(yaw)
        return ox + c * x - s * y, oy + s * x + c * y

    def from_map(self, x: float, y: float) -> tuple[float, float]:
        ox, oy, yaw = self.offset
        c, s = math.cos(yaw), math.sin(yaw)
        return c * (x - ox) + s * (y - oy), -s * (x - ox) + c * (y - oy)


class FleetState:
    """Robots, the merged graph, requests and jobs; `allocation` after each `allocate`."""

    def __init__(self, offsets: dict[str, tuple] | None = None):
        self.robots: dict[str, RobotRecord] = {}
        self.offsets = dict(offsets or {})
        self.graph = nx.Graph()
        self.requests: dict[str, dict] = {}  # robot -> its pending request
        self.allocation: dict[str, str] = {}
        self.applied: list[tuple[str, int]] = []  # (robot, seq) in the order applied, for tests
        self.lags: list[float] = []  # s from a robot knowing a change to its applying here (one clock)

    def robot(self, name: str) -> RobotRecord:
        if name not in self.robots:
            self.robots[name] = RobotRecord(name, offset=tuple(self.offsets.get(name, (0.0, 0.0, 0.0))))
        return self.robots[name]

    # -- what the robots say ----------------------------------------------------------
    def on_state(self, name: str, state: dict, now: float) -> None:
        rec = self.robot(name)
        if state.get("epoch") and state["epoch"] != rec.receiver.epoch:
            self._restart(rec, state["epoch"])
        if "jobs" not in state:  # sent with every few states only: the last ones stand
            state = state | {"jobs": rec.state.get("jobs", [])}
        rec.state, rec.heard_at = state, now
        pending = state.get("request")
        if pending:
            self.requests[name] = {"robot": name, **pending}
        else:
            self.requests.pop(name, None)

    def _restart(self, rec: RobotRecord, epoch: str) -> None:
        """A robot whose log began again (restarted): forget what it had said."""
        rec.receiver = Receiver(epoch=epoch)
        mine = [n for n, d in self.graph.nodes(data=True) if d.get("robot") == rec.name]
        self.graph.remove_nodes_from(mine)
        for _, d in self.graph.nodes(data=True):
            d.get("seen_by", set()).discard(rec.name)

    def on_change(self, name: str, entry: dict, wall: float | None = None) -> bool:
        """A numbered change (`wall`: this machine's time now); True when the robot's log
        has a gap to fill."""
        rec = self.robot(name)
        if entry.get("epoch") and entry["epoch"] != rec.receiver.epoch:
            self._restart(rec, entry["epoch"])
        for change in rec.receiver.offer(entry):
            self._apply(rec, change)
            self.applied.append((name, int(change["seq"])))
            if wall is not None and "t" in change:
                self.lags.append(wall - float(change["t"]))
        return rec.receiver.gap

    def _apply(self, rec: RobotRecord, change: dict) -> None:
        kind = change.get("kind")
        if kind == "node":
            node = dict(change["node"])
            nid = node.pop("id")
            node["x"], node["y"] = rec.to_map(float(node.get("x", 0.0)), float(node.get("y", 0.0)))
            if node.get("kind") == "object":  # one node whoever saw it
                old = dict(self.graph.nodes[nid]) if nid in self.graph else {}
                rec.objects[nid] = node.get("status")
                node["seen_by"] = set(old.get("seen_by", set())) | {rec.name}
                node["found_by"] = old.get("found_by", rec.name)
                if _rank(old.get("status")) > _rank(node.get("status")):
                    node["status"] = old["status"]
                self.graph.add_node(nid, **(old | node))
            else:
                self.graph.add_node(f"{rec.name}/{nid}", **(node | {"robot": rec.name}))
        elif kind == "gone":
            nid = change["id"]
            self.graph.remove_nodes_from([f"{rec.name}/{nid}"])
        elif kind == "edge":
            a, b = (self._merged(rec, n) for n in (change["a"], change["b"]))
            if a in self.graph and b in self.graph:
                self.graph.add_edge(a, b, robot=rec.name)

    def _merged(self, rec: RobotRecord, nid: str) -> str:
        return nid if nid in self.graph and self.graph.nodes[nid].get("kind") == "object" else f"{rec.name}/{nid}"

    def on_alive(self, name: str, alive: bool) -> None:
        self.robot(name).alive = alive

    # -- allocation -----------------------------------------------------------------
    def offers(self, now: float) -> tuple[list[RobotSlot], list[Offer], dict[tuple[str, str], str]]:
        """Robots and their offers, each job under its fleet-wide id; and which local target
        each (robot, job id) is."""
        slots, offers, local = [], [], {}
        frontiers: dict[tuple[int, int], list[tuple[float, float, str]]] = {}  # by cell of SAME_FRONTIER
        for rec in self.robots.values():
            s = rec.state
            held = s.get("commander") == "operator"
            slots.append(RobotSlot(rec.name, frozenset(s.get("capabilities", ())), not rec.lost(now) and not held))
            for job in s.get("jobs", ()):
                x, y = rec.to_map(float(job["x"]), float(job["y"]))
                if job.get("kind") == "frontier":
                    jid = _same_frontier(frontiers, x, y)
                else:
                    jid = job["target"]
                local[(rec.name, jid)] = job["target"]
                offers.append(
                    Offer(rec.name, jid, float(job["reward"]), float(job["cost"]), frozenset(job.get("needs", ())))
                )
        return slots, offers, local

    def pin(self, robot: str, job: str, now: float) -> None:
        """This job to this robot from now on (the console's choice), replacing what it had:
        refused for a robot an operator holds, a lost one, or one that does not offer it."""
        rec = self.robots.get(robot)
        if rec is None:
            raise ValueError(f"no robot {robot!r} in the fleet")
        if rec.state.get("commander") == "operator":
            raise ValueError(f"an operator holds {robot}: the station gives it no job")
        if rec.lost(now):
            raise ValueError(f"{robot} is lost")
        _, offers, _ = self.offers(now)
        if not any(o.robot == robot and o.job == job for o in offers):
            raise ValueError(f"{robot} does not offer {job} (it cannot do it, or its graph has no such job)")
        self.allocation = {r: j for r, j in self.allocation.items() if j != job} | {robot: job}

    def allocate(self, now: float) -> dict[str, dict]:
        """The new allocation; per robot, its command: the job it is given (its own
        target's name) and the targets others hold, which it leaves."""
        slots, offers, local = self.offers(now)
        self.allocation = allocate(slots, offers, keep=self.allocation)
        held_by = {job: robot for robot, job in self.allocation.items()}
        fleet = self.roster(now)
        commands = {}
        for slot in slots:
            mine = self.allocation.get(slot.name)
            others = [local[(slot.name, j)] for j, r in held_by.items() if r != slot.name and (slot.name, j) in local]
            commands[slot.name] = {
                "type": "allocation",
                "job": local.get((slot.name, mine)) if mine else None,
                "leave": sorted(others),
                "fleet": fleet,  # for its operators' pages: the robots they may switch to
                "shared": self.shared(slot.name),
            }
        return commands

    def shared(self, name: str) -> list[dict]:
        """The objects others found that this robot lacks, or whose status has gone further
        than it knows (in its own frame)."""
        rec = self.robots[name]
        out = []
        for nid, d in self.graph.nodes(data=True):
            if d.get("kind") != "object" or not d.get("seen_by", set()) - {name}:
                continue
            if nid in rec.objects and _rank(rec.objects[nid]) >= _rank(d.get("status")):
                continue
            x, y = rec.from_map(float(d["x"]), float(d["y"]))
            out.append(
                {
                    "id": nid,
                    "label": d.get("label", ""),
                    "x": round(x, 3),
                    "y": round(y, 3),
                    "z": float(d.get("z", 0.0)),
                    "status": d.get("status"),
                    "by": sorted(d.get("seen_by", set()) - {name}),
                }
            )
        return out

    def roster(self, now: float) -> list[dict]:
        """Every robot an operator's page may switch to: name, address, who commands it."""
        return [
            {
                "name": name,
                "url": rec.state.get("url"),
                "level": rec.state.get("level"),
                "commander": rec.state.get("commander"),
                "lost": rec.lost(now),
            }
            for name, rec in sorted(self.robots.items())
        ]

    def document(self, now: float) -> dict:
        """The fleet for a console: robots on the one map, the merged graph, the requests."""
        robots = {}
        for name, rec in self.robots.items():
            s = rec.state
            pose = s.get("pose", [0.0, 0.0, 0.0])
            x, y = rec.to_map(float(pose[0]), float(pose[1]))
            robots[name] = {
                "pose": [x, y, float(pose[2]) + rec.offset[2]],
                "level": s.get("level"),
                "commander": s.get("commander"),
                "link": s.get("link"),
                "battery": s.get("battery"),
                "capabilities": s.get("capabilities", []),
                "lost": rec.lost(now),
                "applied": rec.receiver.applied,
                "job": self.allocation.get(name),
            }
        nodes = [
            {"id": n, **{k: (sorted(v) if isinstance(v, set) else v) for k, v in d.items()}}
            for n, d in self.graph.nodes(data=True)
        ]
        return {"robots": robots, "nodes": nodes, "requests": list(self.requests.values()), "jobs": self._jobs(now)}

    def _jobs(self, now: float) -> list[dict]:
        """Every job on offer (where it is, who offers it, who holds it), for the console's clicks."""
        _, offers, _ = self.offers(now)
        where: dict[str, dict] = {}
        for rec in self.robots.values():
            for job in rec.state.get("jobs", ()):
                x, y = rec.to_map(float(job["x"]), float(job["y"]))
                where.setdefault(job["target"], {"x": x, "y": y})
        held = {j: r for r, j in self.allocation.items()}
        out: dict[str, dict] = {}
        for o in offers:
            j = out.setdefault(
                o.job, {"id": o.job, "offered_by": [], "held_by": held.get(o.job), "needs": sorted(o.needs)}
            )
            j["offered_by"].append(o.robot)
            if "x" not in j:
                if o.job.startswith("frontier@"):
                    x, y = (float(v) for v in o.job.removeprefix("frontier@").split(","))
                    j |= {"x": x, "y": y}
                else:
                    j |= where.get(o.job, {})
        return list(out.values())

    def stats(self) -> dict:
        """What the bench reads: changes applied, and their lag from the robot (ms)."""
        from teleop_core.stats import percentiles

        return {
            "applied": len(self.applied),
            "lag_ms": percentiles([v * 1e3 for v in self.lags]),
            "robots": len(self.robots),
        }

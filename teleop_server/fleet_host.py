"""What the fleet link reads of this server and where it hands the station's commands
(the `FleetHost` protocol of `teleop_fleet.link`): the robot's state, its S-graph's
nodes, the jobs its graph offers it, and the allocation it is given."""

from __future__ import annotations

from typing import Any

#: At most this many jobs offered to the station, best first.
JOBS_OFFERED = 50


class FleetAdapter:
    """The runtime as the fleet link sees it."""

    def __init__(self, runtime: Any):
        self.rt = runtime

    def _autonomy(self):
        return self.rt.authority.autonomy if self.rt.authority is not None else None

    def fleet_state(self) -> dict:
        rt = self.rt
        s = rt.robot.state()
        caps = [name for name, yes in rt.control.capabilities.snapshot().items() if yes]
        out: dict = {
            "pose": [float(v) for v in s.base_pose],
            "capabilities": caps,
            "battery": None,
            "jobs": [],
            "url": rt.config.public_url,
        }
        if rt.authority is not None:
            a = rt.authority.handover.state
            out |= {"level": a.level, "commander": a.commander, "link": a.link}
            if a.pending is not None:
                out["request"] = {"id": a.pending.id, "reason": a.pending.reason, "object": a.pending.object}
        auto = self._autonomy()
        if auto is not None:
            out["jobs"] = self._jobs(auto)
        return out

    @staticmethod
    def _jobs(auto) -> list[dict]:
        from sgraph_link import planning
        from sgraph_link.graph import FRONTIER

        with auto.lock:
            here = auto.recorder.current
            if here is None:
                return []
            needs = {r.name: sorted(r.needs) for r in auto.recorder.rules}
            best: dict = {}
            for _u, v, _k, d in auto.graph.edges():
                if d.get("rule") and (v not in best or d["reward"] > best[v][1]):
                    best[v] = (d["rule"], d["reward"])
            out: list[dict] = []
            for j in sorted(planning.jobs(auto.graph, here, auto.mode), key=lambda j: -j.value):
                if any(o["target"] == j.target for o in out):
                    continue
                x, y = auto.graph.xy(j.target)
                kind = auto.graph.node(j.target)["kind"]
                rule = best.get(j.target, ("", 0.0))[0]
                out.append(
                    {
                        "target": j.target,
                        "kind": "frontier" if kind == FRONTIER else kind,
                        "x": round(x, 2),
                        "y": round(y, 2),
                        "reward": round(j.reward, 2),
                        "cost": round(j.cost, 2),
                        "needs": needs.get(rule, []),
                    }
                )
                if len(out) >= JOBS_OFFERED:
                    break
            return out

    def fleet_nodes(self) -> dict[str, dict]:
        auto = self._autonomy()
        if auto is None:
            return {}
        with auto.lock:
            g = auto.graph
            out = {}
            for nid in g.nodes():
                n = g.node(nid)
                x, y = g.xy(nid)
                node = {"kind": n["kind"], "x": round(x, 3), "y": round(y, 3)}
                if "label" in n:
                    node |= {"label": n["label"], "status": n.get("status")}
                if n["kind"] == "object":
                    node["z"] = round(float(n["position"][2]), 3) if len(n.get("position", ())) > 2 else 0.0
                out[nid] = node
            return out

    def fleet_command(self, command: dict) -> None:
        auto = self._autonomy()
        if command.get("type") == "allocation" and auto is not None:
            with auto.lock:
                auto.fleet_job = command.get("job")
                auto.fleet_leave = set(command.get("leave") or ())
                added = auto.recorder.add_reported(list(command.get("shared") or ()))
            for oid in added:
                auto.timeline.add("object_reported", node=oid, by=auto.graph.node(oid)["extra"].get("reported_by"))

    def fleet_ask(self, ask: dict) -> dict:
        """A fleet console's act, by the rules of this robot's own console: a request
        declined (accepting is the headset's, which then commands), or the autonomy's level
        set; never from a robot an operator holds, nor past an open request."""
        a = self.rt.authority
        if a is None:
            return {"ok": False, "reason": "this server runs without autonomy"}
        h, by = a.handover, f"station {str(ask.get('by') or 'console')[:40]}"
        kind = ask.get("type")
        if kind == "answer":
            if ask.get("answer") != "decline":
                return {"ok": False, "reason": "from the station a request is declined; it is accepted in a headset"}
            t = h.event("decline", by, id=str(ask.get("request")))
        elif kind == "level":
            level, s = ask.get("level"), h.state
            if level not in (1, 2, 3):
                return {"ok": False, "reason": "level: 1, 2 or 3"}
            if s.commander == "operator":
                return {"ok": False, "reason": "an operator commands this robot from the headset: only they release it"}
            if s.pending is not None:
                return {"ok": False, "reason": f"request {s.pending.id} is open: answer it first"}
            t = h.event("start_autonomy", by, level=level)
        else:
            return {"ok": False, "reason": f"unknown ask {kind!r}"}
        s = h.state
        return {"ok": t.accepted, "reason": t.reason, "commander": s.commander, "level": s.level}


def make_fleet_link(runtime: Any):
    """The link to the station the configuration names (`--station`), or None."""
    c = runtime.config
    if not c.station:
        return None
    from teleop_fleet.link import FleetLink, FleetSettings

    return FleetLink(FleetAdapter(runtime), FleetSettings(c.station, c.robot_name, c.station_password, c.station_ca))

"""The Behavior-Oriented Situational Graph, as the paper defines it, on networkx.

A directed multigraph. Place nodes: a pose in SE(2) and a situation (a local grid
map and the objects present). Object nodes (id, label, pose) and frontier nodes
(free space bordering the unknown). Directed behavior edges: goTo, openDoor,
requestTeleop, each with the objects it needs and a cost; several may join the
same two nodes. JSON round trips without loss.
"""

from __future__ import annotations

import json
import math

import networkx as nx

from sgraph_link.grid import Grid

PLACE, OBJECT, FRONTIER = "place", "object", "frontier"
BEHAVIORS = ("goTo", "openDoor", "requestTeleop")


INDEX_CELL = 2.0  # m; the spatial index's bucket size


class SituationalGraph:
    """The paper's Situational Graph: places, objects, frontiers and behavior edges."""

    def __init__(self):
        self.g = nx.MultiDiGraph()
        self._counters = {PLACE: 0, FRONTIER: 0}
        self._index: dict[str, dict[tuple[int, int], set]] = {PLACE: {}, FRONTIER: {}}

    # -- spatial index (places and frontiers), so lookups stay fast on big graphs ------
    @staticmethod
    def _cell(x: float, y: float) -> tuple[int, int]:
        return int(math.floor(x / INDEX_CELL)), int(math.floor(y / INDEX_CELL))

    def _index_add(self, nid: str) -> None:
        kind = self.g.nodes[nid]["kind"]
        if kind in self._index:
            self._index[kind].setdefault(self._cell(*self.xy(nid)), set()).add(nid)

    def _index_remove(self, nid: str) -> None:
        kind = self.g.nodes[nid]["kind"]
        if kind in self._index:
            self._index[kind].get(self._cell(*self.xy(nid)), set()).discard(nid)

    def near(self, x: float, y: float, radius: float, kind: str) -> list[tuple[str, float]]:
        """(node, distance) of every place or frontier within `radius` of (x, y)."""
        cx, cy = self._cell(x, y)
        k = int(math.ceil(radius / INDEX_CELL))
        out = []
        for i in range(cx - k, cx + k + 1):
            for j in range(cy - k, cy + k + 1):
                for nid in self._index[kind].get((i, j), ()):
                    px, py = self.xy(nid)
                    d = math.hypot(px - x, py - y)
                    if d <= radius:
                        out.append((nid, d))
        return out

    # -- nodes -----------------------------------------------------------------------
    def _new_id(self, kind: str) -> str:
        prefix = {PLACE: "p", FRONTIER: "f"}[kind]
        while True:
            i = self._counters[kind]
            self._counters[kind] += 1
            if f"{prefix}{i}" not in self.g:
                return f"{prefix}{i}"

    def add_place(
        self,
        x: float,
        y: float,
        yaw: float = 0.0,
        grid: Grid | None = None,
        time: float = 0.0,
        link_ok: bool = True,
        node_id: str | None = None,
    ) -> str:
        nid = node_id or self._new_id(PLACE)
        self.g.add_node(
            nid,
            kind=PLACE,
            pose=[float(x), float(y), float(yaw)],
            grid=grid,
            objects=[],
            time=float(time),
            link_ok=bool(link_ok),
        )
        self._index_add(nid)
        return nid

    def add_object(
        self,
        object_id: str,
        label: str,
        position,
        extra: dict | None = None,
        seen_from: str | None = None,
        time: float = 0.0,
    ) -> str:
        p = [float(v) for v in position]
        if object_id in self.g:
            n = self.g.nodes[object_id]
            n.update(position=p, time=float(time))
            n["extra"].update(extra or {})
        else:
            self.g.add_node(
                object_id,
                kind=OBJECT,
                label=label,
                position=p,
                extra=dict(extra or {}),
                status="new",
                time=float(time),
                seen_from=[],
            )
        if seen_from is not None:
            n = self.g.nodes[object_id]
            if seen_from not in n["seen_from"]:
                n["seen_from"].append(seen_from)
            objs = self.g.nodes[seen_from]["objects"]
            if object_id not in objs:
                objs.append(object_id)
        return object_id

    def add_frontier(self, x: float, y: float, size: int, width: float, source: str) -> str:
        nid = self._new_id(FRONTIER)
        self.g.add_node(
            nid, kind=FRONTIER, position=[float(x), float(y)], size=int(size), width=float(width), source=source
        )
        self._index_add(nid)
        return nid

    def remove(self, node_id: str) -> None:
        if node_id in self.g:
            node = self.g.nodes[node_id]
            if node["kind"] == OBJECT:
                for place in node["seen_from"]:
                    if place in self.g:
                        objs = self.g.nodes[place]["objects"]
                        if node_id in objs:
                            objs.remove(node_id)
            self._index_remove(node_id)
            self.g.remove_node(node_id)

    def put_node(self, nid: str, data: dict) -> None:
        """Add a node, or replace all of an existing one's data (its edges stay)."""
        if nid in self.g:
            self._index_remove(nid)
            attrs = self.g.nodes[nid]
            attrs.clear()
            attrs.update(data)
        else:
            self.g.add_node(nid, **data)
        self._index_add(nid)

    def remove_behavior(self, u: str, v: str, behavior: str) -> None:
        if self.g.has_edge(u, v, key=behavior):
            self.g.remove_edge(u, v, key=behavior)

    def nodes(self, kind: str | None = None) -> list[str]:
        return [n for n, k in self.g.nodes(data="kind") if kind is None or k == kind]

    def node(self, nid: str) -> dict:
        return self.g.nodes[nid]

    def xy(self, nid: str) -> tuple[float, float]:
        n = self.g.nodes[nid]
        p = n["pose"] if n["kind"] == PLACE else n["position"]
        return float(p[0]), float(p[1])

    def nearest_place(self, x: float, y: float) -> tuple[str | None, float]:
        index = self._index[PLACE]
        if not any(index.values()):
            return None, math.inf
        radius = INDEX_CELL
        while True:
            found = self.near(x, y, radius, PLACE)
            if found:
                return min(found, key=lambda t: (t[1], t[0]))
            radius *= 2

    # -- edges -----------------------------------------------------------------------
    def add_behavior(
        self,
        u: str,
        v: str,
        behavior: str,
        cost: float,
        objects=(),
        valid: bool = True,
        rule: str | None = None,
        reward: float = 0.0,
    ) -> None:
        """Add (or update) the edge `behavior` from u to v; one edge per behavior and pair."""
        if behavior not in BEHAVIORS:
            raise ValueError(f"unknown behavior {behavior!r}")
        if u not in self.g or v not in self.g:
            raise KeyError(f"both ends must be nodes: {u!r} -> {v!r}")
        self.g.add_edge(
            u,
            v,
            key=behavior,
            behavior=behavior,
            objects=list(objects),
            cost=float(cost),
            valid=bool(valid),
            rule=rule,
            reward=float(reward),
        )

    def edges(self, u: str | None = None, valid_only: bool = True) -> list[tuple[str, str, str, dict]]:
        it = self.g.out_edges(u, keys=True, data=True) if u is not None else self.g.edges(keys=True, data=True)
        return [(a, b, k, d) for a, b, k, d in it if d["valid"] or not valid_only]

    def set_valid(self, u: str, v: str, behavior: str, valid: bool) -> None:
        if self.g.has_edge(u, v, key=behavior):
            self.g.edges[u, v, behavior]["valid"] = bool(valid)

    # -- JSON ------------------------------------------------------------------------
    def to_dict(self) -> dict:
        nodes = []
        for nid, data in self.g.nodes(data=True):
            d = dict(data)
            if d.get("grid") is not None:
                d["grid"] = d["grid"].to_dict()
            nodes.append({"id": nid, **d})
        edges = [{"source": a, "target": b, **d} for a, b, _, d in self.g.edges(keys=True, data=True)]
        return {
            "format": "behavior-oriented-sgraph/1",
            "counters": dict(self._counters),
            "nodes": nodes,
            "edges": edges,
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_dict(cls, d: dict) -> SituationalGraph:
        if d.get("format") != "behavior-oriented-sgraph/1":
            raise ValueError("not a behavior-oriented S-graph document")
        sg = cls()
        sg._counters.update({k: int(v) for k, v in d.get("counters", {}).items()})
        for n in d["nodes"]:
            n = dict(n)
            nid = n.pop("id")
            if n.get("grid") is not None:
                n["grid"] = Grid.from_dict(n["grid"])
            sg.g.add_node(nid, **n)
            sg._index_add(nid)
        for e in d["edges"]:
            e = dict(e)
            sg.g.add_edge(e.pop("source"), e.pop("target"), key=e["behavior"], **e)
        return sg

    @classmethod
    def from_json(cls, text: str) -> SituationalGraph:
        return cls.from_dict(json.loads(text))

    def summary(self) -> dict:
        return {
            "places": len(self.nodes(PLACE)),
            "objects": len(self.nodes(OBJECT)),
            "frontiers": len(self.nodes(FRONTIER)),
            "edges": self.g.number_of_edges(),
        }

"""The graph an external S-graph system keeps here: loaded whole once, then changed
piece by piece, in order, each change all or nothing.

A real S-graph system sends what changed (places, objects, edges added, changed,
removed), numbered; a gap means a change was lost, and is answered with a request for
what is missing rather than a graph that silently differs. What needs the graph
(edges between known nodes, an id added twice) is checked here, before anything is
stored. Screens get the change to their view, not a rebuilt graph: each applied change
leaves a view diff in a short log. It runs in the store's worker process
(`sgraph_link.store`), not in the server's interpreter.
"""

from __future__ import annotations

import threading
import uuid

from sgraph_link import graph_view
from sgraph_link.graph import SituationalGraph
from sgraph_link.view_log import ViewLog


class Refused(Exception):
    """A request that stored nothing: its HTTP status and what to tell the sender."""

    def __init__(self, status: int, body: dict):
        super().__init__(body.get("error", ""))
        self.status, self.body = status, body


class GraphIngest:
    """The external graph, its version and sequence, and the screens' view of it."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.graph = SituationalGraph()
        self.version: str | None = None
        self.seq = 0
        self.screens = ViewLog()
        self.loaded = False

    # -- writing ---------------------------------------------------------------------
    def load(self, doc: dict) -> dict:
        """A whole graph (parsed and schema-checked): replaces what was here."""
        sg = SituationalGraph()
        for nid, data in doc["nodes"].items():
            sg.put_node(nid, data)
        for i, e in enumerate(doc["edges"]):
            _ends_known(e, sg.g, f"edges[{i}]")
            if sg.g.has_edge(e["source"], e["target"], key=e["behavior"]):
                raise Refused(422, _where(f"edge {_key(e)}", "behavior", "appears twice"))
            sg.add_behavior(
                e["source"], e["target"], e["behavior"], e["cost"], e["objects"], e["valid"], e["rule"], e["reward"]
            )
        view = graph_view.light_view(sg)
        with self.lock:
            change = graph_view.diff(self.view, view)
            self.graph, self.loaded = sg, True
            self.version, self.seq = doc["version"] or uuid.uuid4().hex[:12], 0
            self.screens.record(view, change)
            return self.state() | sg.summary()

    def apply(self, change: dict) -> dict:
        """One numbered change, all or nothing: removals, then changes, then additions."""
        with self.lock:
            if not self.loaded:
                raise Refused(409, {"error": "no graph yet: PUT the whole graph first", "version": None, "seq": 0})
            if change["version"] != self.version:
                raise Refused(
                    409,
                    {
                        "error": f"this graph is version {self.version!r}: send it whole again",
                        "version": self.version,
                        "seq": self.seq,
                    },
                )
            if change["seq"] <= self.seq:
                return self.state() | {"duplicate": True}  # a resend of one already applied
            if change["seq"] > self.seq + 1:
                missing = [self.seq + 1, change["seq"] - 1]
                raise Refused(
                    409,
                    {
                        "error": f"changes {missing[0]}-{missing[1]} are missing: send them first",
                        "gap": missing,
                        "expected": self.seq + 1,
                        "version": self.version,
                        "seq": self.seq,
                    },
                )
            self._check(change)
            view, diff = self._apply(change)
            self.seq = change["seq"]
            self.screens.record(view, diff)
            return self.state()

    def _check(self, change: dict) -> None:
        g = self.graph.g
        rm, ch, add = change["remove"], change["change"], change["add"]
        for nid in rm["nodes"]:
            if nid not in g:
                raise Refused(422, _where(f"node {nid!r}", "remove", "no such node"))
        for u, v, k in rm["edges"]:
            if not g.has_edge(u, v, key=k):
                raise Refused(422, _where(f"edge {u}>{v}:{k}", "remove", "no such edge"))
        removed = set(rm["nodes"])
        for nid, data in ch["nodes"].items():
            if nid not in g or nid in removed:
                raise Refused(422, _where(f"node {nid!r}", "change", "no such node (add it)"))
            if data["kind"] != g.nodes[nid]["kind"]:
                raise Refused(422, _where(f"node {nid!r}", "kind", "a node's kind does not change (remove and add it)"))
        for nid in add["nodes"]:
            if (nid in g and nid not in removed) or nid in ch["nodes"]:
                raise Refused(422, _where(f"node {nid!r}", "add", "already in the graph (change it)"))
        known = lambda n: (n in g and n not in removed) or n in add["nodes"]  # noqa: E731
        gone = set(rm["edges"])
        for part, must_exist in (("change", True), ("add", False)):
            for i, e in enumerate(change[part]["edges"]):
                for end in ("source", "target"):
                    if not known(e[end]):
                        raise Refused(422, _where(f"{part}.edges[{i}] ({_key(e)})", end, f"no node {e[end]!r}"))
                k = (e["source"], e["target"], e["behavior"])
                exists = g.has_edge(*k) and k not in gone and e["source"] not in removed and e["target"] not in removed
                if exists != must_exist:
                    why = "no such edge (add it)" if must_exist else "already in the graph (change it)"
                    raise Refused(422, _where(f"edge {_key(e)}", part, why))

    def _apply(self, change: dict) -> dict:
        sg, g = self.graph, self.graph.g
        nodes, edges = dict(self.view[0]), dict(self.view[1])
        out: dict = {"nodes": {}, "removed_nodes": [], "edges": {}, "removed_edges": []}
        for u, v, k in change["remove"]["edges"]:
            sg.remove_behavior(u, v, k)
            _drop(edges, out, graph_view.edge_id(u, v, k))
        for nid in change["remove"]["nodes"]:
            for u, v, k in list(g.in_edges(nid, keys=True)) + list(g.out_edges(nid, keys=True)):
                _drop(edges, out, graph_view.edge_id(u, v, k))
            sg.remove(nid)
            nodes.pop(nid, None)
            out["removed_nodes"].append(nid)
        for part in ("change", "add"):
            for nid, data in change[part]["nodes"].items():
                sg.put_node(nid, data)
                nodes[nid] = out["nodes"][nid] = graph_view.node_view(nid, data)
        for part in ("change", "add"):
            for e in change[part]["edges"]:
                u, v, k = e["source"], e["target"], e["behavior"]
                sg.add_behavior(u, v, k, e["cost"], e["objects"], e["valid"], e["rule"], e["reward"])
                eid = graph_view.edge_id(u, v, k)
                edges[eid] = out["edges"][eid] = graph_view.edge_view(u, v, k, g.edges[u, v, k])
        return (nodes, edges), out

    # -- reading ---------------------------------------------------------------------
    def state(self) -> dict:
        return {"version": self.version, "seq": self.seq}

    @property
    def view(self) -> tuple[dict, dict]:
        return self.screens.view

    def since(self, revision: int) -> tuple[int, dict | None, tuple[dict, dict]]:
        return self.screens.since(revision)

    def document(self) -> dict:
        with self.lock:
            return self.graph.to_dict() | self.state()

    def has(self, nid: str) -> bool:
        with self.lock:
            return nid in self.graph.g


def _key(e: dict) -> str:
    return f"{e['source']}>{e['target']}:{e['behavior']}"


def _where(element: str, field: str, why: str) -> dict:
    return {"error": f"{element}: {field}: {why}", "element": element, "field": field}


def _ends_known(e: dict, g, where: str) -> None:
    for end in ("source", "target"):
        if e[end] not in g:
            raise Refused(422, _where(f"{where} ({_key(e)})", end, f"no node {e[end]!r}"))


def _drop(edges: dict, out: dict, eid: str) -> None:
    if edges.pop(eid, None) is not None:
        out["removed_edges"].append(eid)
        out["edges"].pop(eid, None)

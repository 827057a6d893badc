"""What a screen needs of the graph, and what changed since it last looked.

A supervision screen draws every node and edge but none of the places' local grids,
so it gets a light view: per node its kind, position and state, per edge its ends,
behavior, validity and reward. Sending the whole view on every change would not scale
to a large graph; `diff` gives only what was added, changed or removed, so a screen
keeps its own copy up to date.
"""

from __future__ import annotations

from sgraph_link.graph import FRONTIER, OBJECT, PLACE, SituationalGraph

NodeView = dict
EdgeView = dict


def edge_id(source: str, target: str, behavior: str) -> str:
    return f"{source}>{target}:{behavior}"


def node_view(nid: str, n: dict) -> NodeView:
    kind = n["kind"]
    if kind == PLACE:
        x, y, yaw = n["pose"]
        return {"kind": kind, "x": round(x, 3), "y": round(y, 3), "yaw": round(yaw, 3), "link_ok": n["link_ok"]}
    x, y = n["position"][0], n["position"][1]
    out = {"kind": kind, "x": round(x, 3), "y": round(y, 3)}
    if kind == OBJECT:
        out |= {"label": n["label"], "status": n["status"], "open": bool(n.get("extra", {}).get("open", False))}
    elif kind == FRONTIER:
        out |= {"width": round(n.get("width", 0.0), 2)}
    return out


def edge_view(a: str, b: str, k: str, d: dict) -> EdgeView:
    return {
        "source": a,
        "target": b,
        "behavior": k,
        "valid": d["valid"],
        "reward": round(d.get("reward", 0.0), 2),
        "cost": round(d["cost"], 2),
    }


def light_view(sg: SituationalGraph) -> tuple[dict[str, NodeView], dict[str, EdgeView]]:
    """Every node and edge of the graph as a screen draws it, keyed by id."""
    nodes = {nid: node_view(nid, n) for nid, n in sg.g.nodes(data=True)}
    edges = {edge_id(a, b, k): edge_view(a, b, k, d) for a, b, k, d in sg.g.edges(keys=True, data=True)}
    return nodes, edges


def diff(old: tuple[dict, dict], new: tuple[dict, dict]) -> dict | None:
    """What turns `old` into `new`: nodes and edges added or changed, ids removed; None if nothing."""
    (on, oe), (nn, ne) = old, new
    out = {
        "nodes": {k: v for k, v in nn.items() if on.get(k) != v},
        "removed_nodes": [k for k in on if k not in nn],
        "edges": {k: v for k, v in ne.items() if oe.get(k) != v},
        "removed_edges": [k for k in oe if k not in ne],
    }
    return out if any(out.values()) else None


def merge(first: dict, then: dict) -> dict:
    """One change that does what `first` then `then` do (for a screen that missed both)."""
    out = {}
    for part, removed in (("nodes", "removed_nodes"), ("edges", "removed_edges")):
        gone = set(then[removed])
        out[part] = {k: v for k, v in first[part].items() if k not in gone} | then[part]
        out[removed] = sorted((set(first[removed]) - set(then[part])) | gone)
    return out


def apply(view: tuple[dict, dict], change: dict) -> tuple[dict, dict]:
    """`change` applied to a copy of `view` (what a screen does with each diff)."""
    nodes, edges = dict(view[0]), dict(view[1])
    for k in change["removed_nodes"]:
        nodes.pop(k, None)
    for k in change["removed_edges"]:
        edges.pop(k, None)
    nodes.update(change["nodes"])
    edges.update(change["edges"])
    return nodes, edges

"""The S-graph's elements as the API takes them: every one checked before anything is
stored, and a refusal that says which element and which field.

An external system's document is data from outside: a missing label, a coordinate of
1e999, a field nested 900 deep or an unknown kind stored as sent would break every
screen that draws it. This module only checks shape and range (it runs in a worker
process, off the server's interpreter); that edges join known nodes is checked where
the graph is, in `sgraph_link.ingest`, before the change is applied.
"""

from __future__ import annotations

import json
import math
import re

from sgraph_link.graph import BEHAVIORS, FRONTIER, OBJECT, PLACE

FORMAT = "behavior-oriented-sgraph/1"
#: How far from the map's origin a coordinate may lie, m (a building, not a planet).
COORD_LIMIT = 10_000.0
MAX_NODES = 50_000  # per whole document
MAX_EDGES = 200_000
MAX_CHANGE_ELEMENTS = 10_000  # nodes and edges in one change
MAX_DEPTH = 6  # nesting of an object's "extra"
MAX_STRING = 256
MAX_EXTRA_KEYS = 32
MAX_REFS = 1_000  # ids listed in one field ("objects", "seen_from")
STATUSES = ("new", "requested", "handled", "declined")
ID = re.compile(r"[A-Za-z0-9_.:\-]{1,64}")


class SchemaError(ValueError):
    """What is wrong and where: the element's id (or its place in the list) and field."""

    def __init__(self, element: str, field: str, why: str):
        super().__init__(f"{element}: {field}: {why}")
        self.element, self.field, self.why = element, field, why

    def to_dict(self) -> dict:
        return {"error": str(self), "element": self.element, "field": self.field}


def _finite(v, where: str, field: str, low: float = -COORD_LIMIT, high: float = COORD_LIMIT) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise SchemaError(where, field, f"must be a number, not {type(v).__name__}")
    f = float(v)
    if not math.isfinite(f) or not low <= f <= high:
        raise SchemaError(where, field, f"must be finite and within [{low:g}, {high:g}]")
    return f


def _vector(v, n: tuple[int, ...], where: str, field: str) -> list[float]:
    if not isinstance(v, list) or len(v) not in n:
        raise SchemaError(where, field, f"must be a list of {' or '.join(map(str, n))} numbers")
    return [_finite(x, where, f"{field}[{i}]") for i, x in enumerate(v)]


def _string(v, where: str, field: str, limit: int = MAX_STRING) -> str:
    if not isinstance(v, str) or not 0 < len(v) <= limit:
        raise SchemaError(where, field, f"must be a non-empty string of at most {limit} characters")
    return v


def node_id(v, where: str, field: str = "id") -> str:
    if not isinstance(v, str) or not ID.fullmatch(v):
        raise SchemaError(where, field, "must be 1-64 letters, digits or _.:-")
    return v


def _refs(v, where: str, field: str) -> list[str]:
    if not isinstance(v, list) or len(v) > MAX_REFS:
        raise SchemaError(where, field, f"must be a list of at most {MAX_REFS} node ids")
    return [node_id(x, where, f"{field}[{i}]") for i, x in enumerate(v)]


def _plain(v, where: str, field: str, depth: int = 0):
    """JSON data of bounded depth, size and string length (an object's `extra`)."""
    if depth > MAX_DEPTH:
        raise SchemaError(where, field, f"nested deeper than {MAX_DEPTH}")
    if isinstance(v, dict):
        if len(v) > MAX_EXTRA_KEYS:
            raise SchemaError(where, field, f"more than {MAX_EXTRA_KEYS} keys")
        return {_string(k, where, field): _plain(x, where, f"{field}.{k}", depth + 1) for k, x in v.items()}
    if isinstance(v, list):
        if len(v) > MAX_EXTRA_KEYS:
            raise SchemaError(where, field, f"more than {MAX_EXTRA_KEYS} items")
        return [_plain(x, where, f"{field}[{i}]", depth + 1) for i, x in enumerate(v)]
    if isinstance(v, str):
        return _string(v, where, field) if v else v
    if isinstance(v, float | int) and not isinstance(v, bool):
        return _finite(v, where, field, -1e12, 1e12)
    if v is None or isinstance(v, bool):
        return v
    raise SchemaError(where, field, f"{type(v).__name__} is not JSON data")


FIELDS = {
    PLACE: {"id", "kind", "pose", "time", "link_ok", "objects", "grid"},
    OBJECT: {"id", "kind", "label", "position", "extra", "status", "seen_from", "time"},
    FRONTIER: {"id", "kind", "position", "size", "width", "source"},
}
REQUIRED = {PLACE: ("pose",), OBJECT: ("label", "position", "status"), FRONTIER: ("position",)}
EDGE_FIELDS = {"source", "target", "behavior", "objects", "cost", "valid", "rule", "reward"}


def node(raw, index: int) -> tuple[str, dict]:
    """(id, the node's data as the graph stores it), or SchemaError."""
    where = f"nodes[{index}]"
    if not isinstance(raw, dict):
        raise SchemaError(where, "-", "must be an object")
    nid = node_id(raw.get("id"), where)
    where = f"node {nid!r}"
    kind = raw.get("kind")
    if kind not in FIELDS:
        raise SchemaError(where, "kind", f"must be one of {', '.join(FIELDS)}, not {kind!r}")
    unknown = set(raw) - FIELDS[kind]
    if unknown:
        raise SchemaError(where, sorted(unknown)[0], f"is not a field of a {kind}")
    for f in REQUIRED[kind]:
        if f not in raw:
            raise SchemaError(where, f, "missing")
    time = _finite(raw.get("time", 0.0), where, "time", 0.0, 1e10)
    if kind == PLACE:
        grid = raw.get("grid")
        if grid is not None:
            grid = _grid(grid, where)
        link_ok = raw.get("link_ok", True)
        if not isinstance(link_ok, bool):
            raise SchemaError(where, "link_ok", "must be true or false")
        pose = _vector(raw["pose"], (3,), where, "pose")
        return nid, {
            "kind": kind,
            "pose": pose,
            "grid": grid,
            "objects": _refs(raw.get("objects", []), where, "objects"),
            "time": time,
            "link_ok": link_ok,
        }
    if kind == OBJECT:
        status = raw["status"]
        if status not in STATUSES:
            raise SchemaError(where, "status", f"must be one of {', '.join(STATUSES)}, not {status!r}")
        extra = _plain(raw.get("extra", {}), where, "extra")
        if not isinstance(extra, dict):
            raise SchemaError(where, "extra", "must be an object")
        return nid, {
            "kind": kind,
            "label": _string(raw["label"], where, "label", 64),
            "position": _vector(raw["position"], (2, 3), where, "position"),
            "extra": extra,
            "status": status,
            "time": time,
            "seen_from": _refs(raw.get("seen_from", []), where, "seen_from"),
        }
    size = raw.get("size", 0)
    if isinstance(size, bool) or not isinstance(size, int) or not 0 <= size <= 10**7:
        raise SchemaError(where, "size", "must be an integer from 0 to 10,000,000")
    source = raw.get("source")
    return nid, {
        "kind": kind,
        "position": _vector(raw["position"], (2,), where, "position"),
        "size": size,
        "width": _finite(raw.get("width", 0.0), where, "width", 0.0, 1e3),
        "source": None if source is None else node_id(source, where, "source"),
    }


def _grid(raw, where: str):
    from sgraph_link.grid import Grid

    if not isinstance(raw, dict):
        raise SchemaError(where, "grid", "must be an object or null")
    shape = raw.get("shape")
    if not (isinstance(shape, list) and len(shape) == 2 and all(isinstance(s, int) and 0 < s <= 2000 for s in shape)):
        raise SchemaError(where, "grid.shape", "must be two integers from 1 to 2000")
    for f, low, high in (
        ("x0", -COORD_LIMIT, COORD_LIMIT),
        ("y0", -COORD_LIMIT, COORD_LIMIT),
        ("resolution", 1e-3, 10.0),
    ):
        _finite(raw.get(f), where, f"grid.{f}", low, high)
    try:
        return Grid.from_dict(raw)
    except (KeyError, ValueError, TypeError) as e:
        raise SchemaError(where, "grid", f"unreadable: {e}") from None


def edge(raw, index: int) -> dict:
    """An edge's data as the graph stores it (with its ends), or SchemaError."""
    where = f"edges[{index}]"
    if not isinstance(raw, dict):
        raise SchemaError(where, "-", "must be an object")
    source, target = node_id(raw.get("source"), where, "source"), node_id(raw.get("target"), where, "target")
    behavior = raw.get("behavior")
    if behavior not in BEHAVIORS:
        raise SchemaError(where, "behavior", f"must be one of {', '.join(BEHAVIORS)}, not {behavior!r}")
    where = f"edge {source}>{target}:{behavior}"
    unknown = set(raw) - EDGE_FIELDS
    if unknown:
        raise SchemaError(where, sorted(unknown)[0], "is not a field of an edge")
    valid = raw.get("valid", True)
    if not isinstance(valid, bool):
        raise SchemaError(where, "valid", "must be true or false")
    rule = raw.get("rule")
    return {
        "source": source,
        "target": target,
        "behavior": behavior,
        "objects": _refs(raw.get("objects", []), where, "objects"),
        "cost": _finite(raw.get("cost", 1.0), where, "cost", 0.0, 1e6),
        "valid": valid,
        "rule": None if rule is None else _string(rule, where, "rule", 64),
        "reward": _finite(raw.get("reward", 0.0), where, "reward", -1e6, 1e6),
    }


def edge_key(raw, index: int, where: str) -> tuple[str, str, str]:
    if not isinstance(raw, dict):
        raise SchemaError(f"{where}[{index}]", "-", "must be {source, target, behavior}")
    key = (
        node_id(raw.get("source"), f"{where}[{index}]", "source"),
        node_id(raw.get("target"), f"{where}[{index}]", "target"),
    )
    behavior = raw.get("behavior")
    if behavior not in BEHAVIORS:
        raise SchemaError(f"{where}[{index}]", "behavior", f"must be one of {', '.join(BEHAVIORS)}")
    return key[0], key[1], behavior


def _loads(body: bytes):
    try:
        return json.loads(body, parse_constant=_no_constant, parse_float=_float)
    except RecursionError:
        raise SchemaError("document", "-", "nested too deep") from None
    except (ValueError, UnicodeDecodeError) as e:
        if isinstance(e, SchemaError):
            raise
        raise SchemaError("document", "-", f"not JSON: {e}") from None


def _float(text: str) -> float:
    f = float(text)
    if not math.isfinite(f):
        raise SchemaError("document", "-", f"{text[:20]} is not a finite number")
    return f


def _no_constant(name: str):
    raise SchemaError("document", "-", f"{name} is not a number JSON allows")


def _list(d: dict, key: str, limit: int, where: str) -> list:
    v = d.get(key, [])
    if not isinstance(v, list):
        raise SchemaError(where, key, "must be a list")
    if len(v) > limit:
        raise SchemaError(where, key, f"more than {limit:,} in one request")
    return v


def parse_document(body: bytes) -> dict:
    """A whole graph (a first load): {"version", "nodes": {id: data}, "edges": [...]}."""
    d = _loads(body)
    if not isinstance(d, dict) or d.get("format") != FORMAT:
        raise SchemaError("document", "format", f"must be {FORMAT!r}")
    version = d.get("version")
    nodes: dict[str, dict] = {}
    for i, raw in enumerate(_list(d, "nodes", MAX_NODES, "document")):
        nid, data = node(raw, i)
        if nid in nodes:
            raise SchemaError(f"node {nid!r}", "id", "appears twice")
        nodes[nid] = data
    edges = [edge(raw, i) for i, raw in enumerate(_list(d, "edges", MAX_EDGES, "document"))]
    return {
        "version": None if version is None else _string(version, "document", "version", 64),
        "nodes": nodes,
        "edges": edges,
    }


def parse_change(body: bytes) -> dict:
    """One change: {"version", "seq", "add"/"change": {"nodes", "edges"}, "remove":
    {"nodes": [ids], "edges": [{source, target, behavior}]}}."""
    d = _loads(body)
    if not isinstance(d, dict):
        raise SchemaError("change", "-", "must be an object")
    unknown = set(d) - {"version", "seq", "add", "change", "remove"}
    if unknown:
        raise SchemaError("change", sorted(unknown)[0], "is not a field of a change")
    seq = d.get("seq")
    if isinstance(seq, bool) or not isinstance(seq, int) or not 1 <= seq < 2**53:
        raise SchemaError("change", "seq", "must be an integer from 1 on")
    out: dict = {"version": _string(d.get("version"), "change", "version", 64), "seq": seq}
    total = 0
    for part in ("add", "change", "remove"):
        p = d.get(part, {})
        if not isinstance(p, dict) or set(p) - {"nodes", "edges"}:
            raise SchemaError("change", part, "must be {nodes, edges}")
        raw_nodes, raw_edges = (
            _list(p, "nodes", MAX_CHANGE_ELEMENTS, part),
            _list(p, "edges", MAX_CHANGE_ELEMENTS, part),
        )
        total += len(raw_nodes) + len(raw_edges)
        if total > MAX_CHANGE_ELEMENTS:
            raise SchemaError("change", part, f"more than {MAX_CHANGE_ELEMENTS:,} elements in one change")
        if part == "remove":
            out[part] = {
                "nodes": [node_id(x, f"remove.nodes[{i}]") for i, x in enumerate(raw_nodes)],
                "edges": [edge_key(x, i, "remove.edges") for i, x in enumerate(raw_edges)],
            }
        else:
            out[part] = {
                "nodes": dict(node(x, i) for i, x in enumerate(raw_nodes)),
                "edges": [edge(x, i) for i, x in enumerate(raw_edges)],
            }
    return out


def checked(parse, body: bytes):
    """`parse(body)` for a worker process: the result, or the refusal as data (an
    exception with extra fields does not always survive the trip back)."""
    try:
        return True, parse(body)
    except SchemaError as e:
        return False, e.to_dict()

"""An external S-graph system at a building's scale: a whole graph once, then numbered
changes; every element checked at the door, a refusal that names the element and the
field and stores nothing; a gap asked for; a console's job choice sent to the system
and its answer, both in the timeline; the graph kept out of the server's interpreter
(`sgraph_link.ingest`, `sgraph_link.store`, `sgraph_link.jobs`)."""

import gc
import json
import os
import signal
import time

import httpx
import pytest
from helpers import local_config, wait_for

from sgraph_link import graph_view
from sgraph_link.ingest import GraphIngest
from sgraph_link.schema import SchemaError, parse_change, parse_document
from teleop_server.serve import ServerThread

FORMAT = "behavior-oriented-sgraph/1"


def place(i: int, x: float | None = None) -> dict:
    return {"id": f"p{i}", "kind": "place", "pose": [float(i) if x is None else x, 0.0, 0.0]}


def go(a: str, b: str) -> dict:
    return {"source": a, "target": b, "behavior": "goTo", "cost": 1.0}


def building(n: int) -> dict:
    nodes = [place(i) for i in range(n)]
    edges = [go(f"p{i}", f"p{i + 1}") for i in range(n - 1)]
    return {"format": FORMAT, "version": "b1", "nodes": nodes, "edges": edges}


def change(seq: int, **parts) -> dict:
    return {"version": "b1", "seq": seq} | parts


@pytest.fixture(scope="module")
def server():
    with ServerThread(local_config(eye_size=240, autonomy="external")) as srv:
        yield srv


def put(srv, doc) -> httpx.Response:
    auth = {"Authorization": f"Bearer {srv.config.sgraph_token}"}
    return httpx.put(srv.url + "/api/sgraph", headers=auth, content=json.dumps(doc), timeout=30)


def stored(srv) -> dict:
    auth = {"Authorization": f"Bearer {srv.config.token}"}
    return httpx.get(srv.url + "/api/sgraph", headers=auth, timeout=30).json()


def post(srv, doc, raw: bytes | None = None) -> httpx.Response:
    auth = {"Authorization": f"Bearer {srv.config.sgraph_token}"}
    return httpx.post(srv.url + "/api/sgraph/changes", headers=auth, content=raw or json.dumps(doc), timeout=30)


GARBAGE = [
    # (what is sent, the element named, the field named)
    ({"id": "o1", "kind": "object", "position": [1, 2], "status": "new"}, "node 'o1'", "label"),
    ({"id": "o1", "kind": "object", "label": "bottle", "position": [1, 2]}, "node 'o1'", "status"),
    ({"id": "p9", "kind": "room", "pose": [0, 0, 0]}, "node 'p9'", "kind"),
    ({"id": "p9", "kind": "place", "pose": [1e300, 0, 0]}, "node 'p9'", "pose[0]"),
    ({"id": "p9", "kind": "place", "pose": [0, 0, 0], "colour": "red"}, "node 'p9'", "colour"),
    (
        {
            "id": "o2",
            "kind": "object",
            "label": "x",
            "position": [0, 0],
            "status": "new",
            "extra": json.loads("[" * 900 + "]" * 900),
        },
        "node 'o2'",
        "extra",
    ),
    ({"id": "o3", "kind": "object", "label": "x" * 5000, "position": [0, 0], "status": "new"}, "node 'o3'", "label"),
]


@pytest.mark.parametrize("bad,element,field", GARBAGE)
def test_a_bad_element_is_refused_naming_it_and_its_field_and_nothing_is_stored(server, bad, element, field):
    assert put(server, building(3)).status_code == 200
    before = stored(server)
    doc = building(3)
    doc["nodes"].append(bad)
    r = put(server, doc)
    assert r.status_code == 422, r.text
    assert r.json()["element"] == element and r.json()["field"].startswith(field), r.json()
    r = post(server, change(1, add={"nodes": [bad]}))
    assert r.status_code == 422 and r.json()["element"] == element and r.json()["field"].startswith(field)
    assert stored(server) == before


def test_an_edge_to_an_unknown_node_and_a_pose_of_1e999_are_refused_and_the_consoles_keep_their_updates(server):
    assert put(server, building(3)).status_code == 200
    doc = building(3)
    doc["edges"].append(go("p2", "ghost"))
    r = put(server, doc)
    assert r.status_code == 422 and r.json()["field"] == "target" and "ghost" in r.json()["error"]
    r = post(server, change(1, add={"edges": [go("p0", "nowhere")]}))
    assert r.status_code == 422 and r.json()["field"] == "target"
    raw = json.dumps(change(1, add={"nodes": [place(7)]})).replace('"pose": [7.0', '"pose": [1e999')
    r = post(server, None, raw=raw.encode())
    assert r.status_code == 422 and "finite" in r.json()["error"]
    # Nothing was stored: the next change is still number 1, and it applies.
    r = post(server, change(1, add={"nodes": [place(3)], "edges": [go("p2", "p3")]}))
    assert r.status_code == 200 and r.json()["seq"] == 1
    assert server.runtime.authority.store.view[1]["p2>p3:goTo"]["source"] == "p2"


def test_a_batch_past_the_cap_is_refused_at_the_door_in_milliseconds(server):
    # 22 MB of places: refused from its Content-Length before a byte of it is read.
    big = b'{"format": "behavior-oriented-sgraph/1", "nodes": [' + b" " * (22 * 1024 * 1024) + b"]}"
    auth = {"Authorization": f"Bearer {server.config.sgraph_token}"}
    t0 = time.perf_counter()
    r = httpx.put(server.url + "/api/sgraph", headers=auth, content=big, timeout=30)
    took = time.perf_counter() - t0
    print(f"\n22 MB batch refused {r.status_code} in {took * 1e3:.0f} ms")
    assert r.status_code == 413
    r = post(server, None, raw=b'{"seq": 1, "add": {"nodes": [' + b" " * (3 * 1024 * 1024) + b"]}}")
    assert r.status_code == 413


def test_changes_apply_in_order_and_a_gap_is_asked_for(server):
    assert put(server, building(4)).json()["seq"] == 0
    assert post(server, change(1, change={"nodes": [place(0, x=-5.0)]})).json()["seq"] == 1
    r = post(server, change(3, add={"nodes": [place(9)]}))
    assert r.status_code == 409 and r.json()["gap"] == [2, 2] and r.json()["expected"] == 2
    assert "p9" not in server.runtime.authority.store.view[0]
    assert post(server, change(2, remove={"nodes": ["p3"]})).json()["seq"] == 2
    assert post(server, change(2, remove={"nodes": ["p3"]})).json()["duplicate"]  # a resend changes nothing
    assert post(server, change(3, add={"nodes": [place(9)]})).json()["seq"] == 3
    r = post(server, change(4, add={"nodes": [place(9)]}) | {"version": "old"})
    assert r.status_code == 409 and r.json()["version"] == "b1"
    nodes, edges = server.runtime.authority.store.view
    assert nodes["p0"]["x"] == -5.0 and "p3" not in nodes and "p9" in nodes
    assert "p2>p3:goTo" not in edges and "p0>p1:goTo" in edges


def test_the_view_kept_by_changes_is_the_view_of_the_graph_rebuilt():
    """A screen's view, updated by each change (merged when it missed some), equals the
    view built from the graph; so nothing is rebuilt per change."""
    ingest = GraphIngest()
    ingest.load(parse_document(json.dumps(building(50)).encode()))
    rev0, _, screen = ingest.since(0)
    for seq in range(1, 21):
        c = change(
            seq,
            remove={"nodes": [f"p{seq}"]},
            change={"nodes": [place(seq + 20, x=100.0 + seq)]},
            add={"nodes": [place(100 + seq)], "edges": [go(f"p{100 + seq}", "p0")]},
        )
        ingest.apply(parse_change(json.dumps(c).encode()))
        if seq % 3 == 0:  # this screen looks only now and then: the changes merged
            rev0, d, _ = ingest.since(rev0)
            screen = graph_view.apply(screen, d)
    rev0, d, _ = ingest.since(rev0)
    screen = graph_view.apply(screen, d)
    assert screen == graph_view.light_view(ingest.graph) == ingest.view


def test_the_schema_refuses_nan_and_deep_documents_with_a_reason():
    with pytest.raises(SchemaError, match="NaN"):
        parse_document(b'{"format": "behavior-oriented-sgraph/1", "nodes": [{"id": "p", "pose": [NaN, 0, 0]}]}')
    with pytest.raises(SchemaError, match="nested too deep|must be"):
        parse_change(b'{"seq": 1, "version": "v", "add": ' + b"[" * 100000 + b"]" * 100000 + b"}")


def test_a_console_click_with_an_external_system_is_sent_to_it_and_its_answer_recorded(tmp_path):
    from test_console import command

    cfg = local_config(eye_size=240, autonomy="external", timeline=tmp_path / "timeline.jsonl")
    with ServerThread(cfg) as srv:
        auth = {"Authorization": f"Bearer {cfg.sgraph_token}"}
        assert put(srv, building(5)).status_code == 200
        rt = srv.runtime
        # The external system commands at level 2 (the operator picks its jobs): a click
        # on the console becomes a job sent to it.
        started = {"event": "start_autonomy", "args": {"level": 2}}
        assert httpx.post(srv.url + "/api/authority/events", headers=auth, json=started).json()["accepted"]
        r = command(srv, cfg.token, type="select_job", job="p4")
        assert r.status_code == 200, r.text
        jobs = httpx.get(srv.url + "/api/sgraph/jobs?since=1&wait=5", headers=auth).json()["jobs"]
        assert [(j["target"], j["level"], j["answer"]) for j in jobs] == [("p4", 2, None)]
        r = httpx.post(
            f"{srv.url}/api/sgraph/jobs/{jobs[0]['id']}/answer",
            headers=auth,
            json={"accepted": True, "reason": "planned"},
        )
        assert r.status_code == 200 and r.json()["answer"]["accepted"]
        again = httpx.post(f"{srv.url}/api/sgraph/jobs/{jobs[0]['id']}/answer", headers=auth, json={"accepted": False})
        assert again.status_code == 409
        assert command(srv, cfg.token, type="select_job", job="nowhere").status_code == 422
        kinds = [e["kind"] for e in rt.authority.handover.timeline.page(0, 500)[1]]
        assert "job_sent" in kinds and "job_answered" in kinds
        assert rt.authority.handover.state.commander == "autonomy" and rt.authority.handover.state.level == 2


def test_a_building_is_kept_out_of_the_servers_collector(server):
    """5,000 places kept in the server's interpreter are some 100,000 objects that each full
    pass of the garbage collector walks with the interpreter held; in the store's worker
    they cost the server only the screens' view, which the collector stops tracking."""
    from teleop_benchmarks.ingest import building as big_building

    nodes, edges = big_building(5000)
    gc.collect()
    before = len(gc.get_objects())
    doc = {"format": FORMAT, "version": "big", "nodes": nodes, "edges": edges}
    r = put(server, doc)
    assert r.status_code == 200, r.text
    assert len(server.runtime.authority.store.view[0]) == len(nodes)
    gc.collect()
    grown = len(gc.get_objects()) - before
    print(f"\nobjects the server's collector tracks after a 5,000-place building: {grown:+,}")
    assert grown < 5_000, grown


def test_a_store_that_dies_takes_its_graph_and_asks_for_it_whole(tmp_path):
    with ServerThread(local_config(eye_size=240, autonomy="external")) as srv:
        assert put(srv, building(4)).status_code == 200
        assert post(srv, change(1, add={"nodes": [place(7)]})).status_code == 200
        store = srv.runtime.authority.store
        os.kill(store.worker_pid(), signal.SIGKILL)
        r = post(srv, change(2, add={"nodes": [place(8)]}))
        assert r.status_code == 503 and "whole" in r.json()["error"]
        assert store.view == ({}, {})  # the screens are told the graph is gone
        r = post(srv, change(2, add={"nodes": [place(8)]}))
        assert r.status_code == 409 and "whole" in r.json()["error"]
        assert put(srv, building(4)).status_code == 200  # a new worker takes the graph again
        assert wait_for(lambda: "p3" in store.view[0], 5)
        assert post(srv, change(1, add={"nodes": [place(8)]})).status_code == 200


def test_the_ingest_benchmark_streams_a_building_to_a_console(tmp_path):
    from teleop_benchmarks import ingest as bench

    figures = bench.run(quick=True, out_dir=tmp_path)
    for n in bench.QUICK_SIZES:
        expected = len(bench.building(n)[0])
        assert figures[f"places_{n}.places_on_the_console"] == expected, figures  # every change applied
        assert 0 < figures[f"places_{n}.change_to_console_ms_p50"] < 5000, figures  # and reached the console
        for what in ("health", "ping"):
            assert figures[f"places_{n}.{what}_ms_during_p99"] > 0, (what, figures)
    assert (tmp_path / "ingest.png").stat().st_size > 10_000

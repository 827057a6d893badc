"""`teleop bench ingest`: an external S-graph system pushing a building, as changes at a
real rate, while an operator is connected and in control.

At each size (1,000, 5,000 and 20,000 places) a server with `--autonomy external`
starts empty; the pusher loads the building's first rooms whole, then sends the rest
as numbered changes of 250 places (rooms behind doors, hazards, edges) ten times a
second through `POST /api/sgraph/changes`. Meanwhile it measures what the issue is
about: `/api/health` and the operator's data-channel ping before and during the ingest
(p50/p95/p99), how many times the control loop held the robot for a starved network
thread, and how long a change takes to reach a console (the API's answer -> the
console stream's update carrying its first node).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import threading
import time
from pathlib import Path

import httpx

from teleop_core.figures import commit_label, figure
from teleop_core.stats import percentiles

SIZES = (1000, 5000, 20000)
QUICK_SIZES = (500, 2000)
BATCH = 250  # places per change
RATE = 10.0  # changes per second
FIRST = 250  # places in the first, whole, load
BEFORE = 3.0  # s measured before the ingest


def building(n: int) -> tuple[list[dict], list[dict]]:
    """Rooms of 13 places on a grid 1.5 m apart, a corridor joining them, a door into
    every room, a hazard in every tenth: about 2.9 edges a place (as a real building's)."""
    nodes, edges = [], []
    for i in range(n):
        room, k = divmod(i, 13)
        x, y = 1.5 * (k % 4) + 8.0 * (room % 25), 1.5 * (k // 4) + 8.0 * (room // 25)
        nodes.append({"id": f"p{i}", "kind": "place", "pose": [x, y, 0.0]})
        for j in (i - 1 if k % 4 else None, i - 4 if k >= 4 else None):  # its neighbours on the room's grid
            if j is not None:
                edges += [
                    {"source": f"p{j}", "target": f"p{i}", "behavior": "goTo", "cost": 1.5},
                    {"source": f"p{i}", "target": f"p{j}", "behavior": "goTo", "cost": 1.5},
                ]
        if k == 0 and room > 0:
            edges.append({"source": f"p{i - 13}", "target": f"p{i}", "behavior": "openDoor", "cost": 4.0})
        if k == 6 and room % 10 == 0:
            nodes.append(
                {
                    "id": f"hazard{room}",
                    "kind": "object",
                    "label": "chemical container",
                    "position": [x + 0.3, y, 0.8],
                    "status": "new",
                }
            )
            edges.append({"source": f"p{i}", "target": f"hazard{room}", "behavior": "requestTeleop", "cost": 2.0})
    return nodes, edges


def batches(n: int) -> tuple[dict, list[dict]]:
    """The first load and the changes after it (edges go with the batch of their later end)."""
    nodes, edges = building(n)
    order = {nd["id"]: i for i, nd in enumerate(nodes)}
    cut = lambda e: max(order[e["source"]], order[e["target"]])  # noqa: E731
    first_n = next(i for i, nd in enumerate(nodes) if nd["id"] == f"p{min(FIRST, n) - 1}") + 1
    doc = {
        "format": "behavior-oriented-sgraph/1",
        "version": "building",
        "nodes": nodes[:first_n],
        "edges": [e for e in edges if cut(e) < first_n],
    }
    changes, start, seq = [], first_n, 0
    while start < len(nodes):
        end = min(len(nodes), start + BATCH)
        seq += 1
        part = {"nodes": nodes[start:end], "edges": [e for e in edges if start <= cut(e) < end]}
        changes.append({"version": "building", "seq": seq, "add": part})
        start = end
    return doc, changes


class Probe(threading.Thread):
    """Polls /api/health every 20 ms, each answer's time kept with when it was asked."""

    def __init__(self, url: str):
        super().__init__(daemon=True)
        self.url, self.done = url, threading.Event()
        self.samples: list[tuple[float, float]] = []

    def run(self) -> None:
        with httpx.Client(timeout=10) as http:
            while not self.done.is_set():
                t0 = time.perf_counter()
                http.get(self.url + "/api/health")
                self.samples.append((time.time(), (time.perf_counter() - t0) * 1e3))
                time.sleep(0.02)


class ConsoleWatch(threading.Thread):
    """A console's stream: when each node first arrived in a graph update."""

    def __init__(self, url: str, token: str):
        super().__init__(daemon=True)
        self.url, self.token, self.ready = url, token, threading.Event()
        self.seen: dict[str, float] = {}
        self.done = threading.Event()

    def run(self) -> None:
        headers = {"Authorization": f"Bearer {self.token}"}
        with httpx.stream("GET", self.url + "/api/console/events", headers=headers, timeout=None) as r:
            for line in r.iter_lines():
                if self.done.is_set():
                    return
                if not line.startswith("data: "):
                    continue
                self.ready.set()
                m = json.loads(line[6:])
                now = time.time()
                for nid in (m.get("graph") or {}).get("nodes", {}):
                    self.seen.setdefault(nid, now)


def _watch(conn, url: str, token: str) -> None:
    """The health probe and a console's stream in a process of their own (on another
    machine in the field), so that what they measure is the server, not the pusher's or
    the operator's share of this process."""
    from teleop_core.parent_watch import watch_parent

    watch_parent(lambda: os._exit(0))
    probe, watch = Probe(url), ConsoleWatch(url, token)
    probe.start()
    watch.start()
    watch.ready.wait(20)
    conn.send("ready")
    conn.recv()  # "stop"
    probe.done.set()
    watch.done.set()
    conn.send({"health": list(probe.samples), "seen": dict(watch.seen)})


def _serve(conn, tokens: dict) -> None:
    """The server in a process of its own (as on the robot: the S-graph system, the
    operator and the probes are elsewhere), answering the bench's questions on `conn`."""
    from teleop_core import collector
    from teleop_core.parent_watch import watch_parent
    from teleop_server.config import ServerConfig, VideoSettings
    from teleop_server.serve import ServerThread

    watch_parent(lambda: os._exit(0))
    cfg = ServerConfig(
        http=True,
        host="127.0.0.1",
        port=0,
        autonomy="external",
        camera="test-pattern",
        video=VideoSettings(eye_size=240, fps=15),
        **tokens,
    )
    with ServerThread(cfg) as srv:
        collector.settle()  # as `teleop serve` does once it is up
        conn.send(srv.url)
        while conn.recv() != "stop":
            rt = srv.runtime
            conn.send(
                {"stalls": rt.control.stalls, "faults": dict(rt.faults), "places": len(rt.authority.store.view[0])}
            )


async def _operate(url: str, token: str, push) -> dict:
    """The operator connected throughout, pinging on its data channel while `push` runs."""
    from teleop_clients.python_client import TeleopClient

    c = TeleopClient(url, token, name="bench")
    await c.connect()
    pings, sent = [], {}
    c.channels["control"].on("message", lambda raw: pong(json.loads(raw), time.perf_counter()))

    def pong(m: dict, at: float) -> None:
        if m.get("type") == "pong" and m.get("id") in sent:
            wall, t0 = sent.pop(m["id"])
            pings.append((wall, (at - t0) * 1e3))

    pusher = asyncio.get_running_loop().run_in_executor(None, push)
    k, start = 0, time.time()
    while not pusher.done() or time.time() - start < BEFORE:
        k += 1
        sent[k] = (time.time(), time.perf_counter())
        c.send_control({"type": "ping", "id": k})
        await asyncio.sleep(0.05)
    result = await pusher
    await asyncio.sleep(0.5)
    await c.close()
    return result | {"pings": pings}


def _push(url: str, token: str, doc: dict, changes: list, bodies: list, ask, bar) -> dict:
    """The external system: the first graph whole, then the changes at RATE, each answer timed."""
    time.sleep(BEFORE)
    before, faults = ask(), 0
    auth = {"Authorization": f"Bearer {token}"}
    answers, firsts = [], []
    with httpx.Client(base_url=url, headers=auth, timeout=60) as http:
        began = time.time()
        http.put("/api/sgraph", content=json.dumps(doc)).raise_for_status()
        for i, (ch, body) in enumerate(zip(changes, bodies)):
            time.sleep(max(0.0, began + (i + 1) / RATE - time.time()))
            t0 = time.perf_counter()
            http.post("/api/sgraph/changes", content=body).raise_for_status()
            answers.append((time.perf_counter() - t0) * 1e3)
            firsts.append((ch["add"]["nodes"][0]["id"], time.time()))
            bar.update(1)
        ended = time.time()
    time.sleep(2.0)  # the last change's way to the console
    after = ask()
    faults = len(after["faults"])
    return {
        "began": began,
        "ended": ended,
        "answers": answers,
        "firsts": firsts,
        "stalls": after["stalls"] - before["stalls"],
        "faults": faults,
        "places": after["places"],
    }


def one_size(n: int, bar) -> dict:
    import multiprocessing
    import secrets

    tokens = {k: secrets.token_urlsafe(12) for k in ("token", "sgraph_token", "observer_token")}
    doc, changes = batches(n)
    bodies = [json.dumps(ch).encode() for ch in changes]  # encoded before: the pusher only sends
    ctx = multiprocessing.get_context("spawn")
    conn, child_end = ctx.Pipe()
    # Not a daemon: the server starts its own parser worker; it stops with this process
    # (watch_parent) or when the bench is done.
    server = ctx.Process(target=_serve, args=(child_end, tokens))
    server.start()
    child_end.close()  # a server that fails to start then ends the bench's wait
    try:
        url = conn.recv()

        def ask() -> dict:
            conn.send("ask")
            return conn.recv()

        watch_conn, watch_end = ctx.Pipe()
        watcher = ctx.Process(target=_watch, args=(watch_end, url, tokens["observer_token"]), daemon=True)
        watcher.start()
        watch_end.close()
        watch_conn.recv()  # "ready"

        push = lambda: _push(url, tokens["sgraph_token"], doc, changes, bodies, ask, bar)  # noqa: E731
        out = asyncio.run(_operate(url, tokens["token"], push))
        watch_conn.send("stop")
        watched = watch_conn.recv()
        watcher.join(10)
        seen = watched["seen"]
        out["to_console"] = [(seen[nid] - t) * 1e3 for nid, t in out["firsts"] if nid in seen]
    finally:
        with contextlib.suppress(OSError, BrokenPipeError):
            conn.send("stop")
        server.join(30)
        if server.is_alive():
            server.kill()
    split = lambda xs: ([v for t, v in xs if t < out["began"]], [v for t, v in xs if out["began"] <= t <= out["ended"]])  # noqa: E731
    out["health"], out["ping"] = split(watched["health"]), split(out["pings"])
    return out


def run(quick: bool = False, out_dir: Path | None = None) -> dict:
    from tqdm import tqdm

    sizes = QUICK_SIZES if quick else SIZES
    total = sum(len(batches(n)[1]) for n in sizes)
    per: dict[int, dict] = {}
    with tqdm(total=total, desc="graph changes", unit="change", mininterval=1.0) as bar:
        for n in sizes:
            per[n] = one_size(n, bar)
    results: dict = {}
    for n, r in per.items():
        for what in ("health", "ping"):
            before, during = (percentiles(v) for v in r[what])
            for p in ("p50", "p99"):
                results[f"places_{n}.{what}_ms_before_{p}"] = before[p]
                results[f"places_{n}.{what}_ms_during_{p}"] = during[p]
        for what, key in (("change_answer_ms", "answers"), ("change_to_console_ms", "to_console")):
            for p, v in percentiles(r[key]).items():
                results[f"places_{n}.{what}_{p}"] = v
        results[f"places_{n}.robot_held_for_the_network"] = r["stalls"]
        results[f"places_{n}.faults_after"] = r["faults"]
        results[f"places_{n}.places_on_the_console"] = r["places"]
    if out_dir is not None:
        _plot(per, Path(out_dir))
    return results


def _plot(per: dict, out_dir: Path) -> None:
    with figure(out_dir / "ingest.png", 1, 2, figsize=(11, 4)) as (fig, axes):
        sizes = sorted(per)
        for ax, what in zip(axes, ("health", "ping")):
            for j, (phase, colour) in enumerate((("before", "tab:grey"), ("during", "tab:red"))):
                vals = [percentiles(per[n][what][j])["p99"] for n in sizes]
                ax.bar([i + 0.4 * j for i in range(len(sizes))], vals, 0.4, color=colour, label=f"{phase} the ingest")
            ax.set_xticks([i + 0.2 for i in range(len(sizes))], [f"{n:,} places" for n in sizes])
            ax.set_ylabel(f"{'/api/health' if what == 'health' else 'data-channel ping'} p99 (ms)")
            ax.legend()
        fig.suptitle(f"teleop bench ingest: an S-graph system pushing a building as changes ({commit_label()})")

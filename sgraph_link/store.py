"""The external S-graph kept in a worker process of its own, and the server's copy of
what screens draw of it.

A building of 20,000 places is hundreds of thousands of Python objects. Kept in the
server's interpreter, each full pass of the garbage collector walks them all with the
interpreter held (100-200 ms a pass, measured while a building streamed in), and the
robot's network thread waits. So the graph, the JSON, the schema, the checks against
the graph and the changes all live in one spawned worker (a `GraphIngest` there); the
server keeps only the screens' view (flat dicts of numbers and strings, which the
collector stops tracking) and the numbered diffs the worker sends back. A worker that
dies takes the graph with it: the screens are told the graph is gone, and the next
change is answered 409 "send the graph whole", as for a graph never loaded.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import json
import multiprocessing
import os
import threading

from sgraph_link import schema
from sgraph_link.ingest import GraphIngest, Refused
from sgraph_link.view_log import ViewLog

_graph: GraphIngest | None = None  # in the worker only


def _worker_start(server: int) -> None:
    """The worker ends with the server, even one killed without a goodbye."""
    from teleop_core.parent_watch import watch_parent

    global _graph
    _graph = GraphIngest()
    watch_parent(lambda: os._exit(0), parent=server)


def _write(parse, write, body: bytes) -> tuple[int, dict, dict | None]:
    """In the worker: (status, answer, the screens' diff) for one request; nothing is
    stored unless every check passed."""
    assert _graph is not None
    try:
        before = _graph.screens.revision
        answer = write(parse(body))
        return 200, answer, _graph.since(before)[1]
    except schema.SchemaError as e:
        return 422, e.to_dict(), None
    except Refused as e:
        return e.status, e.body, None


def _load(body: bytes):
    assert _graph is not None
    return _write(schema.parse_document, _graph.load, body)


def _apply(body: bytes):
    assert _graph is not None
    return _write(schema.parse_change, _graph.apply, body)


def _document() -> bytes | None:
    assert _graph is not None
    return json.dumps(_graph.document()).encode() if _graph.loaded else None


class GraphStore:
    """The server's side: requests to the worker, in order, and the view it keeps."""

    def __init__(self) -> None:
        self._pool: concurrent.futures.ProcessPoolExecutor | None = None
        self._lock = threading.Lock()
        self._writes: asyncio.Lock | None = None  # made on the loop that uses it
        self.screens = ViewLog()
        self.loaded = False

    def start(self) -> None:
        with self._lock:
            if self._pool is None:
                ctx = multiprocessing.get_context("spawn")  # never fork a threaded server
                self._pool = concurrent.futures.ProcessPoolExecutor(
                    1, mp_context=ctx, initializer=_worker_start, initargs=(os.getpid(),)
                )
                self._pool.submit(int)  # the worker starts now, not on the first request

    def close(self) -> None:
        with self._lock:
            if self._pool is not None:
                self._pool.shutdown(wait=True, cancel_futures=True)
                self._pool = None

    def worker_pid(self) -> int | None:
        with self._lock:
            procs = dict(self._pool._processes) if self._pool is not None else {}  # type: ignore[attr-defined]
        return next(iter(procs.values())).pid if procs else None

    async def _call(self, fn, *args):
        self.start()
        assert self._pool is not None
        try:
            return await asyncio.wrap_future(self._pool.submit(fn, *args))
        except concurrent.futures.process.BrokenProcessPool:
            with self._lock:
                self._pool = None  # the next request starts a new, empty worker
            self._forget()
            raise Refused(503, {"error": "the S-graph store stopped: send the graph whole again"}) from None

    def _forget(self) -> None:
        """The worker's graph is gone: so is the screens' copy of it."""
        self.loaded = False
        nodes, edges = self.screens.view
        if nodes or edges:
            gone = {"nodes": {}, "removed_nodes": list(nodes), "edges": {}, "removed_edges": list(edges)}
            self.screens.record(({}, {}), gone)

    async def _written(self, fn, body: bytes) -> dict:
        if self._writes is None:
            self._writes = asyncio.Lock()
        async with self._writes:  # the worker's order is the screens' order
            status, answer, diff = await self._call(fn, body)
            if status != 200:
                raise Refused(status, answer)
            await asyncio.to_thread(self.screens.advance, diff)
            self.loaded = True
            return answer

    async def load(self, body: bytes) -> dict:
        """A whole graph (a first load, or starting over), as the sender's bytes."""
        return await self._written(_load, body)

    async def apply(self, body: bytes) -> dict:
        """One numbered change, as the sender's bytes."""
        return await self._written(_apply, body)

    async def document(self) -> bytes | None:
        """The whole graph as JSON, encoded in the worker; None before a first load."""
        return await self._call(_document)

    # -- what screens and the job board read -----------------------------------------
    @property
    def view(self) -> tuple[dict, dict]:
        return self.screens.view

    def since(self, revision: int) -> tuple[int, dict | None, tuple[dict, dict]]:
        return self.screens.since(revision)

    def has(self, nid: str) -> bool:
        return nid in self.screens.view[0]

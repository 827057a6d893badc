"""The JSON API through which an external S-graph system reads and writes the graph
and drives the same handover as the built-in autonomy. Documented in docs/sgraph-api.md.

The external system has its own credential and an autonomy's rights only: it may ask
for the operator, start when the robot is released to nobody, and report arrival; it
can never answer for the operator, take over, reset an e-stop or declare the operator
lost. The server stamps the source of every entry it writes.
"""

from __future__ import annotations

import asyncio
import time

from fastapi import APIRouter, Depends, HTTPException, Request
from fastapi.responses import JSONResponse, Response
from pydantic import BaseModel, ConfigDict, Field

from sgraph_link.authority import EVENTS
from sgraph_link.ingest import Refused

#: What an autonomy may send: everything else is the operator's or the server's.
EXTERNAL_EVENTS = ("request_teleop", "start_autonomy", "arrived_home")
EXTERNAL_SOURCE = "external S-graph"
MAX_TIMELINE_PAGE = 500


class JobAnswer(BaseModel):
    """The external system's answer to a job chosen on a console."""

    model_config = ConfigDict(extra="forbid")

    accepted: bool
    reason: str = Field("", max_length=200)


class AuthorityEvent(BaseModel):
    """An authority event from an external S-graph system, as the API takes it."""

    model_config = ConfigDict(extra="forbid")  # no "source": the server stamps it

    event: str = Field(..., description=f"one of {', '.join(EXTERNAL_EVENTS)}")
    args: dict = Field(default_factory=dict)


def make_router(reader_dependency, sgraph_dependency) -> APIRouter:
    """`reader_dependency`: any credential that may read (operator, supervisor, S-graph);
    `sgraph_dependency`: the external system's own credential, for what it may write."""
    router = APIRouter(prefix="/api", tags=["sgraph"])

    def _link(rt):
        if rt.authority is None:
            raise HTTPException(409, "this server runs without autonomy (start it with --autonomy builtin|external)")
        return rt.authority

    def link(rt=Depends(reader_dependency)):
        return _link(rt)

    def writer(rt=Depends(sgraph_dependency)):
        return _link(rt)

    _authority_routes(router, link, writer)
    _graph_routes(router, link, writer)
    return router


def _authority_event(a, ev: AuthorityEvent) -> dict:
    """An autonomy's event on the authority, as the external system may send it."""
    if ev.event not in EXTERNAL_EVENTS:
        known = ev.event in EVENTS
        raise HTTPException(
            403 if known else 422,
            f"{ev.event!r} is not an autonomy's to send; it may send {', '.join(EXTERNAL_EVENTS)}"
            if known
            else f"unknown event {ev.event!r}; one of {', '.join(EXTERNAL_EVENTS)}",
        )
    try:
        if ev.event == "request_teleop":
            t = a.handover.request_teleop(
                str(ev.args.get("reason", ""))[:200], ev.args.get("object"), ev.args.get("node"), EXTERNAL_SOURCE
            )
        elif ev.event == "start_autonomy":
            t = a.handover.event("start_autonomy", EXTERNAL_SOURCE, level=ev.args.get("level", 1), released=True)
        else:
            t = a.handover.event(ev.event, EXTERNAL_SOURCE)
    except (TypeError, ValueError) as e:
        raise HTTPException(422, str(e)) from None
    return {"accepted": t.accepted, "reason": t.reason, "state": t.after.to_dict()}


def _authority_routes(router: APIRouter, link, writer) -> None:
    """Who commands, the autonomy's events, and the timeline."""

    @router.get("/authority")
    async def authority(a=Depends(link)):
        return a.snapshot()

    @router.post("/authority/events")
    async def authority_event(ev: AuthorityEvent, a=Depends(writer)):
        return _authority_event(a, ev)

    @router.get("/timeline")
    async def timeline(since: int = 0, wait: float = 0.0, limit: int = MAX_TIMELINE_PAGE, a=Depends(link)):
        """Up to `limit` entries from index `since` (pages of at most 500; `next` is where the
        next page starts); with `wait`, up to that many seconds for a new one."""
        tl = a.handover.timeline
        limit = min(max(limit, 1), MAX_TIMELINE_PAGE)
        deadline = time.monotonic() + min(max(wait, 0.0), 30.0)
        while tl.count <= since and time.monotonic() < deadline:
            await asyncio.sleep(0.05)
        first, entries = tl.page(since, limit)
        return {"first": first, "next": first + len(entries), "entries": entries}


def _graph_routes(router: APIRouter, link, writer) -> None:
    """The external system's graph, whole and as changes, and the jobs consoles chose for it."""

    def ingest_of(a):
        if a.autonomy is not None:
            raise HTTPException(409, "the built-in autonomy owns the graph here")
        return a.store

    def refused(e: Refused) -> JSONResponse:
        return JSONResponse(e.body | {"detail": e.body.get("error")}, status_code=e.status)

    @router.get("/sgraph")
    async def get_graph(a=Depends(link)):
        if a.autonomy is not None:
            return a.autonomy.graph_document()
        body = await a.store.document() if a.store.loaded else None
        if body is None:
            raise HTTPException(404, "no graph yet")
        return Response(body, media_type="application/json")

    @router.put("/sgraph")
    async def put_graph(request: Request, a=Depends(writer)):
        """A whole graph (a first load, or starting over): parsed and checked in a worker
        process, stored only if every element is valid."""
        store = ingest_of(a)
        try:
            return await store.load(await request.body())
        except Refused as e:
            return refused(e)

    @router.post("/sgraph/changes")
    async def post_changes(request: Request, a=Depends(writer)):
        """One numbered change to the graph; a gap is answered 409 with what is missing."""
        store = ingest_of(a)
        try:
            return await store.apply(await request.body())
        except Refused as e:
            return refused(e)

    @router.get("/sgraph/jobs")
    async def jobs(since: int = 1, wait: float = 0.0, a=Depends(link)):
        """The jobs consoles chose for the external system from id `since` on, each with its
        answer once given; with `wait`, up to that many seconds (at most 30) for a new one."""
        board = ingest_of(a) and a.jobs
        deadline = time.monotonic() + min(max(wait, 0.0), 30.0)
        while board.newest() < since and time.monotonic() < deadline:
            await asyncio.sleep(0.05)
        return {"jobs": board.since(since), "next": board.newest() + 1}

    @router.post("/sgraph/jobs/{job_id}/answer")
    async def answer_job(job_id: int, answer: JobAnswer, a=Depends(writer)):
        board = ingest_of(a) and a.jobs
        try:
            return board.answer(job_id, answer.accepted, answer.reason, time.time())
        except KeyError as e:
            raise HTTPException(404, str(e.args[0])) from None
        except ValueError as e:
            raise HTTPException(409, str(e)) from None

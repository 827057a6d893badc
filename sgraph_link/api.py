"""The JSON API through which an external S-graph system (or any supervisor) reads the
graph and drives the same handover as the built-in autonomy. Documented in
docs/sgraph-api.md; every call needs the operator token.
"""

from __future__ import annotations

import asyncio
import time

from fastapi import APIRouter, Depends, HTTPException
from pydantic import BaseModel, Field

from sgraph_link.authority import EVENTS
from sgraph_link.graph import SituationalGraph


class AuthorityEvent(BaseModel):
    """An authority event from an external S-graph system, as the API takes it."""

    event: str = Field(..., description=f"one of {', '.join(EVENTS)}")
    source: str = Field("external", max_length=64)
    args: dict = Field(default_factory=dict)


def make_router(runtime_dependency) -> APIRouter:
    router = APIRouter(prefix="/api", tags=["sgraph"])

    def link(rt=Depends(runtime_dependency)):
        if rt.authority is None:
            raise HTTPException(409, "this server runs without autonomy (start it with --autonomy builtin|external)")
        return rt.authority

    @router.get("/authority")
    async def authority(a=Depends(link)):
        return a.snapshot()

    @router.post("/authority/events")
    async def authority_event(ev: AuthorityEvent, a=Depends(link)):
        if ev.event not in EVENTS:
            raise HTTPException(422, f"unknown event {ev.event!r}; one of {', '.join(EVENTS)}")
        try:
            if ev.event == "request_teleop":
                t = a.handover.request_teleop(
                    str(ev.args.get("reason", "")), ev.args.get("object"), ev.args.get("node")
                )
            else:
                t = a.handover.event(ev.event, ev.source, **ev.args)
        except (TypeError, ValueError) as e:
            raise HTTPException(422, str(e)) from None
        return {"accepted": t.accepted, "reason": t.reason, "state": t.after.to_dict()}

    @router.get("/timeline")
    async def timeline(since: int = 0, wait: float = 0.0, a=Depends(link)):
        """Entries from index `since`; with `wait`, up to that many seconds for a new one."""
        entries = a.handover.timeline.entries
        deadline = time.monotonic() + min(max(wait, 0.0), 30.0)
        while len(entries) <= since and time.monotonic() < deadline:
            await asyncio.sleep(0.05)
        return {"next": len(entries), "entries": entries[since:]}

    @router.get("/sgraph")
    async def get_graph(a=Depends(link)):
        if a.autonomy is not None:
            return a.autonomy.graph_document()
        if a.external_graph is None:
            raise HTTPException(404, "no graph yet")
        return a.external_graph.to_dict()

    @router.put("/sgraph")
    async def put_graph(doc: dict, a=Depends(link)):
        if a.autonomy is not None:
            raise HTTPException(409, "the built-in autonomy owns the graph here")
        try:
            a.external_graph = SituationalGraph.from_dict(doc)
        except (KeyError, ValueError, TypeError) as e:
            raise HTTPException(422, f"not a valid S-graph document: {e}") from None
        return a.external_graph.summary()

    return router

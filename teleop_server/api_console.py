"""The supervisor's console's routes: its page, its live picture as server-sent events,
the left eye as a flat video, its commands and the timeline to keep."""

from __future__ import annotations

import asyncio
import json

from fastapi import APIRouter, Depends, HTTPException, Query, Request
from fastapi.responses import JSONResponse, Response, StreamingResponse
from pydantic import BaseModel, Field

from teleop_server.access import CONSOLE_ID, NAME_PATTERN, access_of, watcher
from teleop_server.console import CommandRefused
from teleop_server.messages import json_safe
from teleop_server.runtime import TeleopRuntime

router = APIRouter()


class ConsoleCommand(BaseModel):
    """A command from the console: its kind and arguments, the console's own id and name."""

    type: str = Field(..., max_length=32)
    console: str = Field(..., pattern=CONSOLE_ID)
    name: str = Field("console", pattern=NAME_PATTERN)
    level: int | None = None
    job: str | None = Field(None, max_length=64)
    node: str | None = Field(None, max_length=64)
    target: str | None = Field(None, max_length=64)
    behavior: str | None = Field(None, max_length=32)
    request: str | None = Field(None, max_length=64)
    answer: str | None = Field(None, max_length=16)
    confirm: str | None = Field(None, max_length=16)


@router.get("/console", include_in_schema=False)
async def console_page(request: Request):
    return access_of(request).with_token_as_cookie(request, "console.html")


@router.get("/api/console/events")
async def console_events(
    request: Request, console: str | None = Query(None, pattern=CONSOLE_ID), rt: TeleopRuntime = Depends(watcher)
):
    """The console's live picture as server-sent events: a full one first (with the id the
    server issued this console; `console` asks for the one it had, on a reconnect), then
    what changed."""
    hub = rt.console
    release = access_of(request).take_stream(request.state.credential)
    try:
        sub, first = await hub.subscribe(request.state.credential, console)
    except BaseException:
        release()
        raise

    async def stream():
        try:
            yield f"retry: 1000\ndata: {first}\n\n"
            while not hub.closed.is_set():
                try:
                    message = await asyncio.wait_for(sub.queue.get(), 1.0)
                except TimeoutError:
                    if await request.is_disconnected():
                        break
                    yield ": still here\n\n"
                    continue
                if message is None:  # dropped for falling behind, or closing
                    break
                yield f"data: {message}\n\n"
        finally:
            hub.unsubscribe(sub)
            release()

    return StreamingResponse(
        stream(), media_type="text/event-stream", headers={"Cache-Control": "no-store", "X-Accel-Buffering": "no"}
    )


@router.get("/api/console/video.mjpg")
async def console_video(request: Request, rt: TeleopRuntime = Depends(watcher)):
    """The left eye as a flat picture, a few frames a second, for the console's <img>."""
    release = access_of(request).take_stream(request.state.credential)

    async def frames():
        try:
            async for part in rt.console.video(request.is_disconnected):
                yield part
        finally:
            release()

    return StreamingResponse(
        frames(), media_type="multipart/x-mixed-replace; boundary=frame", headers={"Cache-Control": "no-store"}
    )


@router.post("/api/console/command")
async def console_command(cmd: ConsoleCommand, request: Request, rt: TeleopRuntime = Depends(watcher)):
    """A console's command, stamped with its credential and name; the observer's are refused
    except a stop and the reset of its own stop."""
    try:
        body = cmd.model_dump(exclude_none=True)
        return JSONResponse(json_safe(rt.console.command(request.state.credential, cmd.console, cmd.name, body)))
    except CommandRefused as e:
        raise HTTPException(e.status, str(e)) from None


@router.get("/api/console/timeline.jsonl")
async def console_timeline(rt: TeleopRuntime = Depends(watcher)):
    """The whole timeline as JSON lines, to keep."""
    if rt.authority is None:
        raise HTTPException(409, "this server runs without autonomy: it keeps no timeline")
    tl = rt.authority.handover.timeline
    entries = await asyncio.to_thread(lambda: tl.page(0, max(tl.count, 1))[1])
    body = "".join(json.dumps(json_safe(e), allow_nan=False) + "\n" for e in entries)
    return Response(
        body,
        media_type="application/x-ndjson",
        headers={"Content-Disposition": 'attachment; filename="timeline.jsonl"'},
    )

"""The headset page's routes: the page itself (the printed URL), and a session's
signaling: the server's offer, the page's answer, its pose link's offer and answer, the
session's end."""

from __future__ import annotations

import asyncio

from fastapi import APIRouter, Depends, HTTPException, Request
from pydantic import BaseModel, Field

from teleop_server.access import NAME_PATTERN, access_of, operator
from teleop_server.runtime import SessionLimit, TeleopRuntime
from teleop_webrtc import ice

router = APIRouter()
JOIN_WAIT_STEPS = 50  # of 0.1 s: how long a pose link's offer waits for its session to join


class SessionRequest(BaseModel):
    """A page asks for a session: its name, whether it wants control, its own id."""

    name: str = Field("operator", pattern=NAME_PATTERN)
    control: bool = True  # ask for control (granted only if nobody holds it)
    client: str | None = Field(None, pattern=r"^[A-Za-z0-9_-]{1,64}$")  # the page's own id: a reconnect resumes


class LinkOffer(BaseModel):
    """The page's SDP offer for its pose link (a peer with one data channel, "pose")."""

    sdp: str = Field(..., max_length=100_000)
    type: str = Field("offer", pattern="^offer$")


class Answer(BaseModel):
    """The page's SDP answer to the server's offer."""

    sdp: str = Field(..., max_length=100_000)
    type: str = "answer"


@router.get("/", include_in_schema=False)
async def index(request: Request):
    return access_of(request).with_token_as_cookie(request, "index.html")


@router.post("/api/sessions")
async def open_session(req: SessionRequest, rt: TeleopRuntime = Depends(operator)):
    try:
        session, offer = await rt.open_session(req.name, req.control, req.client)
    except SessionLimit as e:
        raise HTTPException(429, str(e), headers={"Retry-After": "2"}) from None
    return {
        "id": session.id,
        "name": session.name,
        "offer": offer,
        "video": rt.frames.describe(),
        # short-lived TURN credentials where the server has coturn's secret
        "ice": ice.browser_configuration(rt.config.ice, session.name),
        # the page may send its hand samples on a link of their own (`/pose-link`)
        "pose_link": rt.pose_link is not None,
    }


@router.post("/api/sessions/{session_id}/answer", status_code=204)
async def answer(session_id: str, body: Answer, rt: TeleopRuntime = Depends(operator)):
    session = rt.sessions.get(session_id)
    if session is None:
        raise HTTPException(404, "no such session (it may have timed out)")
    if session.answered:
        raise HTTPException(409, "this session has its answer already")
    try:
        await session.accept_answer(body.sdp, body.type)
    except Exception as e:  # whatever aiortc makes of a broken SDP, it is the client's error
        await session.close()
        raise HTTPException(400, f"bad answer: {type(e).__name__}: {e}") from None


@router.post("/api/sessions/{session_id}/pose-link")
async def pose_link(session_id: str, body: LinkOffer, rt: TeleopRuntime = Depends(operator)):
    """The link's answer to the page's offer: its hand samples go the link's way from then."""
    session = rt.sessions.get(session_id)
    if session is None:
        raise HTTPException(404, "no such session (it may have timed out)")
    if rt.pose_link is None:
        raise HTTPException(404, "this server has no pose link (--pose-link)")
    for _ in range(JOIN_WAIT_STEPS):  # a page may ask the moment its channel opened, before the join
        if session.connected:
            break
        await asyncio.sleep(0.1)
    else:
        raise HTTPException(409, "the session is not connected yet")
    try:
        sdp = await rt.pose_link.answer(session.id, body.sdp)
    except ValueError as e:  # the link's word on a broken offer
        raise HTTPException(400, f"bad offer: {e}") from None
    except (RuntimeError, TimeoutError) as e:
        raise HTTPException(503, f"the pose link is not to be had now: {e}") from None
    return {"sdp": sdp, "type": "answer"}


@router.delete("/api/sessions/{session_id}", status_code=204)
async def close_session(session_id: str, rt: TeleopRuntime = Depends(operator)):
    session = rt.sessions.get(session_id)
    if session is None:
        raise HTTPException(404, "no such session")
    await session.close()

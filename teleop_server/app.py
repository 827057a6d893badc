"""The web server: the headset page, signaling, and a JSON API, all behind one token.

Static files (the page, three.js) need no token, so a headset can load the page from
a bookmark; everything that reaches the robot does. The token is given as
`Authorization: Bearer <token>` (or `?token=` on the URL the server prints).
"""

from __future__ import annotations

import contextlib
import secrets
from pathlib import Path

from fastapi import Depends, FastAPI, HTTPException, Request
from fastapi.responses import JSONResponse, RedirectResponse
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel, Field

from teleop_server.config import ServerConfig
from teleop_server.messages import json_safe
from teleop_server.runtime import TeleopRuntime

CLIENT_DIR = Path(__file__).resolve().parent.parent / "webxr_client"
PAGE_DIR = CLIENT_DIR / "public"
THREE_DIR = CLIENT_DIR / "node_modules" / "three"


class SessionRequest(BaseModel):
    """A page asks for a session: its name, whether it wants control, its own id."""

    name: str = Field("operator", max_length=64)
    control: bool = True  # ask for control (granted only if nobody holds it)
    client: str | None = Field(None, max_length=64)  # the page's own id: a reconnect resumes its control


class Answer(BaseModel):
    """The page's SDP answer to the server's offer."""

    sdp: str = Field(..., max_length=100_000)
    type: str = "answer"


def create_app(config: ServerConfig, runtime: TeleopRuntime | None = None) -> FastAPI:
    if not config.token:
        raise ValueError("the server needs an operator token")
    holder: dict = {}

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI):
        rt = runtime or TeleopRuntime(config)
        rt.start()
        await rt.wait_for_camera()
        holder["rt"] = rt
        app.state.runtime = rt
        try:
            yield
        finally:
            await rt.stop()

    app = FastAPI(
        title="Spot immersive teleoperation", lifespan=lifespan, docs_url="/api/docs", openapi_url="/api/openapi.json"
    )

    def authorised(request: Request) -> TeleopRuntime:
        given = request.headers.get("authorization", "")
        token = given[7:] if given.lower().startswith("bearer ") else request.query_params.get("token", "")
        if not token or not secrets.compare_digest(token.encode(), config.token.encode()):
            raise HTTPException(
                status_code=401, detail="a valid operator token is required", headers={"WWW-Authenticate": "Bearer"}
            )
        return holder["rt"]

    @app.get("/", include_in_schema=False)
    async def index(request: Request):
        query = f"?{request.url.query}" if request.url.query else ""
        return RedirectResponse(f"/client/index.html{query}")

    @app.get("/api/health")
    async def health():
        return {"ok": True}

    @app.get("/api/status")
    async def status(rt: TeleopRuntime = Depends(authorised)):
        return JSONResponse(json_safe(rt.status()))

    @app.get("/api/latency")
    async def latency(rt: TeleopRuntime = Depends(authorised)):
        """Raw timings of frames, control and pedal, for the latency benchmark."""
        return JSONResponse(json_safe(rt.latency_records()))

    @app.post("/api/sessions")
    async def open_session(req: SessionRequest, rt: TeleopRuntime = Depends(authorised)):
        session, offer = await rt.open_session(req.name, req.control, req.client)
        return {"id": session.id, "offer": offer, "video": rt.frames.describe()}

    @app.post("/api/sessions/{session_id}/answer", status_code=204)
    async def answer(session_id: str, body: Answer, rt: TeleopRuntime = Depends(authorised)):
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

    @app.delete("/api/sessions/{session_id}", status_code=204)
    async def close_session(session_id: str, rt: TeleopRuntime = Depends(authorised)):
        session = rt.sessions.get(session_id)
        if session is None:
            raise HTTPException(404, "no such session")
        await session.close()

    @app.post("/api/stop", status_code=204)
    async def stop_robot(rt: TeleopRuntime = Depends(authorised)):
        """Stop the base and hold the arm now, whoever commands."""
        rt.stop_robot()

    from sgraph_link.api import make_router

    app.include_router(make_router(authorised))

    if THREE_DIR.exists():
        app.mount("/vendor/three", StaticFiles(directory=THREE_DIR), name="three")
    app.mount("/client", StaticFiles(directory=PAGE_DIR, html=True), name="client")

    return app

"""The web server: the headset page, signaling, and a JSON API, behind credentials.

Static files (the page, three.js) need no credential, so a headset can load the page
from a bookmark; everything that reaches the robot does. Three credentials, each with
its own rights: the operator token (the pages, the API), the supervisor token (also
resets any page's e-stop) and the external S-graph system's token (an autonomy's
rights only, `sgraph_link.api`). A credential is given as `Authorization: Bearer
<token>`, or by the `teleop_token` cookie that opening the printed `/?token=` URL sets
once (HttpOnly, SameSite=Strict); the API never reads it from a query string, and the
access log never shows one.
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import hashlib
import json
import logging
import re
import secrets
from pathlib import Path
from urllib.parse import urlencode

from fastapi import Depends, FastAPI, HTTPException, Query, Request
from fastapi.responses import JSONResponse, RedirectResponse, Response, StreamingResponse
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel, ConfigDict, Field

from teleop_server.config import ServerConfig
from teleop_server.estop import ResetRefused
from teleop_server.gate import TOKEN_COOKIE, Credentials, GateRules, RequestGate
from teleop_server.messages import RateLimit, dumps_in_pieces, json_safe
from teleop_server.runtime import SessionLimit, TeleopRuntime
from teleop_webrtc import ice

CLIENT_DIR = Path(__file__).resolve().parent.parent / "webxr_client"
PAGE_DIR = CLIENT_DIR / "public"
THREE_DIR = CLIENT_DIR / "node_modules" / "three"
log = logging.getLogger(__name__)
OPERATOR, SUPERVISOR, SGRAPH, OBSERVER = "operator", "supervisor", "sgraph", "observer"
CONSOLE_ID = r"^[A-Za-z0-9_-]{1,64}$"
MAX_RATE_ADDRESSES = 1024  # addresses the rate limit remembers
SGRAPH_BODY_LIMIT = 16 * 1024 * 1024  # bytes: a building's S-graph pushed whole (a first load)
SGRAPH_CHANGE_LIMIT = 2 * 1024 * 1024  # bytes: one change
NAME_PATTERN = r"^[A-Za-z0-9 ._-]{1,64}$"  # what a page may call itself: no newlines, no markup


class SessionRequest(BaseModel):
    """A page asks for a session: its name, whether it wants control, its own id."""

    name: str = Field("operator", pattern=NAME_PATTERN)
    control: bool = True  # ask for control (granted only if nobody holds it)
    client: str | None = Field(None, pattern=r"^[A-Za-z0-9_-]{1,64}$")  # the page's own id: a reconnect resumes


class Answer(BaseModel):
    """The page's SDP answer to the server's offer."""

    sdp: str = Field(..., max_length=100_000)
    type: str = "answer"


class ResetRequest(BaseModel):
    """An e-stop reset through the API: deliberate, so it carries the confirmation."""

    confirm: str = Field(..., max_length=16, description='"reset"')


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


class PowerRequest(BaseModel):
    """Power on and stand (true), or sit and power off (false)."""

    on: bool


class LeaseRequest(BaseModel):
    """Take the lease from the client named (as shown), or acquire it when free (null)."""

    model_config = ConfigDict(populate_by_name=True)

    from_: str | None = Field(default=None, alias="from", max_length=128)
    confirm: str = Field(default="", max_length=32)


class RedactTokens(logging.Filter):
    """Access-log records keep their query strings without any token in them."""

    PATTERN = re.compile(r"(token=)[^&\s\"']+")

    def filter(self, record: logging.LogRecord) -> bool:
        if record.args:
            record.args = tuple(self.PATTERN.sub(r"\1***", a) if isinstance(a, str) else a for a in record.args)
        if isinstance(record.msg, str):
            record.msg = self.PATTERN.sub(r"\1***", record.msg)
        return True


def inline_script_hashes(html: str) -> list[str]:
    """CSP hashes of the page's inline scripts (its import map), so no other inline script runs."""
    return [
        "'sha256-" + base64.b64encode(hashlib.sha256(body.encode()).digest()).decode() + "'"
        for body in re.findall(r"<script[^>]*>(.*?)</script>", html, flags=re.S)
        if body.strip()
    ]


def security_headers(config: ServerConfig) -> dict[str, str]:
    scripts = " ".join(["'self'", *inline_script_hashes((PAGE_DIR / "index.html").read_text())])
    csp = (
        f"default-src 'self'; script-src {scripts}; style-src 'self' 'unsafe-inline'; img-src 'self' data: blob:; "
        "media-src 'self' blob:; connect-src 'self'; object-src 'none'; base-uri 'none'; frame-ancestors 'none'"
    )
    headers = {
        "Content-Security-Policy": csp,
        "X-Frame-Options": "DENY",
        "Referrer-Policy": "no-referrer",
        "X-Content-Type-Options": "nosniff",
    }
    if not config.http:
        headers["Strict-Transport-Security"] = "max-age=31536000"
    return headers


def create_app(config: ServerConfig, runtime: TeleopRuntime | None = None) -> FastAPI:
    if not config.token:
        raise ValueError("the server needs an operator token")
    config.supervisor_token = config.supervisor_token or secrets.token_urlsafe(16)
    config.sgraph_token = config.sgraph_token or secrets.token_urlsafe(16)
    config.observer_token = config.observer_token or secrets.token_urlsafe(16)
    credentials = {
        OPERATOR: config.token,
        SUPERVISOR: config.supervisor_token,
        SGRAPH: config.sgraph_token,
        OBSERVER: config.observer_token,
    }
    tokens = Credentials(credentials)
    holder: dict = {}
    logging.getLogger("uvicorn.access").addFilter(RedactTokens())

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI):
        rt = runtime or TeleopRuntime(config)
        try:
            rt.start()
            await rt.wait_for_camera(config.first_frame_timeout)
        except BaseException as e:
            # Whatever had started stops, in order, with the robot stopped, before the
            # reason goes up: nothing runs on when the process exits.
            app.state.start_error = f"{type(e).__name__}: {e}" if str(e) else type(e).__name__
            log.error("the server could not start (%s): stopping what had started", app.state.start_error)
            await rt.stop()
            raise
        holder["rt"] = rt
        app.state.runtime = rt
        try:
            yield
        finally:
            await rt.stop()

    # No Swagger UI: it loads its scripts from a CDN, on the robot's origin.
    app = FastAPI(
        title="Spot immersive teleoperation",
        lifespan=lifespan,
        docs_url=None,
        redoc_url=None,
        openapi_url="/api/openapi.json",
    )
    headers = security_headers(config)
    buckets: dict[str, RateLimit] = {}  # in order of each address's last request

    @app.middleware("http")
    async def guard(request: Request, call_next):
        if request.url.path.startswith("/api/"):
            peer = request.client.host if request.client else "?"
            bucket = buckets.pop(peer, None)
            if bucket is None:
                if len(buckets) >= MAX_RATE_ADDRESSES:  # bounded: the address heard from longest ago goes
                    buckets.pop(next(iter(buckets)))
                bucket = RateLimit(config.api_rate, config.api_burst)
            buckets[peer] = bucket  # the newest last: the table is in order of last request
            if not bucket.allow():
                return JSONResponse({"detail": "too many requests"}, status_code=429, headers={"Retry-After": "1"})
        response = await call_next(request)
        response.headers.update(headers)
        return response

    # Outermost: the credential and the body's size are checked before anything is parsed
    # (the S-graph system's building may be large; everything else is a few kB).
    app.add_middleware(
        RequestGate,
        credentials=tokens,
        rules=GateRules(
            limits={("PUT", "/api/sgraph"): SGRAPH_BODY_LIMIT, ("POST", "/api/sgraph/changes"): SGRAPH_CHANGE_LIMIT}
        ),
        headers=headers,
    )

    open_streams: dict[str, int] = {}  # credential -> its console streams open now

    def take_stream(credential: str):
        """One more long-lived stream for this credential, or 429: a credential's tabs (or a
        leaked token) cannot open streams without end. Returns its release, once."""
        if open_streams.get(credential, 0) >= config.max_streams_per_credential:
            raise HTTPException(
                429, f"the {credential} credential has {config.max_streams_per_credential} streams open already"
            )
        open_streams[credential] = open_streams.get(credential, 0) + 1
        done: list[bool] = []

        def release() -> None:
            if not done:
                done.append(True)
                open_streams[credential] -= 1

        return release

    def credential_of(request: Request) -> str | None:
        return tokens.of(request.headers.get("authorization", ""), request.headers.get("cookie", ""))

    def allow(*names: str):
        def dependency(request: Request) -> TeleopRuntime:
            who = credential_of(request)
            if who is None:
                raise HTTPException(401, "a valid token is required", headers={"WWW-Authenticate": "Bearer"})
            if who not in names:
                raise HTTPException(403, f"the {who} credential may not do this")
            request.state.credential = who
            return holder["rt"]

        return dependency

    operator = allow(OPERATOR, SUPERVISOR)
    reader = allow(OPERATOR, SUPERVISOR, SGRAPH, OBSERVER)
    watcher = allow(OPERATOR, SUPERVISOR, OBSERVER)

    def with_token_as_cookie(request: Request, page: str) -> Response:
        """The printed URL: its token becomes a cookie, and the address bar loses it (the
        page's other parameters, such as name or watch, go on)."""
        rest = urlencode([(k, v) for k, v in request.query_params.multi_items() if k != "token"])
        response = RedirectResponse(f"/client/{page}{'?' + rest if rest else ''}")
        token = request.query_params.get("token")
        if token and tokens.named(token) is not None:
            response.set_cookie(TOKEN_COOKIE, token, httponly=True, samesite="strict", secure=not config.http, path="/")
        return response

    @app.get("/", include_in_schema=False)
    async def index(request: Request):
        return with_token_as_cookie(request, "index.html")

    @app.get("/console", include_in_schema=False)
    async def console_page(request: Request):
        return with_token_as_cookie(request, "console.html")

    @app.get("/api/console/events")
    async def console_events(
        request: Request, console: str | None = Query(None, pattern=CONSOLE_ID), rt: TeleopRuntime = Depends(watcher)
    ):
        """The console's live picture as server-sent events: a full one first (with the id the
        server issued this console; `console` asks for the one it had, on a reconnect), then
        what changed."""
        hub = rt.console
        release = take_stream(request.state.credential)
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

    @app.get("/api/console/video.mjpg")
    async def console_video(request: Request, rt: TeleopRuntime = Depends(watcher)):
        """The left eye as a flat picture, a few frames a second, for the console's <img>."""
        release = take_stream(request.state.credential)

        async def frames():
            try:
                async for part in rt.console.video(request.is_disconnected):
                    yield part
            finally:
                release()

        return StreamingResponse(
            frames(), media_type="multipart/x-mixed-replace; boundary=frame", headers={"Cache-Control": "no-store"}
        )

    @app.post("/api/console/command")
    async def console_command(cmd: ConsoleCommand, request: Request, rt: TeleopRuntime = Depends(watcher)):
        """A console's command, stamped with its credential and name; the observer's are refused
        except a stop and the reset of its own stop."""
        from teleop_server.console import CommandRefused

        try:
            body = cmd.model_dump(exclude_none=True)
            return JSONResponse(json_safe(rt.console.command(request.state.credential, cmd.console, cmd.name, body)))
        except CommandRefused as e:
            raise HTTPException(e.status, str(e)) from None

    @app.get("/api/console/timeline.jsonl")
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

    @app.get("/api/health")
    async def health():
        rt = holder.get("rt")
        faults = rt.faults if rt is not None else {"server": "starting"}
        lease = rt.robot.lease() if rt is not None else None
        shared = {} if lease is None else {"lease": lease.snapshot()}  # who holds a shared robot
        if faults:
            return JSONResponse({"ok": False, "faults": faults} | shared, status_code=503)
        return {"ok": True} | shared

    @app.get("/api/status")
    async def status(rt: TeleopRuntime = Depends(reader)):
        return JSONResponse(json_safe(rt.status()))

    @app.get("/api/latency")
    async def latency(rt: TeleopRuntime = Depends(operator)):
        """Raw timings of frames, control and pedal, for the latency benchmark. Gathered and
        serialised off the event loop, in pieces: full buffers encoded at once held the
        interpreter long enough to hold the robot."""
        body = await asyncio.to_thread(lambda: dumps_in_pieces(rt.latency_records()))
        return Response(body, media_type="application/json")

    @app.post("/api/sessions")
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
        }

    @app.post("/api/sessions/{session_id}/answer", status_code=204)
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

    @app.delete("/api/sessions/{session_id}", status_code=204)
    async def close_session(session_id: str, rt: TeleopRuntime = Depends(operator)):
        session = rt.sessions.get(session_id)
        if session is None:
            raise HTTPException(404, "no such session")
        await session.close()

    @app.post("/api/stop", status_code=204)
    async def stop_robot(request: Request, rt: TeleopRuntime = Depends(reader)):
        """E-STOP: the base stops and the arm holds now, whoever commands; latched until this
        credential (or the supervisor) resets it. Any credential may stop."""
        rt.stop_robot(request.state.credential)

    @app.post("/api/reset", status_code=204)
    async def reset_stop(req: ResetRequest, request: Request, rt: TeleopRuntime = Depends(reader)):
        """Reset this credential's e-stop (the supervisor's resets every stop). Motion does
        not resume by itself."""
        who = request.state.credential
        try:
            rt.reset_estop(f"api:{who}", f"API ({who})", req.confirm, supervisor=who == SUPERVISOR)
        except ResetRefused as e:
            raise HTTPException(403, str(e)) from None

    @app.post("/api/robot/power", status_code=204)
    async def power(req: PowerRequest, request: Request, rt: TeleopRuntime = Depends(operator)):
        """Power on and stand, or sit and power off: never implicit at start (a real Spot)."""
        try:
            await rt.set_power(req.on, f"API ({request.state.credential})")
        except PermissionError as e:
            raise HTTPException(409, str(e)) from None
        except Exception as e:  # the robot refused: say why
            raise HTTPException(502, f"the robot refused: {type(e).__name__}: {e}") from None

    @app.post("/api/robot/lease", status_code=204)
    async def take_lease(req: LeaseRequest, request: Request, rt: TeleopRuntime = Depends(operator)):
        """Take a shared robot's lease from the client the operator was shown (`from`), or
        acquire it when free (`from` null): a person's confirmed action, never the server's."""
        if req.confirm != "take the lease":
            raise HTTPException(422, 'taking the lease is confirmed: "confirm": "take the lease"')
        try:
            await rt.take_lease(req.from_, f"API ({request.state.credential})")
        except ValueError as e:  # changed hands meanwhile, or no lease on this robot
            raise HTTPException(409, str(e)) from None
        except Exception as e:
            raise HTTPException(502, f"the robot refused: {type(e).__name__}: {e}") from None

    from sgraph_link.api import make_router

    app.include_router(make_router(reader, allow(SGRAPH)))

    if THREE_DIR.exists():
        app.mount("/vendor/three", StaticFiles(directory=THREE_DIR), name="three")
    app.mount("/client", StaticFiles(directory=PAGE_DIR, html=True), name="client")

    return app

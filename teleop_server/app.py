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

import base64
import contextlib
import hashlib
import logging
import re
import secrets
from pathlib import Path

from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse
from fastapi.staticfiles import StaticFiles

from teleop_server.access import OBSERVER, OPERATOR, SGRAPH, SUPERVISOR, Access, reader, sgraph_system
from teleop_server.config import ServerConfig
from teleop_server.gate import Credentials, GateRules, RequestGate
from teleop_server.messages import RateLimit
from teleop_server.runtime import TeleopRuntime

CLIENT_DIR = Path(__file__).resolve().parent.parent / "webxr_client"
PAGE_DIR = CLIENT_DIR / "public"
THREE_DIR = CLIENT_DIR / "node_modules" / "three"
log = logging.getLogger(__name__)
MAX_RATE_ADDRESSES = 1024  # addresses the rate limit remembers
SGRAPH_BODY_LIMIT = 16 * 1024 * 1024  # bytes: a building's S-graph pushed whole (a first load)
SGRAPH_CHANGE_LIMIT = 2 * 1024 * 1024  # bytes: one change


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


def _rate_limited(config: ServerConfig, headers: dict[str, str]):
    """The API's per-address rate limit (a bounded table of addresses), and the security
    headers on every response."""
    buckets: dict[str, RateLimit] = {}  # in order of each address's last request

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

    return guard


def _lifespan(access: Access, runtime: TeleopRuntime | None):
    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI):
        rt = runtime or TeleopRuntime(access.config)
        try:
            rt.start()
            await rt.wait_for_camera(access.config.first_frame_timeout)
        except BaseException as e:
            # Whatever had started stops, in order, with the robot stopped, before the
            # reason goes up: nothing runs on when the process exits.
            app.state.start_error = f"{type(e).__name__}: {e}" if str(e) else type(e).__name__
            log.error("the server could not start (%s): stopping what had started", app.state.start_error)
            await rt.stop()
            raise
        access.runtime = rt
        app.state.runtime = rt
        try:
            yield
        finally:
            await rt.stop()

    return lifespan


def create_app(config: ServerConfig, runtime: TeleopRuntime | None = None) -> FastAPI:
    """The server's app: the credentials' gate and the rate limit in front of the routers
    of each area (the page's session, the console, the robot, the S-graph) and the pages."""
    if not config.token:
        raise ValueError("the server needs an operator token")
    config.supervisor_token = config.supervisor_token or secrets.token_urlsafe(16)
    config.sgraph_token = config.sgraph_token or secrets.token_urlsafe(16)
    config.observer_token = config.observer_token or secrets.token_urlsafe(16)
    tokens = Credentials(
        {
            OPERATOR: config.token,
            SUPERVISOR: config.supervisor_token,
            SGRAPH: config.sgraph_token,
            OBSERVER: config.observer_token,
        }
    )
    access = Access(config, tokens)
    logging.getLogger("uvicorn.access").addFilter(RedactTokens())
    # No Swagger UI: it loads its scripts from a CDN, on the robot's origin.
    app = FastAPI(
        title="Spot immersive teleoperation",
        lifespan=_lifespan(access, runtime),
        docs_url=None,
        redoc_url=None,
        openapi_url="/api/openapi.json",
    )
    app.state.access = access
    headers = security_headers(config)
    app.middleware("http")(_rate_limited(config, headers))
    # Outermost: the credential and the body's size are checked before anything is parsed
    # (the S-graph system's building may be large; everything else is a few kB).
    limits = {("PUT", "/api/sgraph"): SGRAPH_BODY_LIMIT, ("POST", "/api/sgraph/changes"): SGRAPH_CHANGE_LIMIT}
    app.add_middleware(RequestGate, credentials=tokens, rules=GateRules(limits=limits), headers=headers)

    from sgraph_link.api import make_router
    from teleop_server import api_console, api_robot, api_session

    for router in (api_session.router, api_console.router, api_robot.router):
        app.include_router(router)
    app.include_router(make_router(reader, sgraph_system))
    if THREE_DIR.exists():
        app.mount("/vendor/three", StaticFiles(directory=THREE_DIR), name="three")
    app.mount("/client", StaticFiles(directory=PAGE_DIR, html=True), name="client")
    return app

"""The first thing every API request meets: its credential and its body's size, before
anything is parsed.

A request without a valid token is answered 401 from its headers alone, and a body
larger than its route allows is answered 413 from its Content-Length, or as soon as the
bytes streamed past the cap: a stranger's 33 MB POST costs the event loop the headers'
worth of work, never a parse, and the control loop's heartbeat never waits on it.
"""

from __future__ import annotations

import json
import secrets
from dataclasses import dataclass, field
from http.cookies import CookieError, SimpleCookie

TOKEN_COOKIE = "teleop_token"
DEFAULT_BODY_LIMIT = 256 * 1024  # bytes: an SDP offer or a command is a few kB


class Credentials:
    """The server's tokens by credential name, checked in constant time."""

    def __init__(self, tokens: dict[str, str]):
        self.tokens = dict(tokens)

    def named(self, token: str) -> str | None:
        if not token:
            return None
        for name, secret in self.tokens.items():
            if secrets.compare_digest(token.encode(), secret.encode()):
                return name
        return None

    def of(self, authorization: str, cookie: str) -> str | None:
        """The credential a request carries: a bearer token, else the page's cookie."""
        if authorization.lower().startswith("bearer "):
            return self.named(authorization[7:])
        if cookie:
            try:
                jar = SimpleCookie(cookie)
            except CookieError:
                return None
            morsel = jar.get(TOKEN_COOKIE)
            return self.named(morsel.value) if morsel is not None else None
        return None


@dataclass
class GateRules:
    """Which API paths anyone may call (health), and the body cap by method and path prefix."""

    public: frozenset[str] = frozenset({"/api/health"})
    limits: dict[tuple[str, str], int] = field(default_factory=dict)  # (method, path prefix) -> bytes
    default_limit: int = DEFAULT_BODY_LIMIT

    def limit(self, method: str, path: str) -> int:
        best, size = -1, self.default_limit
        for (m, prefix), cap in self.limits.items():
            if m == method and path.startswith(prefix) and len(prefix) > best:
                best, size = len(prefix), cap
        return size


class RequestGate:
    """ASGI middleware in front of every route: credential and body size, then the app."""

    def __init__(self, app, credentials: Credentials, rules: GateRules, headers: dict[str, str] | None = None):
        self.app, self.credentials, self.rules = app, credentials, rules
        self.headers = [(k.lower().encode(), v.encode()) for k, v in (headers or {}).items()]
        self.refused: dict[int, int] = {}  # status -> count, for the tests and the status page

    async def __call__(self, scope, receive, send):
        if scope["type"] not in ("http", "websocket") or not scope["path"].startswith("/api/"):
            return await self.app(scope, receive, send)
        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope.get("headers", [])}
        path = scope["path"]
        if path not in self.rules.public:
            if self.credentials.of(headers.get("authorization", ""), headers.get("cookie", "")) is None:
                if scope["type"] == "websocket":
                    self.refused[403] = self.refused.get(403, 0) + 1
                    return await send({"type": "websocket.close", "code": 1008})
                return await self._refuse(send, 401, "a valid token is required", [(b"www-authenticate", b"Bearer")])
        if scope["type"] == "websocket":
            return await self.app(scope, receive, send)
        limit = self.rules.limit(scope["method"], path)
        length = headers.get("content-length")
        if length is not None:
            if not length.isdigit():
                return await self._refuse(send, 400, "Content-Length must be a number")
            if int(length) > limit:
                return await self._refuse(send, 413, f"the body is larger than this route takes ({limit} bytes)")
        received, started, cut = 0, False, False

        async def counted():
            # Past the cap the route is answered 413 here and told the client went away, so
            # that whatever it makes of a half-read body is never sent.
            nonlocal received, started, cut
            if cut:
                return {"type": "http.disconnect"}
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > limit and not started:
                    cut = started = True
                    await self._refuse(send, 413, f"the body is larger than this route takes ({limit} bytes)")
                    return {"type": "http.disconnect"}
            return message

        async def watched(message):
            nonlocal started
            if cut:
                return
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        await self.app(scope, counted, watched)

    async def _refuse(self, send, status: int, detail: str, extra: list | None = None) -> None:
        self.refused[status] = self.refused.get(status, 0) + 1
        body = json.dumps({"detail": detail}).encode()
        headers = [
            (b"content-type", b"application/json"),
            (b"content-length", str(len(body)).encode()),
            (b"connection", b"close"),  # an unread body is not read: the connection ends
            *self.headers,
            *(extra or []),
        ]
        await send({"type": "http.response.start", "status": status, "headers": headers})
        await send({"type": "http.response.body", "body": body})

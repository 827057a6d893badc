"""Who may reach the running stack, shared by every router: the four credentials, the
dependency that admits a request's credential to the runtime, and each credential's
long-lived streams (a credential's tabs, or a leaked token, cannot open them without end)."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING
from urllib.parse import urlencode

from fastapi import HTTPException, Request
from fastapi.responses import RedirectResponse, Response

from teleop_server.config import ServerConfig
from teleop_server.gate import TOKEN_COOKIE, Credentials

if TYPE_CHECKING:
    from teleop_server.runtime import TeleopRuntime

OPERATOR, SUPERVISOR, SGRAPH, OBSERVER = "operator", "supervisor", "sgraph", "observer"
CONSOLE_ID = r"^[A-Za-z0-9_-]{1,64}$"
NAME_PATTERN = r"^[A-Za-z0-9 ._-]{1,64}$"  # what a page may call itself: no newlines, no markup


class Access:
    """The credentials, the runtime once it has started, and the streams each credential holds."""

    def __init__(self, config: ServerConfig, credentials: Credentials) -> None:
        self.config = config
        self.credentials = credentials
        self.runtime: TeleopRuntime | None = None
        self._streams: dict[str, int] = {}  # credential -> its console streams open now

    def credential_of(self, request: Request) -> str | None:
        return self.credentials.of(request.headers.get("authorization", ""), request.headers.get("cookie", ""))

    def take_stream(self, credential: str) -> Callable[[], None]:
        """One more long-lived stream for this credential, or 429. Returns its release, once."""
        most = self.config.max_streams_per_credential
        if self._streams.get(credential, 0) >= most:
            raise HTTPException(429, f"the {credential} credential has {most} streams open already")
        self._streams[credential] = self._streams.get(credential, 0) + 1
        done: list[bool] = []

        def release() -> None:
            if not done:
                done.append(True)
                self._streams[credential] -= 1

        return release

    def with_token_as_cookie(self, request: Request, page: str) -> Response:
        """The printed URL: its token becomes a cookie, and the address bar loses it (the
        page's other parameters, such as name or watch, go on)."""
        rest = urlencode([(k, v) for k, v in request.query_params.multi_items() if k != "token"])
        response = RedirectResponse(f"/client/{page}{'?' + rest if rest else ''}")
        token = request.query_params.get("token")
        if token and self.credentials.named(token) is not None:
            secure = not self.config.http
            response.set_cookie(TOKEN_COOKIE, token, httponly=True, samesite="strict", secure=secure, path="/")
        return response


def access_of(request: Request) -> Access:
    return request.app.state.access


def allow(*names: str) -> Callable[[Request], TeleopRuntime]:
    """A dependency that admits these credentials (401 without one, 403 for another) and
    gives the route the runtime; the credential is kept on the request's state."""

    def dependency(request: Request) -> TeleopRuntime:
        access = access_of(request)
        who = access.credential_of(request)
        if who is None:
            raise HTTPException(401, "a valid token is required", headers={"WWW-Authenticate": "Bearer"})
        if who not in names:
            raise HTTPException(403, f"the {who} credential may not do this")
        if access.runtime is None:
            raise HTTPException(503, "the server is starting")
        request.state.credential = who
        return access.runtime

    return dependency


operator = allow(OPERATOR, SUPERVISOR)
reader = allow(OPERATOR, SUPERVISOR, SGRAPH, OBSERVER)
watcher = allow(OPERATOR, SUPERVISOR, OBSERVER)
sgraph_system = allow(SGRAPH)

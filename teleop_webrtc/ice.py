"""How the robot and the pages find each other across networks: STUN, TURN, relay-only.

On a LAN the peers' own addresses are enough (no ICE servers: aiortc's default public
STUN server would only make an offline robot wait). A robot on 4G sits behind carrier
NAT: both ends then meet at a TURN server the user runs (coturn), with either fixed
credentials or, as coturn's REST API does, short-lived ones derived from a shared
secret (username "expiry:name", password base64(HMAC-SHA1(secret, username))), so a
page's credentials stop working on their own. Relay-only makes both ends use the TURN
server whatever else they could reach (no host address is ever offered).

The robot and the pages may reach the same TURN server by different addresses (a
robot on a private APN, operators on the internet): `page_urls` overrides what pages
are told.
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import os
import stat
import time
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

ICE_SCHEMES = ("stun:", "stuns:", "turn:", "turns:")
DEFAULT_TTL = 6 * 3600  # s a page's derived TURN credentials stay valid
MAX_TTL = 24 * 3600  # s: a leaked credential is good for a day at most


class IceConfigError(ValueError):
    """An ICE setting that cannot work, said plainly."""


@dataclass(frozen=True)
class IceSettings:
    """STUN/TURN servers and the relay policy, for the robot's peer and the pages'."""

    stun: tuple[str, ...] = ()
    turn: tuple[str, ...] = ()
    username: str | None = None  # fixed TURN credentials ...
    credential: str | None = field(default=None, repr=False)
    secret: str | None = field(default=None, repr=False)  # ... or coturn's shared secret
    ttl: int = DEFAULT_TTL
    relay_only: bool = False
    page_turn: tuple[str, ...] = ()  # what pages are told, where they reach TURN elsewhere

    def __post_init__(self):
        for url in (*self.stun, *self.turn, *self.page_turn):
            if not url.startswith(ICE_SCHEMES):
                raise IceConfigError(f"not an ICE server URL (stun:, stuns:, turn:, turns:): {url!r}")
        for url in self.stun:
            if not url.startswith(("stun:", "stuns:")):
                raise IceConfigError(f"a STUN URL must start with stun: or stuns:, got {url!r}")
        for url in (*self.turn, *self.page_turn):
            if not url.startswith(("turn:", "turns:")):
                raise IceConfigError(f"a TURN URL must start with turn: or turns:, got {url!r}")
        if self.turn and not (self.secret or (self.username and self.credential)):
            raise IceConfigError("a TURN server needs a username and credential, or coturn's shared secret")
        if self.secret and self.credential:
            raise IceConfigError("give TURN either a fixed credential or a shared secret, not both")
        if self.relay_only and not self.turn:
            raise IceConfigError("relay-only needs a TURN server to relay through")
        if not 0 < self.ttl <= MAX_TTL:
            raise IceConfigError(
                f"the TURN credential lifetime must be within 1..{MAX_TTL} s (a day at most), not {self.ttl}"
            )

    @property
    def configured(self) -> bool:
        return bool(self.stun or self.turn)

    def credentials(self, name: str, now: float | None = None) -> tuple[str | None, str | None]:
        """TURN username and password: the fixed ones, or fresh ones derived for `name`."""
        if self.secret:
            return turn_rest_credentials(self.secret, name or self.username or "teleop", self.ttl, now)
        return self.username, self.credential

    def describe(self) -> str:
        """One line for the banner and the health page (never a credential)."""
        if not self.configured:
            return "ICE: direct addresses only (no STUN or TURN)"
        auth = "shared secret" if self.secret else f"user {self.username}" if self.turn else ""
        parts = [
            f"STUN {', '.join(self.stun)}" if self.stun else "",
            f"TURN {', '.join(self.turn)} ({auth})" if self.turn else "",
        ]
        if self.page_turn:
            parts.append(f"pages use {', '.join(self.page_turn)}")
        policy = "relay only" if self.relay_only else "all candidates"
        return "ICE: " + "; ".join(p for p in parts if p) + f"; {policy}"


def turn_rest_credentials(secret: str, name: str, ttl: int, now: float | None = None) -> tuple[str, str]:
    """coturn's time-limited credentials (its --use-auth-secret): valid until now + ttl."""
    expiry = int((time.time() if now is None else now) + ttl)
    username = f"{expiry}:{name}"
    digest = hmac.new(secret.encode(), username.encode(), hashlib.sha1).digest()
    return username, base64.b64encode(digest).decode()


def aiortc_configuration(settings: IceSettings, name: str = "robot"):
    """The robot's own RTCConfiguration: an explicit list always (never aiortc's default)."""
    from aiortc import RTCConfiguration, RTCIceServer
    from aiortc.rtcconfiguration import RTCIceTransportPolicy

    servers = []
    if settings.stun:
        servers.append(RTCIceServer(urls=list(settings.stun)))
    if settings.turn:
        user, password = settings.credentials(name)
        servers.append(RTCIceServer(urls=list(settings.turn), username=user, credential=password))
    policy = RTCIceTransportPolicy.RELAY if settings.relay_only else RTCIceTransportPolicy.ALL
    return RTCConfiguration(iceServers=servers, iceTransportPolicy=policy)


def browser_configuration(settings: IceSettings, name: str) -> dict:
    """What a page (or the Python client) passes to its RTCPeerConnection."""
    servers: list[dict] = []
    if settings.stun:
        servers.append({"urls": list(settings.stun)})
    turn = settings.page_turn or settings.turn
    if turn:
        user, password = settings.credentials(name)
        servers.append({"urls": list(turn), "username": user, "credential": password})
    return {"iceServers": servers, "iceTransportPolicy": "relay" if settings.relay_only else "all"}


def client_configuration(config: dict | None):
    """A page-style configuration (from the server) as aiortc's, for the Python client."""
    from aiortc import RTCConfiguration, RTCIceServer
    from aiortc.rtcconfiguration import RTCIceTransportPolicy

    config = config or {}
    servers = [
        RTCIceServer(urls=s["urls"], username=s.get("username"), credential=s.get("credential"))
        for s in config.get("iceServers", [])
    ]
    policy = RTCIceTransportPolicy.RELAY if config.get("iceTransportPolicy") == "relay" else RTCIceTransportPolicy.ALL
    return RTCConfiguration(iceServers=servers, iceTransportPolicy=policy)


def read_file(path: Path) -> dict:
    """An ICE configuration file (TOML) as settings' fields. It holds credentials, so it
    must be readable by its owner only."""
    path = Path(path)
    try:
        mode = path.stat().st_mode
    except FileNotFoundError:
        raise IceConfigError(f"no ICE configuration file at {path}") from None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise IceConfigError(f"{path} holds TURN credentials: make it readable by its owner only (chmod 600)")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise IceConfigError(f"{path}: {e}") from None
    known = {"stun", "turn", "username", "credential", "secret", "ttl", "relay_only", "page_turn"}
    unknown = set(data) - known
    if unknown:
        raise IceConfigError(f"{path}: unknown keys {sorted(unknown)} (known: {sorted(known)})")
    for key in ("stun", "turn", "page_turn"):
        if isinstance(data.get(key), str):
            data[key] = [data[key]]
        if key in data:
            if not isinstance(data[key], list) or not all(isinstance(u, str) for u in data[key]):
                raise IceConfigError(f"{path}: {key} is a URL or a list of URLs (strings)")
            data[key] = tuple(data[key])
    for key in ("username", "credential", "secret"):
        if key in data and not isinstance(data[key], str):
            raise IceConfigError(f"{path}: {key} is a string")
    if "relay_only" in data and not isinstance(data["relay_only"], bool):
        raise IceConfigError(f"{path}: relay_only is true or false (a TOML boolean, not {data['relay_only']!r})")
    if "ttl" in data and (isinstance(data["ttl"], bool) or not isinstance(data["ttl"], int)):
        raise IceConfigError(f"{path}: ttl is a whole number of seconds (not {data['ttl']!r})")
    return data


def settings_from(file: Path | None = None, env: Mapping[str, str] | None = None, **options) -> IceSettings:
    """The file first, then the command line's options (those not None), then credentials
    from the environment (TELEOP_TURN_CREDENTIAL or TELEOP_TURN_SECRET), so none need be
    written on a command line where `ps` would show it."""
    fields = read_file(file) if file is not None else {}
    for key, value in options.items():
        if value not in (None, (), [], False):
            fields[key] = tuple(value) if isinstance(value, list) else value
    env = os.environ if env is None else env
    assert env is not None
    if env.get("TELEOP_TURN_SECRET") and not fields.get("credential"):
        fields["secret"] = env["TELEOP_TURN_SECRET"]
    elif env.get("TELEOP_TURN_CREDENTIAL") and not fields.get("secret"):
        fields["credential"] = env["TELEOP_TURN_CREDENTIAL"]
    return IceSettings(**fields)

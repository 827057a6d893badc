"""The Zenoh configurations of the station (a router) and of a robot (a client): on
loopback without TLS for development, or TLS with the project's CA, each robot with a
credential of its own that may use its own keys only (Zenoh's access control).

Why Zenoh: its router embeds in Python, it is made for robots behind NAT on lossy links
(ROS 2's own rmw_zenoh), and it brings authentication and key-level access control, so
the station is not a server of the project's own making.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from teleop_fleet.wire import PREFIX, check_name

#: What a robot's credential may do on its own keys, both ways through the router.
MESSAGES = [
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "reply",
    "declare_queryable",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
]


#: A robot's session must learn that the station subscribes to every robot's changes and
#: states (one wildcard subscription each, wider than the robot's own keys): without it
#: the robot's publishers, told of no subscriber, stop sending once their interest is
#: answered. Only that declaration passes; what a robot may put stays its own keys.
STATION_LISTENS = {
    "id": "the_station_listens",
    "messages": ["declare_subscriber"],
    "flows": ["egress"],
    "permission": "allow",
    "key_exprs": [f"{PREFIX}/*/changes", f"{PREFIX}/*/state"],
}


@dataclass(frozen=True)
class TlsFiles:
    """The station's certificate and key, and the CA that signed it (the project's)."""

    ca: Path
    certificate: Path | None = None
    key: Path | None = None


def _common(mode: str) -> dict:
    # No multicast scouting: a station and its robots find each other by address only.
    return {"mode": mode, "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}}}


#: Zenoh's shared-memory transport is for peers on one host; a station and its robots
#: never are (on one machine it took 18 MB of the router's memory a robot publishing:
#: 428 MB with 20, 77 MB without it).
NO_SHARED_MEMORY = {"shared_memory": {"enabled": False}}


def station_config(listen: str | list[str], credentials: Path | None = None, tls: TlsFiles | None = None) -> dict:
    """The router, on one endpoint or several (tcp and udp, say). `credentials`: a file of
    `robot:password` lines (the station's, 0600); each robot may then put, get and declare
    on `teleop/fleet/<its name>/**` only. Without TLS the station listens on loopback only."""
    endpoints = [listen] if isinstance(listen, str) else list(listen)
    for e in endpoints:
        if tls is None and not e.startswith(("tcp/127.", "tcp/localhost", "udp/127.")):
            raise ValueError(f"without TLS the station listens on loopback only (tcp/127.0.0.1:PORT), not {e}")
    config = _common("router") | {"listen": {"endpoints": endpoints}}
    transport: dict = dict(NO_SHARED_MEMORY)
    if tls is not None:
        if tls.certificate is None or tls.key is None:
            raise ValueError("the station's TLS needs its certificate and key")
        transport["link"] = {
            "tls": {
                "root_ca_certificate": str(tls.ca),
                "listen_certificate": str(tls.certificate),
                "listen_private_key": str(tls.key),
            }
        }
    if credentials is not None:
        names = robots_in(credentials)
        transport["auth"] = {"usrpwd": {"dictionary_file": str(credentials)}}
        config["access_control"] = {
            "enabled": True,
            "default_permission": "deny",
            "rules": [
                {
                    "id": f"own_{n}",
                    "messages": MESSAGES,
                    "flows": ["ingress", "egress"],
                    "permission": "allow",
                    "key_exprs": [f"{PREFIX}/{n}/**"],
                }
                for n in names
            ]
            + [STATION_LISTENS],
            "subjects": [{"id": f"robot_{n}", "usernames": [n]} for n in names],
            "policies": [{"rules": [f"own_{n}", STATION_LISTENS["id"]], "subjects": [f"robot_{n}"]} for n in names],
        }
    config["transport"] = transport
    return config


def relay_config(listen: str | list[str], station: str, tls: TlsFiles | None = None) -> dict:
    """A region's router: robots join it as they would the station, and it joins the
    station's router, which then carries each key across only where someone subscribed
    (the station's subscriptions reach the robots through it; its queries too)."""
    config = station_config(listen, None, tls)
    config["connect"] = {"endpoints": [station]}
    return config


def robots_in(credentials: Path) -> list[str]:
    """The robot names in a credentials file (`name:password` a line)."""
    names = []
    for n, line in enumerate(Path(credentials).read_text().splitlines(), 1):
        if not line.strip():
            continue
        name, sep, password = line.partition(":")
        if not sep or not password:
            raise ValueError(f"{credentials}:{n}: a line is robot:password")
        names.append(check_name(name))
    return names


def robot_config(connect: str, name: str, password: str | None = None, ca: Path | None = None) -> dict:
    """A robot's client session to the station at `connect` (tls/HOST:PORT with `ca`)."""
    config = _common("client") | {"connect": {"endpoints": [connect], "timeout_ms": 2000}}
    transport: dict = dict(NO_SHARED_MEMORY)
    if password is not None:
        transport["auth"] = {"usrpwd": {"user": check_name(name), "password": password}}
    if ca is not None:
        transport["link"] = {"tls": {"root_ca_certificate": str(ca)}}
    config["transport"] = transport
    return config


def zenoh_config(config: dict):
    import zenoh

    return zenoh.Config.from_json5(json.dumps(config))

"""Named link conditions: what a robot's cellular uplink does to packets.

Each direction of the link has its own delay, jitter, loss and rate. "up" is the
robot's uplink (its video), "down" what reaches the robot (poses, control). The round
trip is split evenly between the directions. Jitter is drawn every 20 ms and shared
by the packets of that moment, and never reorders packets (a cellular link schedules
a burst together and delivers in order); a rate cap queues packets
behind each other up to `queue_ms` of backlog and drops the rest at the tail, as a
token-bucket shaper would; 250 ms of backlog, as a cellular modem buffers.
"""

from __future__ import annotations

from dataclasses import dataclass, replace


@dataclass(frozen=True)
class Direction:
    """One direction of the link."""

    delay_ms: float = 0.0
    jitter_ms: float = 0.0  # standard deviation of the extra delay per packet
    loss: float = 0.0  # fraction of packets dropped at random
    rate_bps: float | None = None  # None: no cap
    queue_ms: float = 250.0  # backlog a capped direction holds before dropping (a cellular modem's buffer)


@dataclass(frozen=True)
class LinkProfile:
    """A named condition of the whole link."""

    name: str
    up: Direction  # robot -> operator (video)
    down: Direction  # operator -> robot (poses, control)
    outage_s: float = 0.0  # a blackout of this length that the profile's run includes
    summary: str = ""

    def capped(self, up_bps: float) -> LinkProfile:
        """The same link with the robot's uplink capped at `up_bps`."""
        return replace(self, name=f"{self.name}@{up_bps / 1e6:g}M", up=replace(self.up, rate_bps=up_bps))


def _symmetric(rtt_ms: float, jitter_ms: float, loss: float, up_bps: float | None, down_bps: float | None):
    half = rtt_ms / 2
    return Direction(half, jitter_ms, loss, up_bps), Direction(half, jitter_ms, loss, down_bps)


def _profile(name, summary, rtt, jitter, loss, up, down, outage=0.0) -> LinkProfile:
    u, d = _symmetric(rtt, jitter, loss, up, down)
    return LinkProfile(name, u, d, outage, summary)


PROFILES: dict[str, LinkProfile] = {
    p.name: p
    for p in (
        _profile("lan", "no impairment", 0, 0, 0.0, None, None),
        _profile("good-4g", "RTT 60 ms, 10 ms jitter, 0.5 % loss, 8 Mbit/s up", 60, 10, 0.005, 8e6, 20e6),
        _profile("poor-4g", "RTT 150 ms, 30 ms jitter, 3 % loss, 2 Mbit/s up", 150, 30, 0.03, 2e6, 4e6),
        _profile("outage", "good 4G with 2 s of 100 % loss", 60, 10, 0.005, 8e6, 20e6, outage=2.0),
    )
}


def profile(name: str) -> LinkProfile:
    try:
        return PROFILES[name]
    except KeyError:
        raise ValueError(f"unknown link profile {name!r} (known: {', '.join(PROFILES)})") from None

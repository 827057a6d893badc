"""A UDP relay that behaves like a bad link: delay, jitter, loss, a rate cap, outages.

The kernel's netem is not available here, so the robot's cellular link is this relay
on loopback, between the robot's peer and the TURN server: the robot is told the
relay's address as its TURN server, and every datagram it exchanges with TURN
(allocations, checks, media, data channels) crosses the link. Seeded, so a run can be
repeated; changeable while it runs (a bandwidth drop, an outage).
"""

from __future__ import annotations

import asyncio
import collections
import random
import socket
import threading
import time
from dataclasses import dataclass

from teleop_netlab.profiles import Direction, LinkProfile, profile

JITTER_SLOT = 0.02  # s a jitter draw lasts


@dataclass
class DirectionCounters:
    """What one direction of the link did to its packets, read by tests and benchmarks."""

    packets: int = 0
    delivered: int = 0
    lost: int = 0  # random loss and outages
    overflowed: int = 0  # dropped at the tail of a full queue (the rate cap)
    last_overflow_at: float = 0.0  # wall time of the newest such drop (0: none)
    bytes_delivered: int = 0
    max_backlog_ms: float = 0.0  # the longest a packet waited in the cap's queue since the last change


class _Shaper:
    """One direction: when each datagram leaves, or that it is dropped."""

    def __init__(self, rng: random.Random, counters: DirectionCounters):
        self.rng = rng
        self.counters = counters
        self.free_at = 0.0  # when the capped link has sent its backlog
        self.last_departure = 0.0
        self.delivered: collections.deque = collections.deque(maxlen=200_000)  # (time, bytes)
        self._jitter = 0.0  # ms, redrawn each JITTER_SLOT
        self._jitter_at = -1.0

    def departure(self, d: Direction, now: float, size: int, outage: bool) -> float | None:
        self.counters.packets += 1
        if outage or (d.loss > 0 and self.rng.random() < d.loss):
            self.counters.lost += 1
            return None
        sent = now
        if d.rate_bps:
            start = max(now, self.free_at)
            self.counters.max_backlog_ms = max(self.counters.max_backlog_ms, (start - now) * 1e3)
            if start - now > d.queue_ms / 1e3:
                self.counters.overflowed += 1
                self.counters.last_overflow_at = time.time()
                return None
            sent = start + size * 8 / d.rate_bps
            self.free_at = sent
        if d.jitter_ms > 0 and now - self._jitter_at >= JITTER_SLOT:
            # One draw per slot, shared by the packets sent in it: a radio schedules a
            # burst together, so a frame's packets are not spread apart one by one.
            self._jitter, self._jitter_at = abs(self.rng.gauss(0.0, d.jitter_ms)), now
        extra = self._jitter if d.jitter_ms > 0 else 0.0
        at = max(sent + (d.delay_ms + extra) / 1e3, self.last_departure)
        self.last_departure = at
        return at


class ImpairedLink:
    """Listens on 127.0.0.1 (or `listen`: the host side of a test's network namespace) and
    forwards to `target` through the profile's impairment.

    `up` is from the peer that sends to this relay (the robot) towards the target, `down`
    the way back. Runs on its own thread and event loop."""

    def __init__(self, target: tuple[str, int], link: LinkProfile | str = "lan", seed: int = 1, listen="127.0.0.1"):
        self.target = target
        self.listen = listen
        self.link = profile(link) if isinstance(link, str) else link
        self._rng = random.Random(seed)
        self.up = DirectionCounters()
        self.down = DirectionCounters()
        self._shape_up = _Shaper(self._rng, self.up)
        self._shape_down = _Shaper(self._rng, self.down)
        self._outage_until = 0.0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._listen: asyncio.DatagramTransport | None = None
        self._flows: dict[tuple, asyncio.DatagramTransport] = {}
        self._ready = threading.Event()
        self.port = 0
        self.events: list[tuple[float, str]] = []  # (time, what changed)

    # -- control (any thread) --------------------------------------------------------
    def set_link(self, link: LinkProfile | str) -> None:
        """Change the condition now (e.g. a bandwidth drop)."""
        self.link = profile(link) if isinstance(link, str) else link
        self.up.max_backlog_ms = self.down.max_backlog_ms = 0.0
        self.events.append((time.time(), f"link {self.link.name}"))

    def outage(self, seconds: float) -> None:
        """Drop everything, both ways, for `seconds` from now."""
        self._outage_until = time.monotonic() + seconds
        self.events.append((time.time(), f"outage {seconds:g} s"))

    @property
    def in_outage(self) -> bool:
        return time.monotonic() < self._outage_until

    def delivered_rate(self, direction: str, since: float, until: float | None = None) -> float:
        """Bits per second delivered in one direction between two wall-clock times."""
        shaper = self._shape_up if direction == "up" else self._shape_down
        until = time.time() if until is None else until
        total = sum(b for t, b in list(shaper.delivered) if since <= t < until)
        return total * 8 / max(until - since, 1e-6)

    # -- lifecycle -------------------------------------------------------------------
    def start(self) -> ImpairedLink:
        self._thread = threading.Thread(target=self._run, name="impaired-link", daemon=True)
        self._thread.start()
        if not self._ready.wait(5):
            raise RuntimeError("the impaired link did not start")
        return self

    def stop(self) -> None:
        loop = self._loop
        if loop is not None and loop.is_running():
            loop.call_soon_threadsafe(loop.stop)
        if self._thread is not None:
            self._thread.join(5)

    def __enter__(self) -> ImpairedLink:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def _run(self) -> None:
        loop = asyncio.new_event_loop()
        self._loop = loop
        asyncio.set_event_loop(loop)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind((self.listen, 0))
        self.port = sock.getsockname()[1]
        self._listen, _ = loop.run_until_complete(loop.create_datagram_endpoint(lambda: _FromPeer(self), sock=sock))
        self._ready.set()
        try:
            loop.run_forever()
        finally:
            for t in [self._listen, *self._flows.values()]:
                t.close()
            loop.run_until_complete(asyncio.sleep(0))
            loop.close()

    # -- forwarding (the link's loop) ------------------------------------------------
    def _schedule(self, shaper: _Shaper, d: Direction, data: bytes, send) -> None:
        now = time.monotonic()
        at = shaper.departure(d, now, len(data) + 28, now < self._outage_until)  # + IP/UDP headers
        if at is None:
            return
        assert self._loop is not None
        self._loop.call_at(self._loop.time() + (at - now), self._deliver, shaper, data, send)

    @staticmethod
    def _deliver(shaper: _Shaper, data: bytes, send) -> None:
        try:
            send(data)
        except OSError:
            return
        shaper.counters.delivered += 1
        shaper.counters.bytes_delivered += len(data)
        shaper.delivered.append((time.time(), len(data) + 28))

    def _from_peer(self, data: bytes, addr: tuple) -> None:
        flow = self._flows.get(addr)
        if flow is None:
            assert self._loop is not None
            self._loop.create_task(self._open_flow(addr, data))
            return
        self._schedule(self._shape_up, self.link.up, data, flow.sendto)

    async def _open_flow(self, addr: tuple, first: bytes) -> None:
        if addr in self._flows:
            self._schedule(self._shape_up, self.link.up, first, self._flows[addr].sendto)
            return
        assert self._loop is not None and self._listen is not None
        listen = self._listen
        transport, _ = await self._loop.create_datagram_endpoint(
            lambda: _FromTarget(self, listen, addr), remote_addr=self.target
        )
        self._flows[addr] = transport
        self._schedule(self._shape_up, self.link.up, first, transport.sendto)

    def _from_target(self, data: bytes, listen: asyncio.DatagramTransport, addr: tuple) -> None:
        self._schedule(self._shape_down, self.link.down, data, lambda d: listen.sendto(d, addr))

    def summary(self) -> dict:
        def one(c: DirectionCounters) -> dict:
            return {
                "packets": c.packets,
                "delivered": c.delivered,
                "lost": c.lost,
                "overflowed": c.overflowed,
                "last_overflow_at": c.last_overflow_at,
                "bytes_delivered": c.bytes_delivered,
                "max_backlog_ms": c.max_backlog_ms,
            }

        return {"profile": self.link.name, "up": one(self.up), "down": one(self.down), "events": self.events}


class _FromPeer(asyncio.DatagramProtocol):
    def __init__(self, link: ImpairedLink):
        self.link = link

    def datagram_received(self, data: bytes, addr) -> None:
        self.link._from_peer(data, addr)


class _FromTarget(asyncio.DatagramProtocol):
    def __init__(self, link: ImpairedLink, listen: asyncio.DatagramTransport, addr: tuple):
        self.link, self.listen, self.addr = link, listen, addr

    def datagram_received(self, data: bytes, addr) -> None:
        self.link._from_target(data, self.listen, self.addr)

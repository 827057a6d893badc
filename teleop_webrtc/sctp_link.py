"""What keeps a peer's data channels alive through a flood of its own messages.

aiortc's SCTP sender ignores the receiver's window and bursts its whole congestion
window (hundreds of kilobytes) at once. A socket with the kernel's default receive
buffer (208 KB) drops most of such a burst while the interpreter is busy; aiortc then
backs off, resends one chunk at a time, and for seconds nothing gets through: a
storm of malformed messages used to silence its own session until it was closed.
Two things here make the flood cost the one who floods only:

- every ICE socket of a peer gets a wide receive buffer, so a burst waits in the
  kernel instead of being dropped;
- the session counts the association's progress (its cumulative TSN moving on) as a
  sign of life: a link busy draining what its peer sent is not a silent page, while a
  frozen or killed page sends no data at all.
"""

from __future__ import annotations

import contextlib
import logging
import socket

log = logging.getLogger(__name__)

#: Bytes a peer's sockets may hold while the interpreter is busy; the kernel caps
#: SO_RCVBUF at net.core.rmem_max (SO_RCVBUFFORCE goes past it where permitted).
RECEIVE_BUFFER = 4 * 1024 * 1024


def peer_sockets(pc) -> list[socket.socket]:
    """The UDP sockets an aiortc peer connection gathered (host and reflexive)."""
    found = []
    for dtls in _dtls_transports(pc):
        connection = getattr(dtls.transport.iceGatherer, "_connection", None)
        for protocol in getattr(connection, "_protocols", []):
            transport = getattr(protocol, "transport", None)
            sock = transport.get_extra_info("socket") if transport is not None else None
            if sock is not None and sock.type == socket.SOCK_DGRAM:
                found.append(sock)
    return found


def _dtls_transports(pc) -> list:
    seen, out = set(), []
    candidates = [t.sender.transport for t in pc.getTransceivers()] + [pc.sctp.transport if pc.sctp else None]
    for dtls in candidates:
        if dtls is not None and id(dtls) not in seen:
            seen.add(id(dtls))
            out.append(dtls)
    return out


def widen_receive_buffers(pc, size: int = RECEIVE_BUFFER) -> int:
    """Give every gathered socket of `pc` a receive buffer of `size` bytes (or the most
    the kernel allows); returns the smallest buffer the sockets ended with."""
    smallest = 0
    for sock in peer_sockets(pc):
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.SOL_SOCKET, getattr(socket, "SO_RCVBUFFORCE", 33), size)
        got = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        if got < size:
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, size)
            got = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        smallest = got if not smallest else min(smallest, got)
    if smallest and smallest < size:
        log.info("peer sockets hold %d KB (net.core.rmem_max caps them); a flood may lose more", smallest // 1024)
    return smallest


class LinkProgress:
    """Whether a peer's SCTP association has taken in new data since the last look."""

    def __init__(self) -> None:
        self._tsn: int | None = None

    def moved(self, pc) -> bool:
        sctp = getattr(pc, "sctp", None)
        tsn = getattr(sctp, "_last_received_tsn", None)
        moved = tsn is not None and self._tsn is not None and tsn != self._tsn
        self._tsn = tsn
        return moved

"""Which connected client is the operator: one at a time, others watch.

A second client never commands by accident: it must ask to take control, and the
client that loses control is told who took it. This is about clients; whether the
operator or the autonomy commands the robot is sgraph_link's authority.
"""

from __future__ import annotations

import collections
import threading
from collections.abc import Callable
from dataclasses import dataclass

Notify = Callable[[dict], None]


@dataclass
class Client:
    """A connected page as the arbiter knows it: id, name and how to tell it things."""

    id: str
    name: str
    notify: Notify  # sends an event to this client's page


class ControlArbiter:
    """One operator at a time among the connected clients; take-over is explicit."""

    def __init__(self):
        self._lock = threading.Lock()
        self._clients: dict[str, Client] = {}
        self.holder: str | None = None
        self.log: collections.deque[dict] = collections.deque(maxlen=1000)  # recent changes of holder

    def join(self, client: Client, want_control: bool) -> bool:
        """Register a client; it gets control only if nobody holds it and it asked."""
        with self._lock:
            self._clients[client.id] = client
            if want_control and self.holder is None:
                self._set(client.id, "joined")
                return True
            return False

    def leave(self, client_id: str) -> None:
        with self._lock:
            self._clients.pop(client_id, None)
            if self.holder == client_id:
                self._set(None, "operator left")

    def take(self, client_id: str) -> None:
        """Explicit take-over: always granted; the previous holder is told."""
        with self._lock:
            if client_id not in self._clients:
                raise KeyError(client_id)
            if self.holder == client_id:
                return
            previous = self._clients.get(self.holder) if self.holder else None
            self._set(client_id, "taken over")
            taker = self._clients[client_id].name
        if previous is not None:
            previous.notify({"type": "control_lost", "by": taker})
        self.broadcast()

    def release(self, client_id: str) -> None:
        with self._lock:
            if self.holder != client_id:
                return
            self._set(None, "released")
        self.broadcast()

    def is_holder(self, client_id: str) -> bool:
        return self.holder == client_id

    def clients(self) -> list[dict]:
        with self._lock:
            return [{"id": c.id, "name": c.name, "in_control": c.id == self.holder} for c in self._clients.values()]

    def _set(self, holder: str | None, reason: str) -> None:
        self.holder = holder
        self.log.append({"holder": holder, "reason": reason})

    def broadcast(self) -> None:
        """Tell every client who holds control now (and whether it is them)."""
        with self._lock:
            clients = list(self._clients.values())
            holder = self._clients[self.holder].name if self.holder in self._clients else None
        for c in clients:
            c.notify({"type": "control", "holder": holder, "you": c.id == self.holder})

"""The Spot's body lease, shared with the robot's other users by the SDK's own rules.

A handler's tablet may hold the lease before the server connects, or take it while the
server drives. `TakeLease` is for an aware person only, so the server acquires (never
takes) on connect and on every reconnect, and when another client holds the lease it
holds the robot and says who. Taking the lease from that client, or acquiring it once it
is free again, is the operator's explicit action (`take`), never the server's own.
"""

from __future__ import annotations

import logging
import threading

from teleop_hardware.robot import LeaseStatus

log = logging.getLogger(__name__)

RETAIN_EVERY = 1.0  # s between retains: well inside the robot's stale time


class LeaseChanged(ValueError):
    """The operator asked to take the lease from a client that no longer holds it."""


class SpotLease:
    """The body lease of one robot connection: acquire, retain, lose, take on request."""

    def __init__(self, lease_client, client_name: str):
        self.client = lease_client
        self.client_name = client_name
        self._lock = threading.Lock()
        self._keepalive = None
        self._ours = False
        self._owner: str | None = None  # who holds it when it is not ours (None: nobody)
        self._lost: str | None = None  # why a lease we held stopped being ours

    # -- what the operator and the pages see ------------------------------------------
    def status(self) -> LeaseStatus:
        with self._lock:
            return LeaseStatus(self._ours, self.client_name if self._ours else self._owner, self._lost or "")

    @property
    def ours(self) -> bool:
        return self._ours

    # -- connect, reconnect ----------------------------------------------------------
    def connect(self) -> bool:
        """On (re)connect: keep the lease if the robot still knows it as ours, else acquire
        it if it is free; a lease someone else holds stays theirs. True when ours."""
        from bosdyn.client.lease import ResourceAlreadyClaimedError

        if self._ours and self._retain_once():
            return True
        self._end_keepalive()
        try:
            self.client.acquire()
        except ResourceAlreadyClaimedError as e:
            owner = e.response.lease_owner.client_name or "another client"
            self._set(False, owner, "")
            log.warning("the lease is held by %s: the robot holds until the operator takes it", owner)
            return False
        self._start_keepalive()
        log.info("lease acquired")
        return True

    def take(self, from_owner: str | None) -> None:
        """The operator's confirmed action: take the lease from `from_owner` (the client the
        operator was shown), or acquire it when it is free. Refused when the lease has
        changed hands since, so that a person takes it only from whom they meant."""
        from bosdyn.client.lease import ResourceAlreadyClaimedError

        self.refresh()
        owner = self.status().owner
        if self._ours:
            return
        if owner != from_owner:
            now, meant = owner or "nobody", from_owner or "nobody"
            raise LeaseChanged(f"the lease is now held by {now}, not {meant}: look again")
        self._end_keepalive()
        if owner is None:
            try:
                self.client.acquire()
            except ResourceAlreadyClaimedError as e:
                raise LeaseChanged(f"the lease was just taken by {e.response.lease_owner.client_name}") from None
        else:
            self.client.take()
            log.warning("lease taken from %s by the operator's action", owner)
        self._start_keepalive()

    def refresh(self) -> None:
        """Who holds the lease now, when it is not ours (ListLeases); a lease we lost is
        handed back here: its keep-alive ends."""
        if self._lost is not None and self._keepalive is not None:
            self._end_keepalive()
        if self._ours:
            return
        leases = self.client.list_leases()
        body = next((r for r in leases if r.resource == "body"), None)
        owner = None
        if body is not None and body.lease_owner.client_name and not body.is_stale:
            owner = body.lease_owner.client_name
        with self._lock:
            self._owner = owner

    def release(self) -> None:
        """At stop: hand the lease back so that the other users may have it."""
        keepalive, ours = self._keepalive, self._ours
        self._end_keepalive()
        if keepalive is not None and ours:
            try:
                self.client.return_lease(keepalive.lease_wallet.get_lease("body"))
            except Exception as e:
                log.warning("could not return the lease: %s", e)
        self._set(False, None, "")

    # -- inside ----------------------------------------------------------------------
    def _set(self, ours: bool, owner: str | None, lost: str | None) -> None:
        with self._lock:
            self._ours, self._owner = ours, owner
            self._lost = lost or None

    def _start_keepalive(self) -> None:
        from bosdyn.client.lease import LeaseKeepAlive

        self._set(True, None, "")
        self._keepalive = LeaseKeepAlive(
            self.client,
            must_acquire=False,
            return_at_exit=False,
            rpc_interval_seconds=RETAIN_EVERY,
            on_failure_callback=self._retain_failed,
            warnings=False,
        )

    def _end_keepalive(self) -> None:
        keepalive, self._keepalive = self._keepalive, None
        if keepalive is not None and keepalive.is_alive():
            keepalive.shutdown()

    def _retain_once(self) -> bool:
        keepalive = self._keepalive
        if keepalive is None:
            return False
        try:
            self.client.retain_lease(keepalive.lease_wallet.get_lease("body"))
            return True
        except Exception as e:
            log.info("the lease from before is no longer ours (%s)", type(e).__name__)
            return False

    def _retain_failed(self, err) -> None:
        """From the keep-alive's thread: a refused retain means the lease is gone (taken,
        revoked, the robot restarted); a failed call is only the link, retried."""
        from bosdyn.client.exceptions import RpcError
        from bosdyn.client.lease import LeaseNotOwnedByWallet, LeaseResponseError, NoSuchLease

        if isinstance(err, RpcError) or not isinstance(err, (LeaseResponseError, LeaseNotOwnedByWallet, NoSuchLease)):
            return
        if self._ours:
            log.error("the lease was lost (%s): another client may have taken the robot", type(err).__name__)
        self._set(False, None, f"lost ({type(err).__name__})")

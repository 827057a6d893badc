"""The server's endpoint in the Spot's E-Stop system, beside the robot's other stops.

A safety officer's tablet or a hardware E-Stop may already be in the robot's
configuration. The server adds its own endpoint next to them (the configuration is
replaced only when it is empty, and then logged), never wipes theirs, and says plainly
when it cannot register (motors on, a full configuration). It remembers the stop it
wants and checks in at that level on its own thread, from the first check-in after a
(re)connect: a STOP pressed while the robot was unreachable is what the robot hears
first when it comes back.
"""

from __future__ import annotations

import logging
import threading

log = logging.getLogger(__name__)


class EstopNotRegistered(RuntimeError):
    """The server's endpoint could not join the robot's E-Stop configuration; says why."""


class SpotEstop:
    """One E-Stop endpoint for the life of the backend: registered on connect, checking in
    every timeout/3 at the level the server wants, deregistered at stop."""

    def __init__(self, name: str, timeout: float):
        self.name, self.timeout = name, float(timeout)
        self._want_stop = False
        self._lock = threading.Lock()  # one check-in at a time, at the level wanted then
        self._endpoint = None
        self.registered = False
        self.problem: str | None = "not registered"
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def want_stop(self) -> bool:
        return self._want_stop

    # -- joining the robot's configuration ---------------------------------------------
    def register(self, client, motors_on: bool) -> None:
        """Join the robot's configuration, beside the endpoints already in it, and check in
        at the wanted level at once. Raises EstopNotRegistered with what to do."""
        from bosdyn.api import estop_pb2
        from bosdyn.client.estop import EstopEndpoint, MotorsOnError
        from bosdyn.client.exceptions import ResponseError

        if self.registered and self._check_in_now():
            return  # the robot still knows us (a short drop): nothing to join again
        if motors_on:
            # Registering seeds the endpoint at CUT: it would stop another user's robot.
            self._fail("the robot's motors are on (another user drives it): it joins once they are off")
        config = client.get_config()
        others = [e.name for e in config.endpoints if e.name != self.name]
        endpoint = EstopEndpoint(client, self.name, self.timeout)
        slot = next((e for e in config.endpoints if e.name == self.name), None)
        if slot is None:
            new = estop_pb2.EstopConfig()
            new.CopyFrom(config)
            new.endpoints.add().CopyFrom(endpoint.to_proto())
            try:
                config = client.set_config(new, config.unique_id)
            except MotorsOnError:
                self._fail("the robot's motors are on: power it off (the tablet) so that the server's stop can join")
            except ResponseError as e:
                self._fail(f"the robot refused a configuration of {len(new.endpoints)} endpoints (full?): {e}")
            if others:
                log.warning("E-Stop: the server's endpoint added beside %s", ", ".join(others))
            else:
                log.warning("E-Stop: the robot's configuration was empty; it now holds the server's endpoint")
            slot = next((e for e in config.endpoints if e.name == self.name), None)
            if slot is None:
                self._fail("the robot's new configuration does not hold the server's endpoint")
        endpoint.from_proto(slot)
        endpoint.estop_timeout = self.timeout
        try:
            with self._lock:
                endpoint.register(config.unique_id)  # seeds the challenge at CUT
                self._endpoint = endpoint
                endpoint.check_in_at_level(self._level(), timeout=self.timeout)
        except ResponseError as e:
            self._fail(f"the robot refused the server's endpoint: {e}")
        self.registered, self.problem = True, None
        log.info("E-Stop endpoint %s registered beside %s", self.name, ", ".join(others) or "no other")

    def _fail(self, why: str):
        self.registered, self.problem = False, why
        raise EstopNotRegistered(f"the server's E-Stop endpoint is not registered: {why}")

    # -- the level -------------------------------------------------------------------
    def want(self, stop: bool) -> None:
        """The server's STOP latched (True) or reset: remembered, and checked in now if the
        robot can be reached; otherwise at the first check-in after it comes back."""
        self._want_stop = bool(stop)
        if self.registered and not self._check_in_now() and stop:
            log.error("E-Stop: the robot is unreachable; the STOP goes out at the first check-in it answers")

    def _level(self) -> int:
        from bosdyn.api import estop_pb2

        return estop_pb2.ESTOP_LEVEL_SETTLE_THEN_CUT if self._want_stop else estop_pb2.ESTOP_LEVEL_NONE

    def _check_in_now(self) -> bool:
        """One check-in at the wanted level; False (and why, kept) when it failed."""
        from bosdyn.client.estop import ConfigMismatchError, EndpointUnknownError

        endpoint = self._endpoint
        if endpoint is None:
            return False
        try:
            with self._lock:
                endpoint.check_in_at_level(self._level(), timeout=self.timeout)
        except (EndpointUnknownError, ConfigMismatchError) as e:
            # The robot no longer knows this endpoint (restarted, reconfigured): join again.
            self.registered, self.problem = False, f"the robot forgot the endpoint ({type(e).__name__})"
            return False
        except Exception:
            return False  # the link: the next round tries again
        return True

    def start(self) -> None:
        """Check in every timeout/3 for the life of the backend; a failed check-in (the link)
        is tried again at the next round, a forgotten endpoint is left to `register`."""
        if self._thread is not None:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="spot-estop", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(self.timeout / 3.0):
            if self.registered:
                self._check_in_now()

    def halt(self) -> None:
        """The check-ins end, the endpoint stays: as a hung server, the robot settles, then cuts."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2)
            self._thread = None

    def shutdown(self) -> None:
        """At stop: the check-ins end and the endpoint leaves the configuration, so that the
        robot's other users are not stopped by a server that is gone."""
        self.halt()
        endpoint, self._endpoint = self._endpoint, None
        if endpoint is not None and self.registered:
            try:
                endpoint.deregister()
            except Exception as e:
                log.warning("E-Stop: could not deregister the server's endpoint: %s", e)
        self.registered, self.problem = False, "the server's endpoint left at stop"

"""The Spot's other users, played by the unmodified Spot SDK: a handler's tablet that holds
the lease and a safety officer's E-Stop, as the tests of the shared robot need them."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time

import bosdyn.client
from bosdyn.client.estop import EstopClient, EstopEndpoint, EstopKeepAlive
from bosdyn.client.lease import LeaseClient, LeaseKeepAlive

from teleop_spot.robot import SpotConfig, SpotRobot


def start_spot_api(tls, port: int = 0):
    """`teleop sim spot-api` as its own process: (port, ca path, process)."""
    env = os.environ | {"SPOT_USERNAME": "officer", "SPOT_PASSWORD": "s3cret", "MUJOCO_GL": "egl"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "teleop_server.cli", "sim", "spot-api", "--tls", str(tls), "--port", str(port)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
    )
    line = ""
    deadline = time.time() + 60
    while time.time() < deadline and "Spot API on" not in line:
        line = proc.stdout.readline()
        if not line and proc.poll() is not None:
            break
    m = re.search(r"on 127[.]0[.]0[.]1:([0-9]+), CA ([^ ]+)", line.strip())
    assert m, f"teleop sim spot-api did not start: {line!r}"
    return int(m.group(1)), m.group(2), proc


def spot_server_config(spot_api, monkeypatch, **kw):
    """The local server on the Spot backend against the fixture's Spot API, the test pattern as camera."""
    from helpers import local_config

    port, ca, _ = spot_api
    monkeypatch.setenv("SPOT_USERNAME", "officer")
    monkeypatch.setenv("SPOT_PASSWORD", "s3cret")
    return local_config(
        eye_size=240,
        robot="spot",
        robot_options={"hostname": "127.0.0.1", "port": port, "ca": ca, "estop_timeout": 3.0},
        camera="test-pattern",
        **kw,
    )


def connect(port, ca, **kw) -> SpotRobot:
    robot = SpotRobot(SpotConfig(hostname="127.0.0.1", port=port, ca=ca, **kw), "officer", "s3cret")
    robot.start()
    return robot


class Tablet:
    """Another client of the robot, by the SDK's own calls: `hold_lease`, `take_lease`,
    `return_lease`, `join_estop`, `owner`, `stop_level`."""

    def __init__(self, port: int, ca: str, name: str = "tablet-1", user: str = "officer", password: str = "s3cret"):
        self.name = name
        sdk = bosdyn.client.create_standard_sdk(name, cert_resource_glob=ca)
        self.robot = sdk.create_robot("127.0.0.1")
        self.robot.update_secure_channel_port(port)
        self.robot.authenticate(user, password)
        self.lease_client = self.robot.ensure_client(LeaseClient.default_service_name)
        self.estop_client = self.robot.ensure_client(EstopClient.default_service_name)
        self.lease_keepalive = self.estop_keepalive = None
        self.client_name: str | None = None

    # -- the lease ---------------------------------------------------------------------
    def hold_lease(self) -> None:
        """Acquire the body lease and keep it, as the tablet does when the handler drives."""
        self.lease_client.acquire()
        self._keep()

    def take_lease(self) -> None:
        """The handler takes the robot on the tablet (a person who knows)."""
        self.lease_client.take()
        self._keep()

    def _keep(self) -> None:
        self.client_name = self.owner()  # as the robot names it (the SDK adds host and program)
        if self.lease_keepalive is not None:
            self.lease_keepalive.shutdown()
        self.lease_keepalive = LeaseKeepAlive(self.lease_client, must_acquire=False, warnings=False)

    def return_lease(self) -> None:
        keepalive, self.lease_keepalive = self.lease_keepalive, None
        keepalive.shutdown()
        self.lease_client.return_lease(keepalive.lease_wallet.get_lease("body"))

    def owner(self) -> str | None:
        body = next(r for r in self.lease_client.list_leases() if r.resource == "body")
        return body.lease_owner.client_name or None if not body.is_stale else None

    def still_holds(self) -> bool:
        """Whether the tablet's own lease is still the robot's current one (a retain works)."""
        try:
            self.lease_client.retain_lease(self.lease_keepalive.lease_wallet.get_lease("body"))
            return True
        except Exception:
            return False

    # -- the E-Stop --------------------------------------------------------------------
    def join_estop(self, timeout: float = 9.0) -> None:
        """The safety officer's stop: the robot's configuration was empty, so it is the tablet's own."""
        endpoint = EstopEndpoint(self.estop_client, f"{self.name}-estop", timeout)
        endpoint.force_simple_setup()
        self.estop_keepalive = EstopKeepAlive(endpoint)  # checks in at "no stop"

    def press_stop(self) -> None:
        self.estop_keepalive.settle_then_cut()

    def release_stop(self) -> None:
        self.estop_keepalive.allow()

    def stop_level(self) -> int:
        return self.estop_client.get_status().stop_level

    def estop_names(self) -> list[str]:
        return [e.name for e in self.estop_client.get_config().endpoints]

    def endpoint_levels(self) -> dict[str, int]:
        return {e.endpoint.name: e.stop_level for e in self.estop_client.get_status().endpoints}

    def close(self) -> None:
        for k in (self.lease_keepalive, self.estop_keepalive):
            if k is not None:
                try:
                    k.shutdown()
                except Exception:
                    pass
        self.lease_keepalive = self.estop_keepalive = None

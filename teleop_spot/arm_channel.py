"""The Spot's arm from another process: a client of the Spot API of its own, on the
server's login and a sublease of the server's lease (`SpotRobot.arm_channel()` names
this class and what it needs).

The robot takes a command when its lease is not older than the newest it has seen for
the resources the command uses: the arm's trajectories go on a sublease the server made
for this process, and the server hands a newer one (`renew`) after any command of its
own that used the arm (a brake, the door behaviour, a stop), so that neither side's
commands make the other's stale by accident. The calls go from one thread of the
channel's own, each as its wish comes, not waiting for the answer to the one before (a
round trip on a busy link is tens of ms); `send` only replaces the newest wish.
"""

from __future__ import annotations

import base64
import logging
import threading
from typing import Any

import numpy as np

from teleop_core.ratelog import RateLimitedLog
from teleop_hardware.robot import arm_target_changed

log = logging.getLogger(__name__)
rate_log = RateLimitedLog(log)

IN_FLIGHT = 4  # commands on their way at once, at most


def lease_text(lease) -> str:
    """A lease (the SDK's `Lease`) as plain text, to cross a process boundary."""
    return base64.b64encode(lease.lease_proto.SerializeToString()).decode()


def lease_from_text(text: str):
    """The SDK's `Lease` from `lease_text`'s form."""
    from bosdyn.api import lease_pb2
    from bosdyn.client.lease import Lease

    proto = lease_pb2.Lease()
    proto.ParseFromString(base64.b64decode(text))
    return Lease(proto)


class SpotArmChannel:
    """Arm trajectories and gripper openings on a connection of this process's own; the
    newest wish wins, one call on its way at a time."""

    def __init__(
        self,
        hostname: str,
        port: int = 0,
        ca: str = "",
        client_name: str = "teleop-arm",
        serial: str = "",
        token: str = "",
        lease: str = "",
        arm_lookahead: float = 0.12,
        max_velocity: float = 1.0,
        max_acceleration: float = 2.0,
    ):
        import bosdyn.client
        from bosdyn.client.robot_command import RobotCommandClient

        from teleop_spot.identity import check_serial

        if not token:
            raise ValueError("the Spot's arm channel needs the server's login (it was not connected)")
        self.client_name = client_name
        self.lookahead, self.max_velocity, self.max_acceleration = arm_lookahead, max_velocity, max_acceleration
        sdk = bosdyn.client.create_standard_sdk(client_name, cert_resource_glob=ca or None)
        self.robot = sdk.create_robot(hostname)
        if port:
            self.robot.update_secure_channel_port(port)
        if serial:
            check_serial(self.robot, serial)
        self.robot.update_user_token(token)  # the server's login; no second one
        self.client = self.robot.ensure_client(RobotCommandClient.default_service_name)
        self._lock = threading.Condition()
        self._lease = None  # the newest lease of this process's, advanced for every command
        self._wish: tuple[np.ndarray, float] | None = None  # newest not yet sent
        self._in_flight = 0  # commands on their way, not yet answered
        self._fired = 0
        self._closed = False
        self._q: np.ndarray | None = None  # what went last
        self._opening: float | None = None
        self.sent = {"commands": 0, "refused": 0, "superseded": 0}
        self.renew(lease=lease)
        self._thread: threading.Thread | None = None  # started at the first send: it inherits the caller's priority

    def renew(self, **options: Any) -> None:
        """A newer lease (and login) from the server: this process's commands go on a sublease of it."""
        with self._lock:
            if options.get("token"):
                self.robot.update_user_token(options["token"])
            if "lease" in options:
                self._lease = (
                    lease_from_text(options["lease"]).create_sublease(self.client_name) if options["lease"] else None
                )

    def send(self, q: np.ndarray, gripper: float) -> None:
        q = np.asarray(q, float)
        with self._lock:
            if not arm_target_changed(q, self._q) and gripper == self._opening and self._wish is None:
                return
            self._wish = (q.copy(), float(gripper))
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="spot-arm-channel", daemon=True)
                self._thread.start()
            self._lock.notify()

    def busy(self) -> bool:
        with self._lock:
            return self._in_flight > 0 or self._wish is not None

    def close(self) -> None:
        with self._lock:
            self._closed = True
            self._lock.notify()
        if self._thread is not None:
            self._thread.join(timeout=2)

    def _run(self) -> None:
        """Each wish goes as it comes, without waiting for the answer to the one before
        (a round trip on a busy link is tens of ms); at most IN_FLIGHT on their way."""
        while True:
            with self._lock:
                while (self._wish is None or self._in_flight >= IN_FLIGHT) and not self._closed:
                    self._lock.wait()
                wish, self._wish = self._wish, None
                if self._closed or wish is None:
                    return
                lease = self._lease
                if lease is not None:
                    self._lease = lease = lease.create_newer()
            self._command(*wish, lease)

    def _command(self, q: np.ndarray, opening: float, lease) -> None:
        """One synchronised arm-and-gripper command for what changed, on `lease`."""
        from bosdyn.client.robot_command import RobotCommandBuilder

        if lease is None:
            rate_log.warning("lease", "the Spot's arm channel has no lease of the server's: nothing sent")
            return
        parts = []
        arm = arm_target_changed(q, self._q)
        if arm:
            parts.append(
                RobotCommandBuilder.arm_joint_move_helper(
                    joint_positions=[q.tolist()],
                    times=[self.lookahead],
                    max_vel=self.max_velocity,
                    max_acc=self.max_acceleration,
                )
            )
        if opening != self._opening:
            parts.append(RobotCommandBuilder.claw_gripper_open_fraction_command(opening))
        if not parts:
            return
        with self._lock:
            # What went, taken or not: the same wish is not resent (the arm stays; a gripper
            # holding something keeps it) until it changes.
            self._q, self._opening = (q.copy() if arm else self._q), opening
            self._in_flight += 1
            self._fired += 1
            n = self._fired
        try:
            future = self.client.robot_command_async(
                RobotCommandBuilder.build_synchro_command(*parts), lease=lease.lease_proto
            )
        except Exception as e:
            self._answered(n, e)
            return
        future.add_done_callback(lambda f: self._answered(n, f.exception()))

    def _answered(self, n: int, error: BaseException | None) -> None:
        """The robot's answer to command `n` (from the client library's thread)."""
        from bosdyn.client.exceptions import LeaseUseError

        with self._lock:
            self._in_flight -= 1
            superseded = n < self._fired
            self._lock.notify()
        if error is None:
            self.sent["commands"] += 1
        elif superseded and isinstance(error, LeaseUseError):
            self.sent["superseded"] += 1  # a newer one of ours came first: the robot takes the newest
        else:  # refused (a lease made stale, motors off) or the link: said, the next goes
            self.sent["refused"] += 1
            rate_log.warning("refused", "the Spot refused the arm's command: %s: %s", type(error).__name__, error)

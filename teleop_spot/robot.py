"""The real Spot with arm as a robot backend, through the unmodified Spot SDK.

The control loop calls this backend at 500 Hz and must never wait on the network: the
commands only replace the newest wish, and one I/O thread sends them at rates the
robot takes (the base as a velocity with an end time, so the robot stops by itself
when commands stop; the arm as a short joint trajectory; the gripper on change),
while a state thread keeps the newest robot state. Every SDK error becomes a fault
the server shows the operator, and a hold, never a crash.

The robot is shared: its lease is acquired, never taken, and a lease another client
holds stays theirs until the operator takes it (`spot.lease`); the server's E-Stop
joins the robot's others and asserts the stop it wants on every reconnect
(`spot.estop`); while the robot's own door behaviour runs nothing else is sent; the
robot is who it should be and its certificate is explained when it is not
(`spot.identity`); one time sync runs for the backend's life, re-checked every second.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from typing import Any

import numpy as np

from teleop_core.ratelog import RateLimitedLog
from teleop_hardware import description as desc
from teleop_hardware.arm_channel import ArmChannelSpec, ArmElsewhere
from teleop_hardware.robot import (
    ArmTiming,
    LeaseStatus,
    LocalGrid,
    PerceptionEvent,
    Robot,
    RobotState,
    arm_target_changed,
    checked_arm_target,
    checked_opening,
)
from teleop_spot.config import SpotConfig, credentials
from teleop_spot.door import SpotDoors
from teleop_spot.estop import EstopNotRegistered, SpotEstop
from teleop_spot.identity import RobotIdentityError, check_serial, explain_connect_error
from teleop_spot.lease import SpotLease

log = logging.getLogger(__name__)
rate_log = RateLimitedLog(log)

ARM_JOINTS = ("arm0.sh0", "arm0.sh1", "arm0.el0", "arm0.el1", "arm0.wr0", "arm0.wr1")
GRIPPER_JOINT = "arm0.f1x"
GRIPPER_OPEN_RAD = 1.5708
RECONNECT_AFTER = 1.0  # s of failing state reads: the connection is gone
RECONNECT_EVERY = 2.0  # s between reconnection attempts
LEASE_LOOK_EVERY = 1.0  # s between looks at who holds a lease that is not ours


class SpotRobot(Robot):
    """A Spot with arm over the Spot API: lease, E-Stop endpoint, time sync, commands, state."""

    Config = SpotConfig

    def __init__(self, config: SpotConfig, username: str, password: str):
        if not config.hostname:
            raise ValueError("the Spot backend needs the robot's address: --robot-option hostname=HOST")
        self.config = config
        self._username, self._password = username, password
        self._lock = threading.Lock()
        self._base: tuple[float, float, float, float] | None = None  # v_x, v_y, yaw rate, until (robot clock)
        self._base_stop = False
        self._arm_q: np.ndarray | None = None
        self._arm_q_at = 0.0  # when the control loop asked for it (wall clock)
        self._arm_sent: np.ndarray | None = None
        self.arm_applied: collections.deque = collections.deque(maxlen=20000)  # (asked, the robot took it)
        # No arm or gripper command goes out before the robot's own state is known: the
        # placeholder state above must never become a target.
        self._state_known = False
        self.expired_commands = 0  # base commands the robot refused as arriving after their end time
        self.doors = SpotDoors(self)
        self.arm_elsewhere: ArmElsewhere | None = None  # the process commanding the arm, where one does
        self._gripper: float | None = None
        self._gripper_sent: float | None = None
        self._state = RobotState(
            0.0, np.zeros(3), desc.STANDING_HEIGHT, np.zeros(3), desc.ARM_STOW.copy(), np.zeros(6), 0.0
        )
        self._fault: str | None = "not connected"
        self._stop = threading.Event()
        self._wake = threading.Event()  # a new arm target or a stop: send now
        self.sending = threading.Lock()  # the send loop's commands, and the door behaviour's start
        self._threads: list[threading.Thread] = []
        self.powered = False
        self.robot: Any = None  # the SDK's robot: one for the backend's life, and one time-sync thread
        self.serial = ""
        self.connected = False
        self.lease_holder: SpotLease | None = None
        self.estop_link = SpotEstop(config.client_name, config.estop_timeout)
        self._motors_on = False  # as the robot's state last said
        # The gripper wish when the lease or the link went: not sent again until it changes,
        # so that an object in the gripper stays held whatever the wish was meanwhile.
        self._gripper_hold: tuple[bool, float | None] = (False, None)
        self._had_lease = False  # at the last look: a lease that goes is seen once
        self._time_synced = False

    @classmethod
    def from_config(cls, config: SpotConfig) -> SpotRobot:
        user, password = credentials()
        return cls(config, user, password)

    # -- lifecycle -------------------------------------------------------------------
    def start(self) -> None:
        """Connect: the robot's identity, authenticate, time sync, join the E-Stop, acquire
        the lease if free. Powering on and standing wait for the operator (`set_power(True)`)."""
        self._connect()  # reads the real arm before the control loop holds it anywhere
        self._stop.clear()
        self._threads = [
            threading.Thread(target=self._send_loop, name="spot-commands", daemon=True),
            threading.Thread(target=self._state_loop, name="spot-state", daemon=True),
        ]
        for t in self._threads:
            t.start()

    def _sdk_robot(self):
        import bosdyn.client

        if self.robot is None:
            cfg = self.config
            sdk = bosdyn.client.create_standard_sdk(cfg.client_name, cert_resource_glob=cfg.ca or None)
            robot = sdk.create_robot(cfg.hostname)
            if cfg.port:
                robot.update_secure_channel_port(cfg.port)
            self.robot = robot
        return self.robot

    def _connect(self) -> None:
        """Who the robot is (before any credential), authenticate, time sync; the E-Stop
        first, at the level the server wants; then the lease, acquired if free."""
        from bosdyn.client.estop import EstopClient
        from bosdyn.client.lease import LeaseClient

        cfg = self.config
        robot = self._sdk_robot()
        try:
            self.serial = check_serial(robot, cfg.serial)
            robot.authenticate(self._username, self._password)
            robot.start_time_sync(cfg.time_sync_every)  # restarts the one thread if a lost link ended it
            self._time_synced = True
            robot.time_sync.wait_for_sync(timeout_sec=10)
        except RobotIdentityError:
            raise
        except Exception as e:
            why = explain_connect_error(e, cfg.hostname, cfg.ca)
            if why is not None:
                raise RobotIdentityError(why) from e
            raise
        self._read_state()
        try:
            self.estop_link.register(robot.ensure_client(EstopClient.default_service_name), self._motors_on)
        except EstopNotRegistered as e:
            log.error("Spot: %s", e)
        self.estop_link.start()
        if self.lease_holder is None:
            self.lease_holder = SpotLease(robot.ensure_client(LeaseClient.default_service_name), cfg.client_name)
        self._had_lease = self.lease_holder.connect()
        self.renew_arm_elsewhere()  # a lease acquired anew: the arm's process commands on it
        self._arm_sent = None
        self.connected = True
        self._fault = None
        lease = self.lease_holder.status()
        log.info(
            "connected to Spot %s at %s: %s; E-Stop %s",
            self.serial,
            cfg.hostname,
            "lease acquired" if lease.ours else f"the lease is {lease.owner}'s",
            "registered" if self.estop_link.registered else self.estop_link.problem,
        )

    def _drop_connection(self, why: str) -> None:
        """The robot's API is gone: nothing is sent until it answers again. The lease and
        E-Stop check-ins go on trying, so a short drop keeps both."""
        self.powered = False  # a robot that comes back is powered on again only by the operator
        self._forget_wishes()
        self.connected = False
        self._fault = f"connection lost: {why}"
        log.error("Spot: %s; reconnecting", self._fault)

    def _forget_wishes(self) -> None:
        """The control loop says anew after a lost link or lease: no arm target from before,
        and the gripper stays as it is until its wish changes."""
        with self._lock:
            self._gripper_hold = (True, self._gripper)
            self._arm_q = self._gripper = None
            self._state_known = False

    def stop(self) -> None:
        """Sit and power off if powered, stop sending, return the lease, leave the E-Stop."""
        self.stop_base()
        if self.robot is not None and self.powered:
            try:
                self.set_power(False)
            except Exception as e:
                log.warning("could not sit and power off: %s", e)
        self._stop.set()
        self._wake.set()
        for t in self._threads:
            t.join(timeout=2)
        self._threads = []
        if self.lease_holder is not None:
            self.lease_holder.release()  # the other users may have it
        self.estop_link.shutdown()  # leaves the configuration: the others' stops alone decide
        if self._time_synced:
            self.robot.time_sync.stop()

    # -- the operator's explicit actions -----------------------------------------------
    def set_power(self, on: bool) -> None:
        """Power on and stand, or sit and power off: only on the operator's request."""
        from bosdyn.client.robot_command import RobotCommandBuilder, RobotCommandClient, blocking_stand

        if self.robot is None or not self.connected:
            raise ValueError("the robot is not reachable")
        lease = self.lease()
        if lease is not None and not lease.ours:
            raise ValueError(f"the lease is {lease.owner or 'free'}: take it first (the operator's action)")
        if on and not self.estop_link.registered:
            raise ValueError(f"power on refused: the server's E-Stop is not registered ({self.estop_link.problem})")
        command = self.robot.ensure_client(RobotCommandClient.default_service_name)
        if on:
            self.robot.power_on(timeout_sec=20)
            blocking_stand(command, timeout_sec=10)
            self._arm_sent = None
            self.powered = True
            if self._fault and "motor power" in self._fault:
                self._fault = None
        else:
            self.powered = False
            command.robot_command(RobotCommandBuilder.synchro_sit_command())
            self.robot.power_off(cut_immediately=False, timeout_sec=20)

    def estop(self, engaged: bool) -> None:
        """The project's e-stop on the robot's own: settle, then cut power; allow on reset.
        Remembered while the robot is unreachable, and asserted first when it is back."""
        if engaged:
            self.powered = False
        self.estop_link.want(engaged)

    def lease(self) -> LeaseStatus | None:
        if self.lease_holder is None:
            return LeaseStatus(False, None, "not connected")
        return self.lease_holder.status()

    def take_lease(self, from_owner: str | None) -> None:
        """The operator's confirmed action: the lease taken from `from_owner`, or acquired.
        The robot is then unpowered to the server until the operator powers it."""
        if self.lease_holder is None or not self.connected:
            raise ValueError("the robot is not reachable")
        self._forget_wishes()
        self.powered = False
        self.lease_holder.take(from_owner)
        self._had_lease = True
        self.renew_arm_elsewhere()
        log.warning("Spot: the lease is the server's again (the operator's action, from %s)", from_owner or "nobody")

    def stop_behaviour(self, why: str) -> None:
        """A door behaviour in progress is stopped by a stop command before anyone drives."""
        from bosdyn.client.robot_command import RobotCommandBuilder, RobotCommandClient

        running = self.doors.stop(why)
        if running and self.robot is not None and self.lease_holder is not None and self.lease_holder.ours:
            client = self.robot.ensure_client(RobotCommandClient.default_service_name)
            client.robot_command(RobotCommandBuilder.stop_command())
            self.renew_arm_elsewhere()  # the stop used the arm: the process's lease is older now
            log.warning("Spot: door behaviour for %s stopped: %s", ", ".join(running), why)

    def behaviour_running(self) -> bool:
        return self.doors.running()

    def command_base(self, v_x: float, v_y: float, yaw_rate: float, timeout: float | None = None) -> None:
        v = (float(v_x), float(v_y), float(yaw_rate))
        if not all(np.isfinite(v)):
            raise ValueError(f"base velocity must be finite, got {v}")
        with self._lock:
            self._base = (*v, time.time() + (0.6 if timeout is None else timeout))
            self._base_stop = False

    def stop_base(self) -> None:
        with self._lock:
            self._base, self._base_stop = None, True
        self._wake.set()

    def command_arm(self, q) -> None:
        q = checked_arm_target(q)
        with self._lock:
            changed = arm_target_changed(q, self._arm_q)
            self._arm_q, self._arm_q_at = q.copy(), time.time()
        if changed:
            self._wake.set()

    def command_gripper(self, opening: float) -> None:
        opening = checked_opening(opening)
        with self._lock:
            self._gripper = opening

    def state(self) -> RobotState:
        return self._state

    def fault(self) -> str | None:
        """The link first; then an E-Stop that could not join, and a lease not the server's."""
        if self._fault:
            return self._fault
        if not self.estop_link.registered:
            return f"E-Stop: {self.estop_link.problem}"
        lease = self.lease()
        if lease is not None and not lease.ours:
            if lease.owner:
                return f"the lease is held by {lease.owner}: the robot holds (take the lease to drive)"
            return "the lease is free: acquire it to drive" + (f" (lost: {lease.lost})" if lease.lost else "")
        return None

    def arm_timing(self) -> ArmTiming:
        """When the control loop asked for each arm target and when the robot accepted the
        trajectory; the arm's motion is seen on the robot's side (the sim's own record)."""
        return ArmTiming(list(self.arm_applied), [])

    def perceive(self) -> PerceptionEvent:
        """Perception on the real robot comes from the external S-graph system (its API);
        the built-in autonomy sees nothing here."""
        s = self._state
        return PerceptionEvent(
            s.time,
            s.base_pose.copy(),
            [],
            LocalGrid(float(s.base_pose[0]), float(s.base_pose[1]), 0.1, np.full((1, 1), -1, np.int8)),
        )

    def open_door(self, door_id: str, position=None) -> None:
        """Spot's door behaviour (the door service): the search ray runs from the body to
        where the S-graph has the door's opening, in the odom frame; the robot grasps the
        handle, opens the door and reports through the door feedback (`spot.door`)."""
        if position is None:
            raise ValueError("the Spot's door behaviour needs where the door is (the S-graph's door node)")
        if not self.powered or self.robot is None:
            raise ValueError("power the robot on first")
        self.doors.open(door_id, [float(v) for v in position])

    def door_progress(self, door_id: str) -> str:
        return self.doors.progress(door_id)

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    # -- the arm from another process (`teleop_control`) -------------------------------
    def arm_channel(self) -> ArmChannelSpec | None:
        """The arm through a Spot API client of the other process's own, on this backend's
        login and a sublease of its lease (none while the lease is another's: the process's
        commands wait for a renewal)."""
        limits = _arm_limits()
        cfg = self.config
        options = {
            "hostname": cfg.hostname,
            "port": cfg.port,
            "ca": cfg.ca,
            "client_name": f"{cfg.client_name}-arm",
            "serial": cfg.serial,
            "token": getattr(self.robot, "user_token", None) or "",
            "lease": self._lease_for_elsewhere(),
            "arm_lookahead": cfg.arm_lookahead,
            "max_velocity": limits[0],
            "max_acceleration": limits[1],
        }
        return ArmChannelSpec("teleop_spot.arm_channel:SpotArmChannel", options)

    def arm_commanded_elsewhere(self, q: np.ndarray) -> None:
        """The control process commands the arm (again): a wish of this backend's own from
        while it was down (a brake) is over and never sent after, and the next brake goes
        whatever this backend sent before."""
        if self._arm_q is None and self._arm_sent is None:
            return  # each control tick: nothing to forget
        with self._lock:
            self._arm_q, self._arm_sent = None, None

    def attach_arm_elsewhere(self, elsewhere: ArmElsewhere | None) -> None:
        self.arm_elsewhere = elsewhere  # it was started on a lease of its own (`arm_channel()`)

    def renew_arm_elsewhere(self) -> None:
        """A newer sublease (and the login) to the process commanding the arm elsewhere, after
        a command of this backend's own that used the arm made the one it has stale."""
        elsewhere = self.arm_elsewhere
        if elsewhere is None or self.robot is None:
            return
        lease = self._lease_for_elsewhere()
        if not lease:
            return
        try:
            elsewhere.renew({"lease": lease, "token": self.robot.user_token or ""})
        except Exception as e:  # said, never the end of the thread that asked (the sender, the door)
            log.error("Spot: the arm's process could not be handed a newer lease: %s: %s", type(e).__name__, e)

    def _lease_for_elsewhere(self) -> str:
        """The body lease advanced past every command this backend sent, as text ("" when not ours)."""
        from teleop_spot.arm_channel import lease_text

        if self.robot is None or self.lease_holder is None or not self.lease_holder.ours:
            return ""
        try:
            return lease_text(self.robot.lease_wallet.advance())
        except Exception as e:  # not in the wallet (lost meanwhile): nothing to hand on
            log.info("no lease to hand the arm's process: %s", type(e).__name__)
            return ""

    # -- the I/O threads ---------------------------------------------------------------
    def _send_loop(self) -> None:
        from bosdyn.client.robot_command import ExpiredError, RobotCommandBuilder, RobotCommandClient

        period, arm_period = 1.0 / self.config.command_rate_hz, 1.0 / self.config.arm_rate_hz
        limits = _arm_limits()
        last = time.monotonic()
        while not self._stop.is_set():
            # A new target or a stop wakes the loop; the base's renewal comes each period.
            self._wake.wait(max(0.0, last + period - time.monotonic()))
            self._wake.clear()
            if self._stop.is_set():
                break
            last = time.monotonic()
            with self._lock:
                base, base_stop, arm, grip = self._base, self._base_stop, self._arm_q, self._gripper
                arm_at = self._arm_q_at
                self._base_stop = False
            if not self.powered or not self.connected or self.robot is None:
                continue
            if self.lease_holder is None or not self.lease_holder.ours:
                continue  # another client's robot now: nothing from here
            capped = renew = False
            # Checked and sent under one lock with the door behaviour's start: a command
            # from here never reaches the robot after the behaviour's and pre-empts it.
            with self.sending:
                if self.behaviour_running():
                    continue  # the robot's own door behaviour: a command would pre-empt it
                if not self._state_known:
                    arm = grip = None
                try:
                    client = self.robot.ensure_client(RobotCommandClient.default_service_name)
                    now = time.time()
                    try:
                        if base is not None and base[3] > now:
                            cmd = RobotCommandBuilder.synchro_velocity_command(base[0], base[1], base[2])
                            client.robot_command(cmd, end_time_secs=min(base[3], now + 1.0))
                        elif base_stop:
                            client.robot_command(
                                RobotCommandBuilder.synchro_velocity_command(0.0, 0.0, 0.0), end_time_secs=now + 0.3
                            )
                    except ExpiredError:
                        # A velocity command that reached the robot after its end time (a slow link,
                        # a busy machine): the robot refused it and stands; the next one is fresh.
                        self.expired_commands += 1
                        rate_log.warning("expired", "a base command reached the robot after its end time; it stands")
                    if arm is not None and arm_target_changed(arm, self._arm_sent):
                        cmd = RobotCommandBuilder.arm_joint_move_helper(
                            joint_positions=[arm.tolist()],
                            times=[self.config.arm_lookahead],
                            max_vel=limits[0],
                            max_acc=limits[1],
                        )
                        client.robot_command(cmd)
                        self._arm_sent = arm
                        self.arm_applied.append((arm_at, time.time()))
                        capped = renew = True
                    held, held_wish = self._gripper_hold
                    if grip is not None and held and grip == held_wish:
                        grip = None  # the wish from before the loss: the gripper stays as it is
                    elif grip is not None and held:
                        self._gripper_hold = (False, None)
                    if grip is not None and grip != self._gripper_sent:
                        client.robot_command(RobotCommandBuilder.claw_gripper_open_fraction_command(grip))
                        self._gripper_sent = grip
                        renew = True
                    if self._fault and self._fault.startswith("command"):
                        self._fault = None
                except Exception as e:  # a refused or lost command: hold, and say why
                    self._fault = f"command refused: {type(e).__name__}: {e}"
                    self._arm_sent = None
                    rate_log.warning("command", "Spot command failed: %s", e)
            if renew:
                self.renew_arm_elsewhere()  # a brake of ours while the arm's process was down
            if capped:
                self._stop.wait(arm_period)  # the next target after the cap, coalesced

    def _read_state(self) -> None:
        from bosdyn.api import robot_state_pb2
        from bosdyn.client.robot_state import RobotStateClient

        client = self.robot.ensure_client(RobotStateClient.default_service_name)
        proto = client.get_robot_state(timeout=1.0)
        self._state = _state_from_proto(proto, self._state)
        self._state_known = True
        self._motors_on = proto.power_state.motor_power_state == robot_state_pb2.PowerState.STATE_ON
        if self.powered and proto.power_state.motor_power_state == robot_state_pb2.PowerState.STATE_OFF:
            # Cut by the robot itself (its E-Stop after missed check-ins, its comms-loss
            # behaviour, a hardware stop): nothing moves until the operator powers it again.
            self.powered = False
            self._fault = "the robot cut its motor power: power it on again (Power on & stand)"
            log.error("Spot: motor power is off though the server had powered it")

    def _state_loop(self) -> None:
        """The newest state at its rate; a robot silent for RECONNECT_AFTER is reconnected
        to, every RECONNECT_EVERY, until it answers; the lease and E-Stop looked after."""

        period = 1.0 / self.config.state_rate_hz
        failing_since = None
        looked_at = 0.0
        while not self._stop.wait(period):
            if not self.connected:  # lost: try again
                try:
                    self._connect()
                    failing_since = None
                except RobotIdentityError as e:
                    self._fault = str(e)
                    rate_log.error("identity", "Spot: %s", e)
                    self._stop.wait(RECONNECT_EVERY)
                except Exception as e:
                    self._fault = f"connection lost: reconnecting ({type(e).__name__})"
                    self._stop.wait(RECONNECT_EVERY)
                continue
            try:
                self._read_state()
                failing_since = None
                if self._fault and self._fault.startswith("state"):
                    self._fault = None
                now = time.monotonic()
                if now - looked_at >= LEASE_LOOK_EVERY:
                    looked_at = now
                    self._look_after_lease_and_estop()
            except Exception as e:
                self._fault = f"state: {type(e).__name__}: {e}"
                rate_log.warning("state", "Spot state failed: %s", e)
                failing_since = failing_since or time.monotonic()
                if time.monotonic() - failing_since > RECONNECT_AFTER:
                    self._drop_connection(type(e).__name__)

    def _look_after_lease_and_estop(self) -> None:
        """A lease gone to another client: the server holds, forgets its wishes and never
        takes it back by itself; an E-Stop that could not join tries again."""
        from bosdyn.client.estop import EstopClient

        holder = self.lease_holder
        if holder is not None:
            holder.refresh()
            was_ours, self._had_lease = self._had_lease, holder.ours
            if was_ours and not holder.ours:
                self.powered = False
                self._forget_wishes()
                if self._fault and self._fault.startswith("command"):
                    self._fault = None  # refused for the lease: the lease says it now
                log.error("Spot: the lease is gone (%s holds it): the robot holds", holder.status().owner or "nobody")
        if not self.estop_link.registered and self.robot is not None:
            try:
                self.estop_link.register(self.robot.ensure_client(EstopClient.default_service_name), self._motors_on)
            except EstopNotRegistered as e:
                rate_log.warning("estop-join", "Spot: %s", e)


def _arm_limits() -> tuple[float, float]:
    """The arm's joint speed and acceleration limits, the smallest of ik/limits.toml's."""
    from ik.config import load

    cfg = load()
    return float(np.min(cfg.max_velocity)), float(np.min(cfg.max_acceleration))


def _state_from_proto(proto, previous: RobotState) -> RobotState:
    ks = proto.kinematic_state
    joints = {j.name: j for j in ks.joint_states}
    q = np.array([joints[n].position.value if n in joints else previous.arm_q[i] for i, n in enumerate(ARM_JOINTS)])
    dq = np.array([joints[n].velocity.value if n in joints else 0.0 for n in ARM_JOINTS])
    body = ks.transforms_snapshot.child_to_parent_edge_map.get("body")
    pose, height = previous.base_pose, previous.base_height
    if body is not None and body.parent_frame_name == "odom":
        t, r = body.parent_tform_child.position, body.parent_tform_child.rotation
        yaw = float(np.arctan2(2 * (r.w * r.z + r.x * r.y), 1 - 2 * (r.y * r.y + r.z * r.z)))
        pose, height = np.array([t.x, t.y, yaw]), float(t.z)
    v = ks.velocity_of_body_in_odom
    c, s = np.cos(pose[2]), np.sin(pose[2])
    body_v = np.array([c * v.linear.x + s * v.linear.y, -s * v.linear.x + c * v.linear.y, v.angular.z])
    opening = proto.manipulator_state.gripper_open_percentage / 100.0
    stamp = ks.acquisition_timestamp.seconds + ks.acquisition_timestamp.nanos * 1e-9
    return RobotState(stamp, pose, height, body_v, q, dq, float(np.clip(opening, 0.0, 1.0)))

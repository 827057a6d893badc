"""`teleop sim spot-api`: the MuJoCo Spot in its own process, behind the Spot API.

There is no Spot here and the SDK ships no simulator, so the simulated robot serves
the Spot gRPC services the robot backend uses (auth, directory, robot id, time sync,
lease, E-Stop, power, robot state, robot command), over TLS with a CA of its own, so
the unmodified SDK connects to it as to a robot. Behaviour follows Spot's: a command
without the current lease is refused, a velocity command stops at its end time, an
E-Stop endpoint that stops checking in cuts motion after its timeout (and power after
its cut-power timeout), a lease not retained goes stale, motors must be on to move.

It is not the server's alone, as a robot in the field is not: another client (a
handler's tablet) may hold the lease first and keep it, other E-Stop endpoints share the
configuration (a new configuration keeps the registrations of the endpoints it keeps;
a registration fills the slot its unique id names, or a free one of its role), a robot
command pre-empts a door behaviour in progress, and the robot's clock may be off the
client's (`clock_skew`): every end time and stamp is in robot time.
"""

from __future__ import annotations

import collections
import logging
import secrets
import threading
import time
from dataclasses import dataclass

import numpy as np

log = logging.getLogger(__name__)

ARM_JOINTS_SPOT = ("arm0.sh0", "arm0.sh1", "arm0.el0", "arm0.el1", "arm0.wr0", "arm0.wr1")
GRIPPER_JOINT_SPOT = "arm0.f1x"
GRIPPER_OPEN_RAD = 1.5708  # arm0.f1x when fully open (negative)
DOOR_REACH = 2.5  # m: a door further from the body than this is not one the robot stands at
DOOR_STALL_AFTER = 3.0  # s of a panel not moving, short of open: the door behaviour has stalled
DOOR_RAY_MISS = 1.0  # m: a search ray that ends further than this from any door finds none
LEASE_STALE_AFTER = 5.0  # s without a retain: another client may take over, commands stop
SUPERVISE_HZ = 100.0
ESTOP_MAX_ENDPOINTS = 6  # a configuration with more is refused
SERIAL = "sim-spot-0001"


@dataclass
class EstopState:
    """One registered E-Stop endpoint and its check-ins."""

    endpoint: object  # estop_pb2.EstopEndpoint
    last_check_in: float
    challenge: int
    level: int  # the level it last asked for


RESOURCES = ("mobility", "arm", "gripper")  # the body's parts a command may use


def command_resources(cmd) -> tuple[str, ...]:
    """The body's parts a RobotCommand uses: a full-body command all of them."""
    if not cmd.HasField("synchronized_command"):
        return RESOURCES
    sync = cmd.synchronized_command
    used = (sync.HasField("mobility_command"), sync.HasField("arm_command"), sync.HasField("gripper_command"))
    return tuple(r for r, u in zip(RESOURCES, used) if u)


def _ts(t: float):
    from google.protobuf.timestamp_pb2 import Timestamp

    out = Timestamp()
    out.FromNanoseconds(int(t * 1e9))
    return out


def _seconds(ts) -> float:
    return ts.seconds + ts.nanos * 1e-9


class SpotApiSim:
    """The robot's side of the Spot API over a SimRobot: leases, E-Stop, power, state,
    commands. Thread-safe: gRPC calls arrive on a pool, the supervisor runs at 100 Hz."""

    def __init__(self, robot, username: str, password: str, serial: str = SERIAL, clock_skew: float = 0.0):
        from bosdyn.api import estop_pb2

        self.robot = robot
        self.username, self.password = username, password
        self.serial = serial
        self.clock_offset = float(clock_skew)  # robot clock = this machine's + offset
        self.tokens: set[str] = set()
        self.lock = threading.RLock()
        self.clock_id = secrets.token_hex(4)
        # Lease: one "body" resource; each take or acquire a new sequence number.
        self.lease_epoch = secrets.token_hex(6)
        self.lease_seq = 0
        self.lease_owner: str | None = None
        self.lease_retained = 0.0
        self.lease_newest: dict = {}  # resource -> the newest lease a command on it came with
        # E-Stop: one configuration, its endpoints, the level in force.
        self.estop_config_id = "config-0"
        self.estop_config = estop_pb2.EstopConfig(unique_id=self.estop_config_id)
        self.estops: dict[str, EstopState] = {}
        self.stop_level = estop_pb2.ESTOP_LEVEL_NONE
        self.stopped_since: float | None = None
        self.motors_on = False
        self.standing = False
        self.command_ids = 0
        self.commands: dict[int, str] = {}  # id -> kind, for feedback
        self.trajectory: list[tuple[float, np.ndarray]] = []  # (robot time, arm q)
        self.arm_setpoint: np.ndarray | None = None  # where the trajectory under way has the arm now
        self.arm_received: collections.deque = collections.deque(maxlen=20000)  # wall times, for the benchmark
        self.door_commands: dict[int, str] = {}  # door command id -> door
        self.doors_active: set[int] = set()  # door commands not yet ended
        self.doors_overridden: set[int] = set()  # ended by another command
        self.door_motion: dict[int, tuple[float, float]] = {}  # id -> (angle, when it last moved)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._supervise, name="spot-api-supervisor", daemon=True)

    # -- lifecycle -------------------------------------------------------------------
    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)

    def now(self) -> float:
        """The robot's clock: what end times and stamps are read in."""
        return time.time() + self.clock_offset

    # -- the rules -------------------------------------------------------------------
    def lease_problem(self, lease) -> int | None:
        """The LeaseUseResult status that refuses this lease, or None when it is the current one."""
        from bosdyn.api import lease_pb2

        with self.lock:
            if self.lease_owner is None or self._lease_stale():
                return (
                    lease_pb2.LeaseUseResult.STATUS_REVOKED
                    if self.lease_owner
                    else lease_pb2.LeaseUseResult.STATUS_UNMANAGED
                )
            if lease.epoch != self.lease_epoch:
                return lease_pb2.LeaseUseResult.STATUS_WRONG_EPOCH
            if not lease.sequence or lease.sequence[0] < self.lease_seq:
                return lease_pb2.LeaseUseResult.STATUS_OLDER
            if lease.sequence[0] > self.lease_seq:
                return lease_pb2.LeaseUseResult.STATUS_INVALID_LEASE
            return None

    def lease_newest_problem(self, lease, resources: tuple[str, ...]):
        """(LeaseUseResult status, the newest lease seen) when `lease` is older than the
        newest a command on any of `resources` came with, as the robot refuses it (it runs
        the newest command for each resource); else None, and `lease` is the newest now."""
        from bosdyn.api import lease_pb2
        from bosdyn.client.lease import Lease

        attempt = Lease(lease)
        with self.lock:
            for r in resources:
                newest = self.lease_newest.get(r)
                if newest is None:
                    continue
                status = Lease.compare_result_to_lease_use_result_status(
                    attempt.compare(newest, ignore_resources=True), allow_super_leases=False
                )
                if status != lease_pb2.LeaseUseResult.STATUS_OK:
                    return status, newest.lease_proto
            for r in resources:
                self.lease_newest[r] = attempt
            return None

    def _lease_stale(self) -> bool:
        return time.time() - self.lease_retained > LEASE_STALE_AFTER

    def current_lease(self):
        from bosdyn.api import lease_pb2

        return lease_pb2.Lease(
            resource="body", epoch=self.lease_epoch, sequence=[self.lease_seq], client_names=[self.lease_owner or ""]
        )

    def estopped(self) -> bool:
        from bosdyn.api import estop_pb2

        return self.stop_level != estop_pb2.ESTOP_LEVEL_NONE

    def _halt(self) -> None:
        """Stop moving: the base stops, the arm holds where it is."""
        self.robot.stop_base()
        self.trajectory = []
        self.robot.command_arm(self.robot.state().arm_q)

    def refresh_stop_level(self, now: float) -> int:
        """The E-Stop system's level from its endpoints now (the caller holds the lock): at
        each check-in as well as on the supervisor's rounds, so that a stop released by a
        check-in is released for the power command that follows it, as on the robot."""
        from bosdyn.api import estop_pb2

        level = estop_pb2.ESTOP_LEVEL_NONE
        for e in self.estops.values():
            timeout = e.endpoint.timeout.seconds + e.endpoint.timeout.nanos * 1e-9
            missed = now - e.last_check_in > timeout
            # The most severe level wins: CUT (1) < SETTLE_THEN_CUT (2) < NONE (4).
            level = min(level, estop_pb2.ESTOP_LEVEL_SETTLE_THEN_CUT if missed else e.level)
        if level != self.stop_level:
            log.warning("E-Stop level %s", estop_pb2.EstopStopLevel.Name(level))
            self.stop_level = level
            self.stopped_since = now if level != estop_pb2.ESTOP_LEVEL_NONE else None
        if level == estop_pb2.ESTOP_LEVEL_CUT and self.motors_on:
            # CUT cuts the motors at once, as on the robot: even a check-in at CUT that the
            # next one releases (a fresh registration's first) has stopped the robot.
            log.warning("E-Stop CUT: motor power cut")
            self._halt()
            self.motors_on = self.standing = False
        return level

    def _supervise(self) -> None:
        from bosdyn.api import estop_pb2

        period = 1.0 / SUPERVISE_HZ
        while not self._stop.wait(period):
            now = time.time()
            with self.lock:
                level = self.refresh_stop_level(now)
                if self.estopped():
                    self._halt()
                    cut_after = 0.0 if level == estop_pb2.ESTOP_LEVEL_CUT else self._cut_power_timeout()
                    if self.motors_on and now - self.stopped_since >= cut_after:
                        log.warning("E-Stop: motor power cut")
                        self.motors_on = self.standing = False
                elif self.lease_owner is not None and self._lease_stale():
                    self.robot.stop_base()  # a lease not retained: comms lost, the robot stops
                self._follow_trajectory(self.now())

    def _cut_power_timeout(self) -> float:
        times = [
            e.endpoint.cut_power_timeout.seconds + e.endpoint.cut_power_timeout.nanos * 1e-9
            for e in self.estops.values()
        ]
        return max([t for t in times if t > 0] or [4.0])

    def _follow_trajectory(self, now: float) -> None:
        """The arm's joint trajectory, interpolated at the supervisor's rate."""
        traj = self.trajectory
        if not traj:
            return
        if now >= traj[-1][0]:
            self.robot.command_arm(traj[-1][1])
            self.trajectory = []
            return
        for (t0, q0), (t1, q1) in zip(traj, traj[1:]):
            if t0 <= now <= t1:
                a = (now - t0) / max(t1 - t0, 1e-6)
                self.arm_setpoint = q0 + a * (q1 - q0)
                self.robot.command_arm(self.arm_setpoint)
                return

    # -- the commands ----------------------------------------------------------------
    def command(self, cmd) -> tuple[int, str, int]:
        """A RobotCommand: (RobotCommandResponse status, message, command id)."""
        from bosdyn.api import robot_command_pb2 as rc

        with self.lock:
            self.command_ids += 1
            cid = self.command_ids
            self._preempt_doors()
            if cmd.HasField("full_body_command"):
                fb = cmd.full_body_command
                if fb.HasField("safe_power_off_request"):
                    self._halt()
                    self.motors_on = self.standing = False
                    self.commands[cid] = "power_off"
                    return rc.RobotCommandResponse.STATUS_OK, "", cid
                if fb.HasField("stop_request"):
                    self._halt()
                    self.commands[cid] = "stop"
                    return rc.RobotCommandResponse.STATUS_OK, "", cid
                return rc.RobotCommandResponse.STATUS_UNSUPPORTED, "only safe power off and stop", cid
            if not cmd.HasField("synchronized_command"):
                return rc.RobotCommandResponse.STATUS_INVALID_REQUEST, "no command", cid
            if not self.motors_on or self.estopped():
                return rc.RobotCommandResponse.STATUS_NOT_POWERED_ON, "motors are off", cid
            sync = cmd.synchronized_command
            kinds = []
            if sync.HasField("mobility_command"):
                status, msg = self._mobility(sync.mobility_command)
                if status != rc.RobotCommandResponse.STATUS_OK:
                    return status, msg, cid
                kinds.append(sync.mobility_command.WhichOneof("command"))
            if sync.HasField("arm_command"):
                status, msg = self._arm(sync.arm_command)
                if status != rc.RobotCommandResponse.STATUS_OK:
                    return status, msg, cid
                kinds.append("arm")
            if sync.HasField("gripper_command"):
                points = sync.gripper_command.claw_gripper_command.trajectory.points
                if points:  # the finger's angle: 0 closed .. -pi/2 fully open
                    self.robot.command_gripper(float(np.clip(-points[-1].point / GRIPPER_OPEN_RAD, 0.0, 1.0)))
                kinds.append("gripper")
            self.commands[cid] = ",".join(kinds)
            if len(self.commands) > 1000:
                self.commands.pop(next(iter(self.commands)))
            return rc.RobotCommandResponse.STATUS_OK, "", cid

    def _preempt_doors(self) -> None:
        """A new robot command ends a door behaviour in progress, as on the robot: the
        panel stays where it is and the door's feedback says it was overridden."""
        for cid in list(self.doors_active):
            door = self.door_commands[cid]
            self.robot.set_door(door, self.robot.door_angle(door))
            self.doors_active.discard(cid)
            self.doors_overridden.add(cid)
            log.warning("door command %d (%s) pre-empted by a robot command", cid, door)

    def open_door(self, door_command) -> tuple[int, str, int]:
        """An OpenDoor request (its lease already checked): (status, message, command id).
        The sim takes the auto-grasp form: the search ray, in the odom frame (the sim's
        world), ends at the door's opening; the robot must stand at it."""
        from bosdyn.api.spot import door_pb2

        from sim.lab import DOOR_OPEN_ANGLE

        r = door_pb2.OpenDoorCommandResponse
        with self.lock:
            if not self.motors_on or self.estopped():
                return r.STATUS_ROBOT_COMMAND_ERROR, "motors are off", 0
            if door_command.WhichOneof("command") != "auto_grasp_command":
                return r.STATUS_ROBOT_COMMAND_ERROR, "this robot takes the auto-grasp door command only", 0
            grasp = door_command.auto_grasp_command
            if grasp.frame_name not in ("odom", "vision"):
                return r.STATUS_ROBOT_COMMAND_ERROR, f"unknown frame {grasp.frame_name!r}", 0
            end = np.array([grasp.search_ray_end_in_frame.x, grasp.search_ray_end_in_frame.y])
            body = self.robot.state().base_pose[:2]
            best, miss = None, DOOR_RAY_MISS
            for door in DOOR_OPEN_ANGLE:
                centre = self.robot.door_centre(door)[:2]
                if np.linalg.norm(centre - end) < miss and np.linalg.norm(centre - body) < DOOR_REACH:
                    best, miss = door, float(np.linalg.norm(centre - end))
            if best is None:
                return r.STATUS_DOOR_PLANE_NOT_DETECTED, "no door where the search ray ends, within reach", 0
            self._preempt_doors()
            self.robot.stop_base()
            self.robot.open_door(best)
            self.command_ids += 1
            self.door_commands[self.command_ids] = best
            self.doors_active.add(self.command_ids)
            log.info("opening %s (door command %d)", best, self.command_ids)
            return r.STATUS_OK, "", self.command_ids

    def door_feedback(self, command_id: int) -> tuple[int, int]:
        """(DoorCommand.Feedback status, RobotCommandFeedbackStatus): completed once the
        panel has swung most of the way; overridden once another command came."""
        from bosdyn.api import basic_command_pb2
        from bosdyn.api.spot import door_pb2

        from sim.lab import DOOR_OPEN_ANGLE

        f, c = door_pb2.DoorCommand.Feedback, basic_command_pb2.RobotCommandFeedbackStatus
        door = self.door_commands.get(command_id)
        if door is None:
            return f.STATUS_UNKNOWN, c.STATUS_UNKNOWN
        if command_id in self.doors_overridden:
            return f.STATUS_UNKNOWN, c.STATUS_COMMAND_OVERRIDDEN
        return self._door_status(command_id, door, DOOR_OPEN_ANGLE[door]), c.STATUS_PROCESSING

    def _door_status(self, command_id: int, door: str, open_angle: float) -> int:
        from bosdyn.api.spot import door_pb2

        f = door_pb2.DoorCommand.Feedback
        if self.estopped() or not self.motors_on:
            self.doors_active.discard(command_id)
            return f.STATUS_STALLED
        angle, now = self.robot.door_angle(door), time.time()
        if abs(angle) > 0.8 * abs(open_angle):
            self.doors_active.discard(command_id)
            return f.STATUS_COMPLETED
        last, moved_at = self.door_motion.get(command_id, (angle, now))
        if abs(angle - last) > 0.01:
            last, moved_at = angle, now
        self.door_motion[command_id] = (last, moved_at)
        # A panel that has stopped short (something in its way: the robot itself, if it
        # stands in the swing) is a stalled door behaviour, as on the robot.
        if now - moved_at > DOOR_STALL_AFTER:
            self.doors_active.discard(command_id)
            return f.STATUS_STALLED
        return f.STATUS_IN_PROGRESS

    def _mobility(self, m) -> tuple[int, str]:
        from bosdyn.api import robot_command_pb2 as rc

        kind = m.WhichOneof("command")
        if kind == "stand_request":
            self.standing = True
        elif kind == "sit_request":
            self.robot.stop_base()
            self.standing = False
        elif kind == "se2_velocity_request":
            if not self.standing:
                return rc.RobotCommandResponse.STATUS_INVALID_REQUEST, "stand first"
            req = m.se2_velocity_request
            end = _seconds(req.end_time)
            remaining = end - self.now()
            if remaining <= 0:
                return rc.RobotCommandResponse.STATUS_EXPIRED, "the command's end time has passed"
            v = req.velocity
            self.robot.command_base(v.linear.x, v.linear.y, v.angular, timeout=min(remaining, 5.0))
        elif kind == "stop_request":
            self.robot.stop_base()
        else:
            return rc.RobotCommandResponse.STATUS_UNSUPPORTED, f"mobility {kind} is not simulated"
        return rc.RobotCommandResponse.STATUS_OK, ""

    def _arm(self, a) -> tuple[int, str]:
        from bosdyn.api import robot_command_pb2 as rc

        kind = a.WhichOneof("command")
        if kind == "arm_joint_move_command":
            traj = a.arm_joint_move_command.trajectory
            if not traj.points:
                return rc.RobotCommandResponse.STATUS_INVALID_REQUEST, "a trajectory needs points"
            ref = _seconds(traj.reference_time) if traj.HasField("reference_time") else self.now()
            points = []
            for p in traj.points:
                q = np.array(
                    [
                        p.position.sh0.value,
                        p.position.sh1.value,
                        p.position.el0.value,
                        p.position.el1.value,
                        p.position.wr0.value,
                        p.position.wr1.value,
                    ]
                )
                if not np.all(np.isfinite(q)):
                    return rc.RobotCommandResponse.STATUS_INVALID_REQUEST, "joint positions must be finite"
                points.append((ref + _seconds(p.time_since_reference), q))
            now = self.now()
            self.arm_received.append(time.time())
            # A trajectory that replaces one under way starts where that one's setpoint is, as
            # the robot's own controller blends: from the measured arm (behind its setpoint
            # while moving) every replacement would set the arm back.
            moving = bool(self.trajectory) and self.arm_setpoint is not None
            start = (now, self.arm_setpoint.copy() if moving else self.robot.state().arm_q)
            self.trajectory = [start] + [pt for pt in points if pt[0] > now] or [points[-1]]
        elif kind == "stop_request":
            self.trajectory = []
            self.robot.command_arm(self.robot.state().arm_q)
        else:
            return rc.RobotCommandResponse.STATUS_UNSUPPORTED, f"arm {kind} is not simulated"
        return rc.RobotCommandResponse.STATUS_OK, ""

    def robot_state(self):
        from bosdyn.api import estop_pb2, robot_state_pb2

        st = self.robot.state()
        out = robot_state_pb2.RobotState()
        out.power_state.motor_power_state = (
            robot_state_pb2.PowerState.STATE_ON if self.motors_on else robot_state_pb2.PowerState.STATE_OFF
        )
        out.power_state.timestamp.CopyFrom(_ts(self.now()))
        ks = out.kinematic_state
        ks.acquisition_timestamp.CopyFrom(_ts(self.now()))
        for name, q, dq in zip(ARM_JOINTS_SPOT, st.arm_q, st.arm_dq):
            j = ks.joint_states.add(name=name)
            j.position.value, j.velocity.value = float(q), float(dq)
        g = ks.joint_states.add(name=GRIPPER_JOINT_SPOT)
        g.position.value = -GRIPPER_OPEN_RAD * float(st.gripper_opening)
        x, y, yaw = st.base_pose
        c, s = np.cos(yaw), np.sin(yaw)
        vx, vy, wz = st.base_velocity
        ks.velocity_of_body_in_odom.linear.x = float(c * vx - s * vy)
        ks.velocity_of_body_in_odom.linear.y = float(s * vx + c * vy)
        ks.velocity_of_body_in_odom.angular.z = float(wz)
        snap = ks.transforms_snapshot
        edge = snap.child_to_parent_edge_map["body"]
        edge.parent_frame_name = "odom"
        edge.parent_tform_child.position.x, edge.parent_tform_child.position.y = float(x), float(y)
        edge.parent_tform_child.position.z = float(st.base_height)
        edge.parent_tform_child.rotation.w = float(np.cos(yaw / 2))
        edge.parent_tform_child.rotation.z = float(np.sin(yaw / 2))
        snap.child_to_parent_edge_map["odom"].parent_frame_name = ""
        out.manipulator_state.gripper_open_percentage = 100.0 * float(st.gripper_opening)
        for e in self.estops.values():
            es = out.estop_states.add(name=e.endpoint.name)
            es.type = robot_state_pb2.EStopState.TYPE_SOFTWARE
            es.state = (
                robot_state_pb2.EStopState.STATE_NOT_ESTOPPED
                if e.level == estop_pb2.ESTOP_LEVEL_NONE
                else robot_state_pb2.EStopState.STATE_ESTOPPED
            )
        return out

    # -- the E-Stop configuration, shared with the robot's other users ----------------
    def set_estop_config(self, request) -> int:
        """SetEstopConfig (the caller holds the lock): a SetEstopConfigResponse status. The
        endpoints the new configuration keeps (same unique id and name) stay registered,
        so a client that adds its own slot leaves the others' stops working."""
        from bosdyn.api import estop_pb2

        s = estop_pb2.SetEstopConfigResponse
        if request.target_config_id != self.estop_config.unique_id:
            return s.STATUS_INVALID_ID
        if self.motors_on:
            return s.STATUS_MOTORS_ON
        if len(request.config.endpoints) > ESTOP_MAX_ENDPOINTS:
            raise ValueError(f"an E-Stop configuration holds at most {ESTOP_MAX_ENDPOINTS} endpoints")
        config = estop_pb2.EstopConfig()
        config.CopyFrom(request.config)
        config.unique_id = f"config-{secrets.token_hex(4)}"
        kept = {}
        for e in config.endpoints:
            e.unique_id = e.unique_id or secrets.token_hex(8)
            old = self.estops.get(e.unique_id)
            if old is not None and old.endpoint.name == e.name:
                kept[e.unique_id] = old
        dropped = [e.endpoint.name for uid, e in self.estops.items() if uid not in kept]
        if dropped:
            log.warning("E-Stop configuration replaced: %s no longer registered", ", ".join(dropped))
        self.estop_config, self.estops = config, kept
        return s.STATUS_SUCCESS

    def register_estop(self, request):
        """RegisterEstopEndpoint (the caller holds the lock): (status, the endpoint as
        registered). The slot is the one a unique id names (the target's or the new
        endpoint's), else a slot of the target's role that nobody has registered in."""
        from bosdyn.api import estop_pb2

        r = estop_pb2.RegisterEstopEndpointResponse
        if request.target_config_id != self.estop_config.unique_id:
            return r.STATUS_CONFIG_MISMATCH, None
        want, ids = request.target_endpoint, {request.target_endpoint.unique_id, request.new_endpoint.unique_id} - {""}
        slots = self.estop_config.endpoints
        slot = next((e for e in slots if e.unique_id in ids), None)
        if slot is None and not ids:
            slot = next((e for e in slots if e.role == want.role and e.unique_id not in self.estops), None)
        if slot is None:
            return r.STATUS_ENDPOINT_MISMATCH, None
        new = estop_pb2.EstopEndpoint()
        new.CopyFrom(request.new_endpoint)
        new.unique_id = slot.unique_id
        slot.CopyFrom(new)
        self.estops[new.unique_id] = EstopState(new, time.time(), secrets.randbits(63), estop_pb2.ESTOP_LEVEL_CUT)
        self.refresh_stop_level(time.time())  # a new endpoint starts at CUT, at once
        log.info("E-Stop endpoint %s registered", new.name)
        return r.STATUS_SUCCESS, new

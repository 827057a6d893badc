"""`teleop sim spot-api`: the MuJoCo Spot in its own process, behind the Spot API.

There is no Spot here and the SDK ships no simulator, so the simulated robot serves
the Spot gRPC services the robot backend uses (auth, directory, robot id, time sync,
lease, E-Stop, power, robot state, robot command), over TLS with a CA of its own, so
the unmodified SDK connects to it as to a robot. Behaviour follows Spot's: a command
without the current lease is refused, a velocity command stops at its end time, an
E-Stop endpoint that stops checking in cuts motion after its timeout (and power after
its cut-power timeout), a lease not retained goes stale, motors must be on to move.
"""

from __future__ import annotations

import collections
import datetime
import ipaddress
import logging
import secrets
import threading
import time
from concurrent import futures
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.private_files import write_private

log = logging.getLogger(__name__)

#: The names the SDK checks on its TLS channels: the fixed authorities, and ours for the rest.
AUTHORITIES = ("auth.spot.robot", "api.spot.robot", "id.spot.robot")
API_AUTHORITY = "api.spot.robot"
SERVICES = {  # name -> type, as the Directory lists them
    "auth": "bosdyn.api.AuthService",
    "directory": "bosdyn.api.DirectoryService",
    "robot-id": "bosdyn.api.RobotIdService",
    "time-sync": "bosdyn.api.TimeSyncService",
    "lease": "bosdyn.api.LeaseService",
    "estop": "bosdyn.api.EstopService",
    "power": "bosdyn.api.PowerService",
    "robot-state": "bosdyn.api.RobotStateService",
    "robot-command": "bosdyn.api.RobotCommandService",
    "door": "bosdyn.api.spot.DoorService",
}
ARM_JOINTS_SPOT = ("arm0.sh0", "arm0.sh1", "arm0.el0", "arm0.el1", "arm0.wr0", "arm0.wr1")
GRIPPER_JOINT_SPOT = "arm0.f1x"
GRIPPER_OPEN_RAD = 1.5708  # arm0.f1x when fully open (negative)
DOOR_REACH = 2.5  # m: a door further from the body than this is not one the robot stands at
DOOR_STALL_AFTER = 3.0  # s of a panel not moving, short of open: the door behaviour has stalled
DOOR_RAY_MISS = 1.0  # m: a search ray that ends further than this from any door finds none
LEASE_STALE_AFTER = 5.0  # s without a retain: another client may take over, commands stop
SUPERVISE_HZ = 100.0


def make_tls(folder: Path) -> tuple[Path, Path, Path]:
    """A CA and a server certificate for the Spot authorities (made once, kept): (ca, cert, key)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    folder = Path(folder)
    ca_path, cert_path, key_path = folder / "ca.pem", folder / "server.pem", folder / "server.key"
    if ca_path.exists() and cert_path.exists() and key_path.exists():
        return ca_path, cert_path, key_path
    folder.mkdir(parents=True, exist_ok=True, mode=0o700)
    now = datetime.datetime.now(datetime.UTC)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "teleop sim spot-api CA")])
    ca = (
        x509.CertificateBuilder()
        .subject_name(ca_name)
        .issuer_name(ca_name)
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=3650))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .sign(ca_key, hashes.SHA256())
    )
    key = ec.generate_private_key(ec.SECP256R1())
    names = [x509.DNSName(n) for n in (*AUTHORITIES, "*.spot.robot", "localhost")]
    names.append(x509.IPAddress(ipaddress.ip_address("127.0.0.1")))
    cert = (
        x509.CertificateBuilder()
        .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, API_AUTHORITY)]))
        .issuer_name(ca_name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=3650))
        .add_extension(x509.SubjectAlternativeName(names), critical=False)
        .sign(ca_key, hashes.SHA256())
    )
    pem = serialization.Encoding.PEM
    ca_path.write_bytes(ca.public_bytes(pem))
    cert_path.write_bytes(cert.public_bytes(pem))
    write_private(key_path, key.private_bytes(pem, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()))
    return ca_path, cert_path, key_path


@dataclass
class EstopState:
    """One registered E-Stop endpoint and its check-ins."""

    endpoint: object  # estop_pb2.EstopEndpoint
    last_check_in: float
    challenge: int
    level: int  # the level it last asked for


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

    def __init__(self, robot, username: str, password: str):
        from bosdyn.api import estop_pb2

        self.robot = robot
        self.username, self.password = username, password
        self.tokens: set[str] = set()
        self.lock = threading.RLock()
        self.clock_id = secrets.token_hex(4)
        # Lease: one "body" resource; each take or acquire a new sequence number.
        self.lease_epoch = secrets.token_hex(6)
        self.lease_seq = 0
        self.lease_owner: str | None = None
        self.lease_retained = 0.0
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
        self.arm_received: collections.deque = collections.deque(maxlen=20000)  # wall times, for the benchmark
        self.door_commands: dict[int, str] = {}  # door command id -> door
        self.door_motion: dict[int, tuple[float, float]] = {}  # id -> (angle, when it last moved)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._supervise, name="spot-api-supervisor", daemon=True)

    # -- lifecycle -------------------------------------------------------------------
    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)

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
                self._follow_trajectory(now)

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
                self.robot.command_arm(q0 + a * (q1 - q0))
                return

    # -- the commands ----------------------------------------------------------------
    def command(self, cmd) -> tuple[int, str, int]:
        """A RobotCommand: (RobotCommandResponse status, message, command id)."""
        from bosdyn.api import robot_command_pb2 as rc

        with self.lock:
            self.command_ids += 1
            cid = self.command_ids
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
            self.robot.stop_base()
            self.robot.open_door(best)
            self.command_ids += 1
            self.door_commands[self.command_ids] = best
            log.info("opening %s (door command %d)", best, self.command_ids)
            return r.STATUS_OK, "", self.command_ids

    def door_feedback(self, command_id: int) -> int:
        """DoorCommand.Feedback status: completed once the panel has swung most of the way."""
        from bosdyn.api.spot import door_pb2

        from sim.lab import DOOR_OPEN_ANGLE

        f = door_pb2.DoorCommand.Feedback
        door = self.door_commands.get(command_id)
        if door is None:
            return f.STATUS_UNKNOWN
        if self.estopped() or not self.motors_on:
            return f.STATUS_STALLED
        angle, now = self.robot.door_angle(door), time.time()
        if abs(angle) > 0.8 * abs(DOOR_OPEN_ANGLE[door]):
            return f.STATUS_COMPLETED
        last, moved_at = self.door_motion.get(command_id, (angle, now))
        if abs(angle - last) > 0.01:
            last, moved_at = angle, now
        self.door_motion[command_id] = (last, moved_at)
        # A panel that has stopped short (something in its way: the robot itself, if it
        # stands in the swing) is a stalled door behaviour, as on the robot.
        return f.STATUS_STALLED if now - moved_at > DOOR_STALL_AFTER else f.STATUS_IN_PROGRESS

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
            remaining = end - time.time()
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
            ref = _seconds(traj.reference_time) if traj.HasField("reference_time") else time.time()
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
            now = time.time()
            self.arm_received.append(now)
            start = (now, self.robot.state().arm_q)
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
        out.power_state.timestamp.CopyFrom(_ts(time.time()))
        ks = out.kinematic_state
        ks.acquisition_timestamp.CopyFrom(_ts(time.time()))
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


def _respond(response, request, context=None):
    """Every response carries the request's header, its times and CODE_OK."""
    from bosdyn.api import header_pb2

    now = _ts(time.time())
    h = response.header
    h.request_header.CopyFrom(request.header)
    h.request_received_timestamp.CopyFrom(now)
    h.response_timestamp.CopyFrom(now)
    h.error.code = header_pb2.CommonError.CODE_OK
    return response


def _authorised(sim: SpotApiSim, context) -> None:
    """Calls other than auth and robot id need a token the auth service gave out."""
    import grpc

    meta = dict(context.invocation_metadata())
    token = meta.get("authorization", "").removeprefix("Bearer ").strip()
    if token not in sim.tokens:
        context.abort(grpc.StatusCode.UNAUTHENTICATED, "a valid token is required")


def build_server(sim: SpotApiSim, port: int, tls_folder: Path, host: str = "127.0.0.1"):
    """A grpc server with every simulated service, listening with TLS on host:port."""
    import grpc
    from bosdyn.api import (
        auth_pb2,
        auth_service_pb2_grpc,
        directory_pb2,
        directory_service_pb2_grpc,
        estop_pb2,
        estop_service_pb2_grpc,
        lease_pb2,
        lease_service_pb2_grpc,
        power_pb2,
        power_service_pb2_grpc,
        robot_command_pb2,
        robot_command_service_pb2_grpc,
        robot_id_pb2,
        robot_id_service_pb2_grpc,
        robot_state_pb2,
        robot_state_service_pb2_grpc,
        time_sync_pb2,
        time_sync_service_pb2_grpc,
    )

    class Auth(auth_service_pb2_grpc.AuthServiceServicer):
        def GetAuthToken(self, request, context):
            out = auth_pb2.GetAuthTokenResponse()
            if request.token and request.token in sim.tokens:
                out.status, out.token = auth_pb2.GetAuthTokenResponse.STATUS_OK, request.token
            elif request.username == sim.username and request.password == sim.password:
                token = secrets.token_urlsafe(24)
                sim.tokens.add(token)
                out.status, out.token = auth_pb2.GetAuthTokenResponse.STATUS_OK, token
            else:
                out.status = auth_pb2.GetAuthTokenResponse.STATUS_INVALID_LOGIN
            return _respond(out, request)

    def entries():
        return [
            directory_pb2.ServiceEntry(name=n, type=t, authority=API_AUTHORITY, user_token_required=True)
            for n, t in SERVICES.items()
        ]

    class Directory(directory_service_pb2_grpc.DirectoryServiceServicer):
        def ListServiceEntries(self, request, context):
            _authorised(sim, context)
            return _respond(directory_pb2.ListServiceEntriesResponse(service_entries=entries()), request)

        def GetServiceEntry(self, request, context):
            _authorised(sim, context)
            out = directory_pb2.GetServiceEntryResponse()
            match = [e for e in entries() if e.name == request.service_name]
            if match:
                out.status = directory_pb2.GetServiceEntryResponse.STATUS_OK
                out.service_entry.CopyFrom(match[0])
            else:
                out.status = directory_pb2.GetServiceEntryResponse.STATUS_NONEXISTENT_SERVICE
            return _respond(out, request)

    class RobotId(robot_id_service_pb2_grpc.RobotIdServiceServicer):
        def GetRobotId(self, request, context):
            out = robot_id_pb2.RobotIdResponse()
            rid = out.robot_id
            rid.serial_number, rid.species, rid.nickname = "sim-spot-0001", "spot", "sim-spot"
            rid.version.major_version, rid.version.minor_version = 5, 2
            return _respond(out, request)

    class TimeSync(time_sync_service_pb2_grpc.TimeSyncServiceServicer):
        def TimeSyncUpdate(self, request, context):
            _authorised(sim, context)
            out = time_sync_pb2.TimeSyncUpdateResponse(clock_identifier=sim.clock_id)
            out.state.status = time_sync_pb2.TimeSyncState.STATUS_OK
            out.state.best_estimate.round_trip_time.FromNanoseconds(200_000)
            out.state.best_estimate.clock_skew.FromNanoseconds(0)  # one machine, one clock
            out.state.measurement_time.CopyFrom(_ts(time.time()))
            out.previous_estimate.CopyFrom(out.state.best_estimate)
            return _respond(out, request)

    class Lease(lease_service_pb2_grpc.LeaseServiceServicer):
        def _grant(self, request, out):
            sim.lease_seq += 1
            sim.lease_owner = request.header.client_name or "client"
            sim.lease_retained = time.time()
            out.status = type(out).STATUS_OK
            out.lease.CopyFrom(sim.current_lease())
            out.lease_owner.client_name = sim.lease_owner
            log.info("lease %d to %s", sim.lease_seq, sim.lease_owner)

        def AcquireLease(self, request, context):
            _authorised(sim, context)
            out = lease_pb2.AcquireLeaseResponse()
            with sim.lock:
                if request.resource != "body":
                    out.status = lease_pb2.AcquireLeaseResponse.STATUS_INVALID_RESOURCE
                elif sim.lease_owner is not None and not sim._lease_stale():
                    out.status = lease_pb2.AcquireLeaseResponse.STATUS_RESOURCE_ALREADY_CLAIMED
                    out.lease_owner.client_name = sim.lease_owner
                else:
                    self._grant(request, out)
            return _respond(out, request)

        def TakeLease(self, request, context):
            _authorised(sim, context)
            out = lease_pb2.TakeLeaseResponse()
            with sim.lock:
                if request.resource != "body":
                    out.status = lease_pb2.TakeLeaseResponse.STATUS_INVALID_RESOURCE
                else:
                    self._grant(request, out)
            return _respond(out, request)

        def ReturnLease(self, request, context):
            _authorised(sim, context)
            out = lease_pb2.ReturnLeaseResponse()
            with sim.lock:
                if sim.lease_problem(request.lease) is None:
                    sim.lease_owner = None
                    out.status = lease_pb2.ReturnLeaseResponse.STATUS_OK
                else:
                    out.status = lease_pb2.ReturnLeaseResponse.STATUS_NOT_ACTIVE_LEASE
            return _respond(out, request)

        def RetainLease(self, request, context):
            _authorised(sim, context)
            out = lease_pb2.RetainLeaseResponse()
            with sim.lock:
                problem = sim.lease_problem(request.lease)
                out.lease_use_result.status = problem or lease_pb2.LeaseUseResult.STATUS_OK
                if problem is None:
                    sim.lease_retained = time.time()
                out.lease_use_result.attempted_lease.CopyFrom(request.lease)
                out.lease_use_result.latest_known_lease.CopyFrom(sim.current_lease())
            return _respond(out, request)

        def ListLeases(self, request, context):
            _authorised(sim, context)
            out = lease_pb2.ListLeasesResponse()
            with sim.lock:
                r = out.resources.add(resource="body")
                if sim.lease_owner is not None:
                    r.lease.CopyFrom(sim.current_lease())
                    r.lease_owner.client_name = sim.lease_owner
                    r.is_stale = sim._lease_stale()
            return _respond(out, request)

    def lease_result(out, lease):
        problem = sim.lease_problem(lease)
        out.lease_use_result.status = problem or lease_pb2.LeaseUseResult.STATUS_OK
        out.lease_use_result.attempted_lease.CopyFrom(lease)
        out.lease_use_result.latest_known_lease.CopyFrom(sim.current_lease())
        return problem is None

    class Estop(estop_service_pb2_grpc.EstopServiceServicer):
        def GetEstopConfig(self, request, context):
            _authorised(sim, context)
            out = estop_pb2.GetEstopConfigResponse()
            out.request.CopyFrom(request)
            with sim.lock:
                out.active_config.CopyFrom(sim.estop_config)
            return _respond(out, request)

        def SetEstopConfig(self, request, context):
            _authorised(sim, context)
            out = estop_pb2.SetEstopConfigResponse()
            out.request.CopyFrom(request)
            with sim.lock:
                if request.target_config_id != sim.estop_config.unique_id:
                    out.status = estop_pb2.SetEstopConfigResponse.STATUS_INVALID_ID
                elif sim.motors_on:
                    out.status = estop_pb2.SetEstopConfigResponse.STATUS_MOTORS_ON
                else:
                    config = estop_pb2.EstopConfig()
                    config.CopyFrom(request.config)
                    config.unique_id = f"config-{secrets.token_hex(4)}"
                    for e in config.endpoints:
                        e.unique_id = e.unique_id or secrets.token_hex(8)
                    sim.estop_config, sim.estops = config, {}
                    out.status = estop_pb2.SetEstopConfigResponse.STATUS_SUCCESS
                out.active_config.CopyFrom(sim.estop_config)
            return _respond(out, request)

        def RegisterEstopEndpoint(self, request, context):
            _authorised(sim, context)
            out = estop_pb2.RegisterEstopEndpointResponse()
            out.request.CopyFrom(request)
            with sim.lock:
                if request.target_config_id != sim.estop_config.unique_id:
                    out.status = estop_pb2.RegisterEstopEndpointResponse.STATUS_CONFIG_MISMATCH
                    return _respond(out, request)
                want = request.target_endpoint
                slot = next(  # the slot named by its id, or else by its role (how the SDK asks)
                    (
                        e
                        for e in sim.estop_config.endpoints
                        if (want.unique_id and e.unique_id == want.unique_id)
                        or (not want.unique_id and e.role == want.role)
                    ),
                    None,
                )
                if slot is None:
                    out.status = estop_pb2.RegisterEstopEndpointResponse.STATUS_ENDPOINT_MISMATCH
                    return _respond(out, request)
                new = estop_pb2.EstopEndpoint()
                new.CopyFrom(request.new_endpoint)
                new.unique_id = slot.unique_id
                slot.CopyFrom(new)
                sim.estops[new.unique_id] = EstopState(
                    new, time.time(), secrets.randbits(63), estop_pb2.ESTOP_LEVEL_CUT
                )
                out.new_endpoint.CopyFrom(new)
                out.status = estop_pb2.RegisterEstopEndpointResponse.STATUS_SUCCESS
            return _respond(out, request)

        def DeregisterEstopEndpoint(self, request, context):
            _authorised(sim, context)
            out = estop_pb2.DeregisterEstopEndpointResponse()
            out.request.CopyFrom(request)
            with sim.lock:
                sim.estops.pop(request.target_endpoint.unique_id, None)
                out.status = estop_pb2.DeregisterEstopEndpointResponse.STATUS_SUCCESS
            return _respond(out, request)

        def GetEstopSystemStatus(self, request, context):
            _authorised(sim, context)
            out = estop_pb2.GetEstopSystemStatusResponse()
            with sim.lock:
                out.status.stop_level = sim.stop_level
                for e in sim.estops.values():
                    s = out.status.endpoints.add(stop_level=e.level)
                    s.endpoint.CopyFrom(e.endpoint)
            return _respond(out, request)

        def EstopCheckIn(self, request, context):
            _authorised(sim, context)
            out = estop_pb2.EstopCheckInResponse()
            out.request.CopyFrom(request)
            with sim.lock:
                e = sim.estops.get(request.endpoint.unique_id)
                if e is None:
                    out.status = estop_pb2.EstopCheckInResponse.STATUS_ENDPOINT_UNKNOWN
                    return _respond(out, request)
                from bosdyn.client.estop import response_from_challenge

                correct = request.challenge == e.challenge and request.response == response_from_challenge(e.challenge)
                if correct:
                    e.level, e.last_check_in = request.stop_level, time.time()
                    sim.refresh_stop_level(e.last_check_in)
                    out.status = estop_pb2.EstopCheckInResponse.STATUS_OK
                else:
                    out.status = estop_pb2.EstopCheckInResponse.STATUS_INCORRECT_CHALLENGE_RESPONSE
                e.challenge = secrets.randbits(63)
                out.challenge = e.challenge
            return _respond(out, request)

    class Power(power_service_pb2_grpc.PowerServiceServicer):
        def PowerCommand(self, request, context):
            _authorised(sim, context)
            out = power_pb2.PowerCommandResponse()
            with sim.lock:
                if not lease_result(out, request.lease):
                    out.status = power_pb2.STATUS_UNKNOWN
                elif request.request in (
                    power_pb2.PowerCommandRequest.REQUEST_ON_MOTORS,
                    power_pb2.PowerCommandRequest.REQUEST_ON,
                ):
                    if sim.estopped():
                        out.status = power_pb2.STATUS_ESTOPPED
                    else:
                        sim.motors_on = True
                        out.status = power_pb2.STATUS_SUCCESS
                else:
                    sim._halt()
                    sim.motors_on = sim.standing = False
                    out.status = power_pb2.STATUS_SUCCESS
                sim.command_ids += 1
                out.power_command_id = sim.command_ids
            return _respond(out, request)

        def PowerCommandFeedback(self, request, context):
            _authorised(sim, context)
            out = power_pb2.PowerCommandFeedbackResponse(status=power_pb2.STATUS_SUCCESS)
            return _respond(out, request)

    class RobotState(robot_state_service_pb2_grpc.RobotStateServiceServicer):
        def GetRobotState(self, request, context):
            _authorised(sim, context)
            out = robot_state_pb2.RobotStateResponse()
            with sim.lock:
                out.robot_state.CopyFrom(sim.robot_state())
            return _respond(out, request)

    class RobotCommand(robot_command_service_pb2_grpc.RobotCommandServiceServicer):
        def RobotCommand(self, request, context):
            _authorised(sim, context)
            out = robot_command_pb2.RobotCommandResponse()
            with sim.lock:
                if not lease_result(out, request.lease):
                    out.status = robot_command_pb2.RobotCommandResponse.STATUS_UNKNOWN
                    return _respond(out, request)
                out.status, out.message, out.robot_command_id = sim.command(request.command)
            return _respond(out, request)

        def RobotCommandFeedback(self, request, context):
            _authorised(sim, context)
            from bosdyn.api import basic_command_pb2

            out = robot_command_pb2.RobotCommandFeedbackResponse()
            with sim.lock:
                kind = sim.commands.get(request.robot_command_id, "")
                sync = out.feedback.synchronized_feedback
                if "stand_request" in kind:
                    sync.mobility_command_feedback.stand_feedback.status = (
                        basic_command_pb2.StandCommand.Feedback.STATUS_IS_STANDING
                        if sim.standing
                        else basic_command_pb2.StandCommand.Feedback.STATUS_IN_PROGRESS
                    )
                    sync.mobility_command_feedback.status = (
                        basic_command_pb2.RobotCommandFeedbackStatus.STATUS_PROCESSING
                    )
                if "sit_request" in kind:
                    sync.mobility_command_feedback.sit_feedback.status = (
                        basic_command_pb2.SitCommand.Feedback.STATUS_IS_SITTING
                    )
                    sync.mobility_command_feedback.status = (
                        basic_command_pb2.RobotCommandFeedbackStatus.STATUS_PROCESSING
                    )
            return _respond(out, request)

        def ClearBehaviorFault(self, request, context):
            _authorised(sim, context)
            out = robot_command_pb2.ClearBehaviorFaultResponse(
                status=robot_command_pb2.ClearBehaviorFaultResponse.STATUS_CLEARED
            )
            return _respond(out, request)

    from bosdyn.api import basic_command_pb2
    from bosdyn.api.spot import door_pb2, door_service_pb2_grpc

    class Door(door_service_pb2_grpc.DoorServiceServicer):
        def OpenDoor(self, request, context):
            _authorised(sim, context)
            out = door_pb2.OpenDoorCommandResponse()
            with sim.lock:
                if not lease_result(out, request.lease):
                    out.status = door_pb2.OpenDoorCommandResponse.STATUS_UNKNOWN
                    return _respond(out, request)
                out.status, out.message, out.door_command_id = sim.open_door(request.door_command)
            return _respond(out, request)

        def OpenDoorFeedback(self, request, context):
            _authorised(sim, context)
            out = door_pb2.OpenDoorFeedbackResponse()
            with sim.lock:
                out.feedback.status = sim.door_feedback(request.door_command_id)
            out.status = basic_command_pb2.RobotCommandFeedbackStatus.STATUS_PROCESSING
            return _respond(out, request)

    ca, cert, key = make_tls(tls_folder)
    server = grpc.server(futures.ThreadPoolExecutor(max_workers=16))
    for servicer, add in (
        (Auth(), auth_service_pb2_grpc.add_AuthServiceServicer_to_server),
        (Directory(), directory_service_pb2_grpc.add_DirectoryServiceServicer_to_server),
        (RobotId(), robot_id_service_pb2_grpc.add_RobotIdServiceServicer_to_server),
        (TimeSync(), time_sync_service_pb2_grpc.add_TimeSyncServiceServicer_to_server),
        (Lease(), lease_service_pb2_grpc.add_LeaseServiceServicer_to_server),
        (Estop(), estop_service_pb2_grpc.add_EstopServiceServicer_to_server),
        (Power(), power_service_pb2_grpc.add_PowerServiceServicer_to_server),
        (RobotState(), robot_state_service_pb2_grpc.add_RobotStateServiceServicer_to_server),
        (RobotCommand(), robot_command_service_pb2_grpc.add_RobotCommandServiceServicer_to_server),
        (Door(), door_service_pb2_grpc.add_DoorServiceServicer_to_server),
    ):
        add(servicer, server)
    creds = grpc.ssl_server_credentials([(key.read_bytes(), cert.read_bytes())])
    bound = server.add_secure_port(f"{host}:{port}", creds)
    return server, bound, ca


class SpotApiServer:
    """The simulated Spot and its Spot API together: `with SpotApiServer(...) as s: s.port`."""

    def __init__(
        self,
        port: int = 0,
        tls_folder: Path | None = None,
        username: str = "user",
        password: str = "password",
        host: str = "127.0.0.1",
        lab_view: Path | None = None,
        start_pose: tuple[float, float, float] | None = None,
    ):
        from hardware import description as desc
        from sim.lab import ROBOT_START
        from sim.robot import SimRobot

        self.robot = SimRobot(base_pose=start_pose or ROBOT_START, arm_q=desc.ARM_READY)
        self.sim = SpotApiSim(self.robot, username, password)
        self.tls_folder = Path(tls_folder) if tls_folder else Path.home() / ".config" / "teleop" / "spot-api-tls"
        self.server, self.port, self.ca = build_server(self.sim, port, self.tls_folder, host)
        self.lab_view = None
        if lab_view is not None:
            from sim.lab_view import LabViewServer

            self.lab_view = LabViewServer(self.robot, lab_view)

    def start(self) -> SpotApiServer:
        self.robot.start()
        self.sim.start()
        self.server.start()
        if self.lab_view is not None:
            self.lab_view.start()
        return self

    def timing(self) -> dict:
        """When arm trajectories arrived and when the sim arm set off (wall clock), for
        `teleop bench latency --robot spot`."""
        return {"arm_received": list(self.sim.arm_received), "arm_onsets": list(self.robot.arm_onsets)}

    def stop(self) -> None:
        if self.lab_view is not None:
            self.lab_view.close()
        self.server.stop(grace=0.5).wait()
        self.sim.stop()
        self.robot.close()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

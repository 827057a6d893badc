"""The Spot API's gRPC services over the simulated robot's rules (`sim.spot_api.rules`).

Each servicer is the thin wire between a request of the unmodified SDK and a rule of
`SpotApiSim`. What every call shares is one decorator, `rpc`: it checks the token, takes
the sim's lock, refuses a command whose lease is not the robot's current one, and
answers with the header the SDK needs (times in the robot's clock, CODE_OK or the reason
it was refused). A method only fills in its response.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import secrets
import time
from concurrent import futures
from pathlib import Path

import grpc
from bosdyn.api import (
    auth_pb2,
    auth_service_pb2_grpc,
    basic_command_pb2,
    directory_pb2,
    directory_service_pb2_grpc,
    estop_pb2,
    estop_service_pb2_grpc,
    header_pb2,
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
from bosdyn.api.spot import door_pb2, door_service_pb2_grpc
from bosdyn.client.estop import response_from_challenge
from google.protobuf.timestamp_pb2 import Timestamp

from sim.spot_api.rules import RESOURCES, command_resources
from sim.spot_api.tls import API_AUTHORITY, make_tls

log = logging.getLogger(__name__)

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


def _ts(t: float) -> Timestamp:
    out = Timestamp()
    out.FromNanoseconds(int(t * 1e9))
    return out


def _respond(response, request, now_s: float, error: str = ""):
    """Every response carries the request's header, its times (robot clock) and CODE_OK,
    or CODE_INVALID_REQUEST with the reason."""
    now = _ts(now_s)
    h = response.header
    h.request_header.CopyFrom(request.header)
    h.request_received_timestamp.CopyFrom(now)
    h.response_timestamp.CopyFrom(now)
    h.error.code = header_pb2.CommonError.CODE_INVALID_REQUEST if error else header_pb2.CommonError.CODE_OK
    h.error.message = error
    return response


def _authorised(sim, context) -> None:
    """Calls other than auth and robot id need a token the auth service gave out."""
    meta = dict(context.invocation_metadata())
    token = meta.get("authorization", "").removeprefix("Bearer ").strip()
    if token not in sim.tokens:
        context.abort(grpc.StatusCode.UNAUTHENTICATED, "a valid token is required")


def _lease_ok(sim, out, lease) -> bool:
    """The lease a command came with, judged as the robot does, into `out`."""
    problem = sim.lease_problem(lease)
    out.lease_use_result.status = problem or lease_pb2.LeaseUseResult.STATUS_OK
    out.lease_use_result.attempted_lease.CopyFrom(lease)
    out.lease_use_result.latest_known_lease.CopyFrom(sim.current_lease())
    return problem is None


def _newest_lease_ok(sim, out, lease, resources) -> bool:
    """A current lease older than the newest seen for a part the command uses is refused, into `out`."""
    problem = sim.lease_newest_problem(lease, resources)
    if problem is None:
        return True
    out.lease_use_result.status, newest = problem
    out.lease_use_result.latest_known_lease.CopyFrom(newest)
    return False


def rpc(response_type, *, token: bool = True, lock: bool = True, lease_refused=None):
    """A servicer method: authorise (`token`), lock the sim (`lock`), and, where the call
    carries a lease (`lease_refused`: the status on a lease that is not current), refuse
    it; then the method fills in `out` (returning an error text, or None) and the answer
    gets its header."""

    def wrap(fill):
        @functools.wraps(fill)
        def method(self, request, context):
            sim = self.sim
            if token:
                _authorised(sim, context)
            out = response_type()
            with sim.lock if lock else contextlib.nullcontext():
                if lease_refused is not None and not _lease_ok(sim, out, request.lease):
                    out.status = lease_refused
                    return _respond(out, request, sim.now())
                error = fill(self, request, out)
            return _respond(out, request, sim.now(), error or "")

        return method

    return wrap


class _Servicer:
    """A servicer over one simulated robot's rules."""

    def __init__(self, sim) -> None:
        self.sim = sim


class Auth(_Servicer, auth_service_pb2_grpc.AuthServiceServicer):
    """Tokens for the configured user, or a token it was given already."""

    @rpc(auth_pb2.GetAuthTokenResponse, token=False, lock=False)
    def GetAuthToken(self, request, out):
        sim = self.sim
        if request.token and request.token in sim.tokens:
            out.status, out.token = auth_pb2.GetAuthTokenResponse.STATUS_OK, request.token
        elif request.username == sim.username and request.password == sim.password:
            new = secrets.token_urlsafe(24)
            sim.tokens.add(new)
            out.status, out.token = auth_pb2.GetAuthTokenResponse.STATUS_OK, new
        else:
            out.status = auth_pb2.GetAuthTokenResponse.STATUS_INVALID_LOGIN


def _entries() -> list:
    return [
        directory_pb2.ServiceEntry(name=n, type=t, authority=API_AUTHORITY, user_token_required=True)
        for n, t in SERVICES.items()
    ]


class Directory(_Servicer, directory_service_pb2_grpc.DirectoryServiceServicer):
    """The services above, as the robot's directory lists them."""

    @rpc(directory_pb2.ListServiceEntriesResponse, lock=False)
    def ListServiceEntries(self, request, out):
        out.service_entries.extend(_entries())

    @rpc(directory_pb2.GetServiceEntryResponse, lock=False)
    def GetServiceEntry(self, request, out):
        match = [e for e in _entries() if e.name == request.service_name]
        if match:
            out.status = directory_pb2.GetServiceEntryResponse.STATUS_OK
            out.service_entry.CopyFrom(match[0])
        else:
            out.status = directory_pb2.GetServiceEntryResponse.STATUS_NONEXISTENT_SERVICE


class RobotId(_Servicer, robot_id_service_pb2_grpc.RobotIdServiceServicer):
    """Who the robot is (asked before any credential)."""

    @rpc(robot_id_pb2.RobotIdResponse, token=False, lock=False)
    def GetRobotId(self, request, out):
        rid = out.robot_id
        rid.serial_number, rid.species, rid.nickname = self.sim.serial, "spot", "sim-spot"
        rid.version = "5.2.0"
        release = rid.software_release.version
        release.major_version, release.minor_version = 5, 2


class TimeSync(_Servicer, time_sync_service_pb2_grpc.TimeSyncServiceServicer):
    """The robot's clock against the client's, with the skew the sim was started with."""

    @rpc(time_sync_pb2.TimeSyncUpdateResponse, lock=False)
    def TimeSyncUpdate(self, request, out):
        sim = self.sim
        out.clock_identifier = sim.clock_id
        out.state.status = time_sync_pb2.TimeSyncState.STATUS_OK
        out.state.best_estimate.round_trip_time.FromNanoseconds(200_000)
        out.state.best_estimate.clock_skew.FromNanoseconds(int(sim.clock_offset * 1e9))
        out.state.measurement_time.CopyFrom(_ts(sim.now()))
        out.previous_estimate.CopyFrom(out.state.best_estimate)


class Lease(_Servicer, lease_service_pb2_grpc.LeaseServiceServicer):
    """The body lease: acquired when free or stale, taken, returned, retained, listed."""

    def _grant(self, request, out) -> None:
        sim = self.sim
        sim.lease_seq += 1
        sim.lease_owner = request.header.client_name or "client"
        sim.lease_retained = time.time()
        out.status = type(out).STATUS_OK
        out.lease.CopyFrom(sim.current_lease())
        out.lease_owner.client_name = sim.lease_owner
        log.info("lease %d to %s", sim.lease_seq, sim.lease_owner)

    @rpc(lease_pb2.AcquireLeaseResponse)
    def AcquireLease(self, request, out):
        sim = self.sim
        if request.resource != "body":
            out.status = lease_pb2.AcquireLeaseResponse.STATUS_INVALID_RESOURCE
        elif sim.lease_owner is not None and not sim._lease_stale():
            out.status = lease_pb2.AcquireLeaseResponse.STATUS_RESOURCE_ALREADY_CLAIMED
            out.lease_owner.client_name = sim.lease_owner
        else:
            self._grant(request, out)

    @rpc(lease_pb2.TakeLeaseResponse)
    def TakeLease(self, request, out):
        if request.resource != "body":
            out.status = lease_pb2.TakeLeaseResponse.STATUS_INVALID_RESOURCE
        else:
            self._grant(request, out)

    @rpc(lease_pb2.ReturnLeaseResponse)
    def ReturnLease(self, request, out):
        if self.sim.lease_problem(request.lease) is None:
            self.sim.lease_owner = None
            out.status = lease_pb2.ReturnLeaseResponse.STATUS_OK
        else:
            out.status = lease_pb2.ReturnLeaseResponse.STATUS_NOT_ACTIVE_LEASE

    @rpc(lease_pb2.RetainLeaseResponse)
    def RetainLease(self, request, out):
        if _lease_ok(self.sim, out, request.lease):
            self.sim.lease_retained = time.time()

    @rpc(lease_pb2.ListLeasesResponse)
    def ListLeases(self, request, out):
        sim = self.sim
        r = out.resources.add(resource="body")
        if sim.lease_owner is not None:
            r.lease.CopyFrom(sim.current_lease())
            r.lease_owner.client_name = sim.lease_owner
            r.is_stale = sim._lease_stale()


class Estop(_Servicer, estop_service_pb2_grpc.EstopServiceServicer):
    """The E-Stop system: its configuration, endpoints, check-ins and the stop level."""

    @rpc(estop_pb2.GetEstopConfigResponse)
    def GetEstopConfig(self, request, out):
        out.request.CopyFrom(request)
        out.active_config.CopyFrom(self.sim.estop_config)

    @rpc(estop_pb2.SetEstopConfigResponse)
    def SetEstopConfig(self, request, out):
        out.request.CopyFrom(request)
        try:
            out.status = self.sim.set_estop_config(request)
        except ValueError as e:
            return str(e)
        finally:
            out.active_config.CopyFrom(self.sim.estop_config)
        return None

    @rpc(estop_pb2.RegisterEstopEndpointResponse)
    def RegisterEstopEndpoint(self, request, out):
        out.request.CopyFrom(request)
        out.status, new = self.sim.register_estop(request)
        if new is not None:
            out.new_endpoint.CopyFrom(new)

    @rpc(estop_pb2.DeregisterEstopEndpointResponse)
    def DeregisterEstopEndpoint(self, request, out):
        out.request.CopyFrom(request)
        self.sim.estops.pop(request.target_endpoint.unique_id, None)
        out.status = estop_pb2.DeregisterEstopEndpointResponse.STATUS_SUCCESS

    @rpc(estop_pb2.GetEstopSystemStatusResponse)
    def GetEstopSystemStatus(self, request, out):
        out.status.stop_level = self.sim.stop_level
        for e in self.sim.estops.values():
            s = out.status.endpoints.add(stop_level=e.level)
            s.endpoint.CopyFrom(e.endpoint)

    @rpc(estop_pb2.EstopCheckInResponse)
    def EstopCheckIn(self, request, out):
        out.request.CopyFrom(request)
        e = self.sim.estops.get(request.endpoint.unique_id)
        if e is None:
            out.status = estop_pb2.EstopCheckInResponse.STATUS_ENDPOINT_UNKNOWN
            return
        if request.challenge == e.challenge and request.response == response_from_challenge(e.challenge):
            e.level, e.last_check_in = request.stop_level, time.time()
            self.sim.refresh_stop_level(e.last_check_in)
            out.status = estop_pb2.EstopCheckInResponse.STATUS_OK
        else:
            out.status = estop_pb2.EstopCheckInResponse.STATUS_INCORRECT_CHALLENGE_RESPONSE
        e.challenge = secrets.randbits(63)
        out.challenge = e.challenge


class Power(_Servicer, power_service_pb2_grpc.PowerServiceServicer):
    """Motors on (refused while stopped) and off, with the lease."""

    @rpc(power_pb2.PowerCommandResponse, lease_refused=power_pb2.STATUS_UNKNOWN)
    def PowerCommand(self, request, out):
        sim = self.sim
        on = (power_pb2.PowerCommandRequest.REQUEST_ON_MOTORS, power_pb2.PowerCommandRequest.REQUEST_ON)
        if request.request in on:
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

    @rpc(power_pb2.PowerCommandFeedbackResponse, lock=False)
    def PowerCommandFeedback(self, request, out):
        out.status = power_pb2.STATUS_SUCCESS


class RobotState(_Servicer, robot_state_service_pb2_grpc.RobotStateServiceServicer):
    """The robot's state, as its state service reports it."""

    @rpc(robot_state_pb2.RobotStateResponse)
    def GetRobotState(self, request, out):
        out.robot_state.CopyFrom(self.sim.robot_state())


class RobotCommand(_Servicer, robot_command_service_pb2_grpc.RobotCommandServiceServicer):
    """Robot commands (base, arm, gripper, stand, sit, stop) with the lease, and their feedback."""

    @rpc(robot_command_pb2.RobotCommandResponse, lease_refused=robot_command_pb2.RobotCommandResponse.STATUS_UNKNOWN)
    def RobotCommand(self, request, out):
        if _newest_lease_ok(self.sim, out, request.lease, command_resources(request.command)):
            out.status, out.message, out.robot_command_id = self.sim.command(request.command)
        else:
            out.status = robot_command_pb2.RobotCommandResponse.STATUS_UNKNOWN

    @rpc(robot_command_pb2.RobotCommandFeedbackResponse)
    def RobotCommandFeedback(self, request, out):
        kind = self.sim.commands.get(request.robot_command_id, "")
        mobility = out.feedback.synchronized_feedback.mobility_command_feedback
        processing = basic_command_pb2.RobotCommandFeedbackStatus.STATUS_PROCESSING
        if "stand_request" in kind:
            standing = basic_command_pb2.StandCommand.Feedback.STATUS_IS_STANDING
            mobility.stand_feedback.status = (
                standing if self.sim.standing else basic_command_pb2.StandCommand.Feedback.STATUS_IN_PROGRESS
            )
            mobility.status = processing
        if "sit_request" in kind:
            mobility.sit_feedback.status = basic_command_pb2.SitCommand.Feedback.STATUS_IS_SITTING
            mobility.status = processing

    @rpc(robot_command_pb2.ClearBehaviorFaultResponse, lock=False)
    def ClearBehaviorFault(self, request, out):
        out.status = robot_command_pb2.ClearBehaviorFaultResponse.STATUS_CLEARED


class Door(_Servicer, door_service_pb2_grpc.DoorServiceServicer):
    """The door behaviour, with the lease, and its feedback."""

    @rpc(door_pb2.OpenDoorCommandResponse, lease_refused=door_pb2.OpenDoorCommandResponse.STATUS_UNKNOWN)
    def OpenDoor(self, request, out):
        if _newest_lease_ok(self.sim, out, request.lease, RESOURCES):
            out.status, out.message, out.door_command_id = self.sim.open_door(request.door_command)
        else:
            out.status = door_pb2.OpenDoorCommandResponse.STATUS_UNKNOWN

    @rpc(door_pb2.OpenDoorFeedbackResponse)
    def OpenDoorFeedback(self, request, out):
        out.feedback.status, out.status = self.sim.door_feedback(request.door_command_id)


_SERVICERS = (
    (Auth, auth_service_pb2_grpc.add_AuthServiceServicer_to_server),
    (Directory, directory_service_pb2_grpc.add_DirectoryServiceServicer_to_server),
    (RobotId, robot_id_service_pb2_grpc.add_RobotIdServiceServicer_to_server),
    (TimeSync, time_sync_service_pb2_grpc.add_TimeSyncServiceServicer_to_server),
    (Lease, lease_service_pb2_grpc.add_LeaseServiceServicer_to_server),
    (Estop, estop_service_pb2_grpc.add_EstopServiceServicer_to_server),
    (Power, power_service_pb2_grpc.add_PowerServiceServicer_to_server),
    (RobotState, robot_state_service_pb2_grpc.add_RobotStateServiceServicer_to_server),
    (RobotCommand, robot_command_service_pb2_grpc.add_RobotCommandServiceServicer_to_server),
    (Door, door_service_pb2_grpc.add_DoorServiceServicer_to_server),
)


def build_server(sim, port: int, tls_folder: Path, host: str = "127.0.0.1"):
    """A grpc server with every simulated service over `sim` (a `SpotApiSim`), listening
    with TLS on host:port: (server, port bound, the CA's path)."""
    ca, cert, key = make_tls(tls_folder)
    server = grpc.server(futures.ThreadPoolExecutor(max_workers=16))
    for servicer, add in _SERVICERS:
        add(servicer(sim), server)
    creds = grpc.ssl_server_credentials([(key.read_bytes(), cert.read_bytes())])
    bound = server.add_secure_port(f"{host}:{port}", creds)
    return server, bound, ca

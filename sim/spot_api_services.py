"""The Spot API's gRPC services over the simulated robot's rules (`sim.spot_api`).

Each servicer is the thin wire between a request of the unmodified SDK and a rule of
`SpotApiSim`: it checks the token, takes the sim's lock, and answers with the header
the SDK needs (times in the robot's clock, CODE_OK or the reason it was refused).
"""

from __future__ import annotations

import logging
import secrets
import time
from concurrent import futures
from pathlib import Path

from sim.spot_api_tls import API_AUTHORITY, make_tls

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


def _ts(t: float):
    from google.protobuf.timestamp_pb2 import Timestamp

    out = Timestamp()
    out.FromNanoseconds(int(t * 1e9))
    return out


def _respond(response, request, now_s: float, error: str = ""):
    """Every response carries the request's header, its times (robot clock) and CODE_OK,
    or CODE_INVALID_REQUEST with the reason."""
    from bosdyn.api import header_pb2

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
    import grpc

    meta = dict(context.invocation_metadata())
    token = meta.get("authorization", "").removeprefix("Bearer ").strip()
    if token not in sim.tokens:
        context.abort(grpc.StatusCode.UNAUTHENTICATED, "a valid token is required")


def build_server(sim, port: int, tls_folder: Path, host: str = "127.0.0.1"):
    """A grpc server with every simulated service over `sim` (a `sim.spot_api.SpotApiSim`),
    listening with TLS on host:port."""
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

    def respond(out, request, error: str = ""):
        return _respond(out, request, sim.now(), error)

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
            return respond(out, request)

    def entries():
        return [
            directory_pb2.ServiceEntry(name=n, type=t, authority=API_AUTHORITY, user_token_required=True)
            for n, t in SERVICES.items()
        ]

    class Directory(directory_service_pb2_grpc.DirectoryServiceServicer):
        def ListServiceEntries(self, request, context):
            _authorised(sim, context)
            return respond(directory_pb2.ListServiceEntriesResponse(service_entries=entries()), request)

        def GetServiceEntry(self, request, context):
            _authorised(sim, context)
            out = directory_pb2.GetServiceEntryResponse()
            match = [e for e in entries() if e.name == request.service_name]
            if match:
                out.status = directory_pb2.GetServiceEntryResponse.STATUS_OK
                out.service_entry.CopyFrom(match[0])
            else:
                out.status = directory_pb2.GetServiceEntryResponse.STATUS_NONEXISTENT_SERVICE
            return respond(out, request)

    class RobotId(robot_id_service_pb2_grpc.RobotIdServiceServicer):
        def GetRobotId(self, request, context):
            out = robot_id_pb2.RobotIdResponse()
            rid = out.robot_id
            rid.serial_number, rid.species, rid.nickname = sim.serial, "spot", "sim-spot"
            rid.version = "5.2.0"
            release = rid.software_release.version
            release.major_version, release.minor_version = 5, 2
            return respond(out, request)

    class TimeSync(time_sync_service_pb2_grpc.TimeSyncServiceServicer):
        def TimeSyncUpdate(self, request, context):
            _authorised(sim, context)
            out = time_sync_pb2.TimeSyncUpdateResponse(clock_identifier=sim.clock_id)
            out.state.status = time_sync_pb2.TimeSyncState.STATUS_OK
            out.state.best_estimate.round_trip_time.FromNanoseconds(200_000)
            out.state.best_estimate.clock_skew.FromNanoseconds(int(sim.clock_offset * 1e9))
            out.state.measurement_time.CopyFrom(_ts(sim.now()))
            out.previous_estimate.CopyFrom(out.state.best_estimate)
            return respond(out, request)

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
            return respond(out, request)

        def TakeLease(self, request, context):
            _authorised(sim, context)
            out = lease_pb2.TakeLeaseResponse()
            with sim.lock:
                if request.resource != "body":
                    out.status = lease_pb2.TakeLeaseResponse.STATUS_INVALID_RESOURCE
                else:
                    self._grant(request, out)
            return respond(out, request)

        def ReturnLease(self, request, context):
            _authorised(sim, context)
            out = lease_pb2.ReturnLeaseResponse()
            with sim.lock:
                if sim.lease_problem(request.lease) is None:
                    sim.lease_owner = None
                    out.status = lease_pb2.ReturnLeaseResponse.STATUS_OK
                else:
                    out.status = lease_pb2.ReturnLeaseResponse.STATUS_NOT_ACTIVE_LEASE
            return respond(out, request)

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
            return respond(out, request)

        def ListLeases(self, request, context):
            _authorised(sim, context)
            out = lease_pb2.ListLeasesResponse()
            with sim.lock:
                r = out.resources.add(resource="body")
                if sim.lease_owner is not None:
                    r.lease.CopyFrom(sim.current_lease())
                    r.lease_owner.client_name = sim.lease_owner
                    r.is_stale = sim._lease_stale()
            return respond(out, request)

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
            return respond(out, request)

        def SetEstopConfig(self, request, context):
            _authorised(sim, context)
            out = estop_pb2.SetEstopConfigResponse()
            out.request.CopyFrom(request)
            with sim.lock:
                try:
                    out.status = sim.set_estop_config(request)
                except ValueError as e:
                    out.active_config.CopyFrom(sim.estop_config)
                    return respond(out, request, str(e))
                out.active_config.CopyFrom(sim.estop_config)
            return respond(out, request)

        def RegisterEstopEndpoint(self, request, context):
            _authorised(sim, context)
            out = estop_pb2.RegisterEstopEndpointResponse()
            out.request.CopyFrom(request)
            with sim.lock:
                out.status, new = sim.register_estop(request)
                if new is not None:
                    out.new_endpoint.CopyFrom(new)
            return respond(out, request)

        def DeregisterEstopEndpoint(self, request, context):
            _authorised(sim, context)
            out = estop_pb2.DeregisterEstopEndpointResponse()
            out.request.CopyFrom(request)
            with sim.lock:
                sim.estops.pop(request.target_endpoint.unique_id, None)
                out.status = estop_pb2.DeregisterEstopEndpointResponse.STATUS_SUCCESS
            return respond(out, request)

        def GetEstopSystemStatus(self, request, context):
            _authorised(sim, context)
            out = estop_pb2.GetEstopSystemStatusResponse()
            with sim.lock:
                out.status.stop_level = sim.stop_level
                for e in sim.estops.values():
                    s = out.status.endpoints.add(stop_level=e.level)
                    s.endpoint.CopyFrom(e.endpoint)
            return respond(out, request)

        def EstopCheckIn(self, request, context):
            _authorised(sim, context)
            out = estop_pb2.EstopCheckInResponse()
            out.request.CopyFrom(request)
            with sim.lock:
                e = sim.estops.get(request.endpoint.unique_id)
                if e is None:
                    out.status = estop_pb2.EstopCheckInResponse.STATUS_ENDPOINT_UNKNOWN
                    return respond(out, request)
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
            return respond(out, request)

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
            return respond(out, request)

        def PowerCommandFeedback(self, request, context):
            _authorised(sim, context)
            out = power_pb2.PowerCommandFeedbackResponse(status=power_pb2.STATUS_SUCCESS)
            return respond(out, request)

    class RobotState(robot_state_service_pb2_grpc.RobotStateServiceServicer):
        def GetRobotState(self, request, context):
            _authorised(sim, context)
            out = robot_state_pb2.RobotStateResponse()
            with sim.lock:
                out.robot_state.CopyFrom(sim.robot_state())
            return respond(out, request)

    class RobotCommand(robot_command_service_pb2_grpc.RobotCommandServiceServicer):
        def RobotCommand(self, request, context):
            _authorised(sim, context)
            out = robot_command_pb2.RobotCommandResponse()
            with sim.lock:
                if not lease_result(out, request.lease):
                    out.status = robot_command_pb2.RobotCommandResponse.STATUS_UNKNOWN
                    return respond(out, request)
                out.status, out.message, out.robot_command_id = sim.command(request.command)
            return respond(out, request)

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
            return respond(out, request)

        def ClearBehaviorFault(self, request, context):
            _authorised(sim, context)
            out = robot_command_pb2.ClearBehaviorFaultResponse(
                status=robot_command_pb2.ClearBehaviorFaultResponse.STATUS_CLEARED
            )
            return respond(out, request)

    from bosdyn.api.spot import door_pb2, door_service_pb2_grpc

    class Door(door_service_pb2_grpc.DoorServiceServicer):
        def OpenDoor(self, request, context):
            _authorised(sim, context)
            out = door_pb2.OpenDoorCommandResponse()
            with sim.lock:
                if not lease_result(out, request.lease):
                    out.status = door_pb2.OpenDoorCommandResponse.STATUS_UNKNOWN
                    return respond(out, request)
                out.status, out.message, out.door_command_id = sim.open_door(request.door_command)
            return respond(out, request)

        def OpenDoorFeedback(self, request, context):
            _authorised(sim, context)
            out = door_pb2.OpenDoorFeedbackResponse()
            with sim.lock:
                out.feedback.status, out.status = sim.door_feedback(request.door_command_id)
            return respond(out, request)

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

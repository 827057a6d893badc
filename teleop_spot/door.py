"""The Spot's own door behaviour (the door service), run for the backend.

While it runs the robot has the arm and the body: nothing else may be sent, or the robot
takes the newer command and drops the door. The backend's own commands wait on its send
lock; a process commanding the arm elsewhere (`teleop_hardware.arm_channel.ArmElsewhere`)
is asked to go quiet first and must say it has, or the door is not opened. Afterwards it
gets a newer lease, since the door's command made its own stale.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from teleop_spot.robot import SpotRobot

log = logging.getLogger(__name__)

DOOR_TIMEOUT = 45.0  # s for the door behaviour to report the door open
QUIET_TIMEOUT = 1.0  # s for the arm's other process to say it sends nothing


class SpotDoors:
    """The doors asked of the robot and how each went: "opening", "open" or "failed: why"."""

    def __init__(self, spot: SpotRobot):
        self.spot = spot
        self._lock = threading.Lock()
        self._doors: dict[str, str] = {}

    def open(self, door_id: str, position: list[float]) -> None:
        with self._lock:
            self._doors[door_id] = "opening"
        threading.Thread(target=self._run, args=(door_id, position), name="spot-door", daemon=True).start()

    def progress(self, door_id: str) -> str:
        with self._lock:
            return self._doors.get(door_id, "failed: never asked to open")

    def running(self) -> bool:
        with self._lock:
            return any(p == "opening" for p in self._doors.values())

    def stop(self, why: str) -> list[str]:
        """Marks the doors in progress stopped; the ones that were (the caller sends the stop)."""
        with self._lock:
            running = [d for d, p in self._doors.items() if p == "opening"]
            for d in running:
                self._doors[d] = f"failed: stopped ({why})"
        return running

    def _done(self, door_id: str, progress: str) -> None:
        with self._lock:
            if self._doors.get(door_id) != "opening":
                return  # stopped meanwhile: that says why
            self._doors[door_id] = progress
        log.info("door %s: %s", door_id, progress)

    def _run(self, door_id: str, position: list[float]) -> None:
        elsewhere = self.spot.arm_elsewhere
        try:
            self._open(door_id, position, elsewhere)
        finally:
            if elsewhere is not None and not self.running():
                self.spot.renew_arm_elsewhere()  # first: its next command goes on the newer lease
                elsewhere.quiet(False, QUIET_TIMEOUT)

    def _open(self, door_id: str, position: list[float], elsewhere) -> None:
        from bosdyn.api import basic_command_pb2
        from bosdyn.api.spot import door_pb2
        from bosdyn.client.door import DoorClient

        spot = self.spot
        try:
            client = spot.robot.ensure_client(DoorClient.default_service_name)
            x, y, _ = spot.state().base_pose
            request = door_pb2.OpenDoorCommandRequest()
            grasp = request.door_command.auto_grasp_command
            grasp.frame_name = "odom"
            grasp.search_ray_start_in_frame.x, grasp.search_ray_start_in_frame.y = float(x), float(y)
            grasp.search_ray_start_in_frame.z = float(position[2])
            end = grasp.search_ray_end_in_frame
            end.x, end.y, end.z = position[0], position[1], position[2]
            grasp.hinge_side = door_pb2.DoorCommand.HINGE_SIDE_UNKNOWN
            grasp.swing_direction = door_pb2.DoorCommand.SWING_DIRECTION_UNKNOWN
            with spot.sending:  # no command of the loop's is on its way meanwhile
                if elsewhere is not None and not elsewhere.quiet(True, QUIET_TIMEOUT):
                    self._done(door_id, "failed: the arm's control process did not stop sending")
                    return
                response = client.open_door(request)
        except Exception as e:  # the lease refused, or the link
            self._done(door_id, f"failed: {type(e).__name__}: {e}")
            return
        if response.status != door_pb2.OpenDoorCommandResponse.STATUS_OK:  # no door where shown, motors off
            status = door_pb2.OpenDoorCommandResponse.Status.Name(response.status)
            self._done(
                door_id, f"failed: the robot says {status}" + (f" ({response.message})" if response.message else "")
            )
            return
        feedback = door_pb2.DoorCommand.Feedback
        deadline = time.time() + DOOR_TIMEOUT
        while time.time() < deadline and not spot.stopping:
            try:
                reply = client.open_door_feedback(
                    door_pb2.OpenDoorFeedbackRequest(door_command_id=response.door_command_id)
                )
            except Exception as e:
                self._done(door_id, f"failed: {type(e).__name__}: {e}")
                return
            if reply.status == basic_command_pb2.RobotCommandFeedbackStatus.STATUS_COMMAND_OVERRIDDEN:
                self._done(door_id, "failed: another command pre-empted the door behaviour")
                return
            status = reply.feedback.status
            if status == feedback.STATUS_COMPLETED:
                self._done(door_id, "open")
                return
            if status in (feedback.STATUS_STALLED, feedback.STATUS_NOT_DETECTED):
                self._done(door_id, f"failed: the robot says {feedback.Status.Name(status)}")
                return
            if self.progress(door_id) != "opening":
                return  # stopped by the operator's take-over
            time.sleep(0.2)  # the robot's feedback, polled at the SDK examples' pace
        self._done(door_id, f"failed: not open after {DOOR_TIMEOUT:.0f} s")

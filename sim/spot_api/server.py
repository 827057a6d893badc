"""The simulated Spot and its Spot API together, as `teleop sim spot-api` serves them."""

from __future__ import annotations

from pathlib import Path

from sim.spot_api.rules import SERIAL, SpotApiSim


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
        serial: str = SERIAL,
        clock_skew: float = 0.0,
    ):
        from sim.lab import ROBOT_START
        from sim.robot import SimRobot
        from sim.spot_api.services import build_server
        from teleop_hardware import description as desc

        self.robot = SimRobot(base_pose=start_pose or ROBOT_START, arm_q=desc.ARM_READY)
        self.sim = SpotApiSim(self.robot, username, password, serial=serial, clock_skew=clock_skew)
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

"""The rehearsal on a robot of another make: `teleop sim ros2` in the drug lab, in its
own process, and the server on the ROS 2 backend over DDS in this one.

As with the Spot, what the Situational-Graph system perceives and what the operator
sees of the lab (ground truth) come over the sim's lab view; the robot is the base
without an arm, so the autonomy offers no job that needs one.
"""

from __future__ import annotations

import contextlib
import secrets
from pathlib import Path

from sim.lab_view import RemoteLabView
from sim.ros2_robot.process import Ros2SimProcess
from teleop_ros2.config import Ros2Config
from teleop_ros2.robot import Ros2Robot


class RehearsedRos2(Ros2Robot):
    """The ROS 2 backend, unchanged but for perception, which the sim stands in for."""

    def __init__(self, config: Ros2Config, lab: RemoteLabView):
        super().__init__(config)
        self.lab = lab

    def perceive(self):
        return self.lab.perceive()


@contextlib.contextmanager
def ros2_in_its_own_process(work: Path, place: dict | None = None, arm: bool = False):
    """Start `teleop sim ros2 --lab` in `work` (a private folder) on a domain of its own,
    place the mission's objects, and yield (robot, lab): the ROS 2 backend to hand the
    server, not yet connected, and the lab's ground truth."""
    sim = Ros2SimProcess(work, 150 + secrets.randbelow(80), arm=arm, lab_view=work / "lab.sock")
    lab = None
    try:
        lab = RemoteLabView(work / "lab.sock")
        for name, position in (place or {}).items():
            lab.place_object(name, position)
        yield RehearsedRos2(Ros2Config.load(Ros2Config(config=str(sim.config_path))), lab), lab
    finally:
        if lab is not None:
            lab.close()
        sim.stop()

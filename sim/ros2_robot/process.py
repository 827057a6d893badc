"""`teleop sim ros2` in a child process of its own (a benchmark's or a rehearsal's robot):
up once it says it speaks; on stop it returns what it got (cmd_vel and trajectories,
each with when) and where its arm went."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path


class Ros2SimProcess:
    """The robot on DDS domain `domain_id`, on loopback, stopping with its parent; with
    `lab_view`, in the drug lab, answering its ground truth on that socket."""

    def __init__(self, state_dir: Path, domain_id: int, arm: bool = True, lab_view: Path | None = None):
        from sim.ros2_robot.model import backend_options, backend_toml

        self.domain_id = domain_id
        #: The backend's robot.toml for it: `--robot ros2 --robot-option config=PATH`.
        self.config_path = state_dir / "ros2-robot.toml"
        self.config_path.write_text(backend_toml(backend_options(domain_id, arm=arm)))
        self.received_path = state_dir / "ros2-received.json"
        self.log_path = state_dir / "ros2-sim.log"
        cmd = [sys.executable, "-m", "teleop_server.cli", "sim", "ros2", "--domain-id", str(domain_id), "--loopback"]
        cmd += ["--exit-with-parent", "--received-out", str(self.received_path)] + ([] if arm else ["--no-arm"])
        if lab_view is not None:  # in the lab, its ground truth and perception on a socket
            cmd += ["--lab", "--lab-view", str(lab_view)]
        self.log = open(self.log_path, "w+")
        env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
        self.proc = subprocess.Popen(cmd, stdout=self.log, stderr=subprocess.STDOUT, env=env)
        deadline = time.time() + 60
        while True:
            self.log.seek(0)
            if "speaking ROS 2 on DDS domain" in self.log.read():
                break
            if self.proc.poll() is not None or time.time() > deadline:
                self.stop()
                raise RuntimeError(f"teleop sim ros2 did not start; see {self.log_path}")
            time.sleep(0.2)

    def stop(self) -> dict:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.log.close()
        try:
            return json.loads(self.received_path.read_text())
        except (OSError, ValueError):
            return {}

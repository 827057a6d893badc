"""`teleop sim spot-api` in its own process, as a robot is: started, waited for, stopped.

The latency benchmark and the mission rehearsal run the sim this way; the Spot backend
then reaches it only through the Spot API (and a rehearsal's scripted operator through
the lab view, `sim.lab_view`).
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path


class SpotApiProcess:
    """The sim behind its Spot API in a child process; `port` and `ca` once it listens. On
    stop it returns when arm trajectories arrived and when the sim arm set off."""

    def __init__(
        self,
        state_dir: Path,
        credentials: dict[str, str],
        lab_view: Path | None = None,
        start_pose: tuple[float, float, float] | None = None,
        extra_args: tuple[str, ...] = (),
    ):
        self.timing_path = state_dir / "spot-api-timing.json"
        self.log_path = state_dir / "spot-api.log"
        env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"), **credentials)
        cmd = [sys.executable, "-m", "teleop_server.cli", "sim", "spot-api", "--tls", str(state_dir / "spot-tls")]
        cmd += ["--timing-out", str(self.timing_path), "--exit-with-parent"]
        if lab_view is not None:
            cmd += ["--lab-view", str(lab_view)]
        if start_pose is not None:
            cmd += ["--start-pose", ",".join(f"{v:.6f}" for v in start_pose)]
        cmd += list(extra_args)
        self.log = open(self.log_path, "w+")
        self.proc = subprocess.Popen(cmd, stdout=self.log, stderr=subprocess.STDOUT, env=env)
        deadline = time.time() + 60
        while True:
            self.log.seek(0)
            m = re.search(r"Spot API on 127[.]0[.]0[.]1:([0-9]+), CA ([^ ]+)\n", self.log.read())
            if m:
                self.port, self.ca = int(m.group(1)), m.group(2)
                break
            if self.proc.poll() is not None or time.time() > deadline:
                self.stop()
                raise RuntimeError(f"teleop sim spot-api did not start; see {self.log_path}")
            time.sleep(0.2)

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self) -> dict:
        if self.proc.poll() is None:
            self.proc.terminate()  # SIGTERM: SIGINT is ignored in a background job's children
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        if not self.log.closed:
            self.log.close()
        try:
            return json.loads(self.timing_path.read_text())
        except (OSError, ValueError):
            return {"arm_received": [], "arm_onsets": []}

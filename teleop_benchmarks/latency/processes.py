"""The processes a run measures: the server (and the Spot API sim) in their own
processes, the test network, and their CPU time."""

from __future__ import annotations

import os
import secrets
import signal
import subprocess
import sys
import time
from pathlib import Path

from sim.ros2_robot.process import Ros2SimProcess
from sim.spot_api.process import SpotApiProcess
from teleop_benchmarks.latency.spec import QUALITY_EVERY, RunSpec


def cpu_seconds(pid: int) -> float:
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return 0.0


def descendants(pid: int) -> list[int]:
    children: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
                children.setdefault(ppid, []).append(int(d.name))
            except (OSError, IndexError, ValueError):
                pass
    out, pending = [], [pid]
    while pending:
        p = pending.pop()
        for c in children.get(p, []):
            out.append(c)
            pending.append(c)
    return out


SPOT_CREDENTIALS = {"SPOT_USERNAME": "bench", "SPOT_PASSWORD": "bench-password"}


def _serve_command(spec: RunSpec, port: int, token: str, pedal_path: str, state_dir: Path) -> list[str]:
    """`teleop serve` as the run starts it: this machine only, no autonomy, the pty's pedal."""
    return [
        sys.executable,
        "-m",
        "teleop_server.cli",
        "serve",
        "--exit-with-parent",  # a killed benchmark leaves no server taking a core
        "--http",
        "--host",
        "127.0.0.1",
        "--port",
        str(port),
        f"--token={token}",  # a token may begin with "-"
        "--autonomy",
        "none",
        "--loopback-ice",
        "--eye-size",
        str(spec.eye_size),
        "--fps",
        str(spec.fps),
        "--codec",
        spec.codec,
        "--pipeline",
        spec.pipeline,
        "--playout-delay",
        spec.playout_delay,
        "--pedal",
        pedal_path,
        "--state-dir",
        str(state_dir),
        # The sim renders on the same two cores as the server and the client: its frames,
        # the client's heartbeats and poses come late more often than a robot's and a
        # headset's, and a hold would drop the very steps measured (the tests relax these
        # alike).
        "--max-frame-age",
        "1.0",
        "--heartbeat-timeout",
        "0.8",
        "--arm-sample-timeout",
        "1.0",
        "--max-sample-lateness",
        "1.0",
        # The runs also measure the picture: every Nth sent luma is kept.
        "--keep-frames-every",
        str(QUALITY_EVERY),
        "--encoder",
        spec.encoder,
    ] + (
        (["--camera", spec.camera] if spec.robot == "sim" and spec.camera != "sim" else [])
        + (["--projection", "vr180"] if spec.video_path == "media-layer" else [])
    )


def busy_loops(n: int) -> list[subprocess.Popen]:
    """`n` processes spinning on the CPU at normal priority (a loaded machine), each gone
    with the thread that started them (the kernel's parent-death signal)."""
    from teleop_core.parent_watch import signal_with_parent

    spin = [sys.executable, "-c", "while True: pass"]
    return [subprocess.Popen(spin, preexec_fn=signal_with_parent(signal.SIGKILL)) for _ in range(n)]


class Server:
    """`teleop serve` in its own process: on the sim, or on the Spot backend against
    `teleop sim spot-api` (started first)."""

    def __init__(self, spec: RunSpec, pedal_path: str, state_dir: Path, network=None):
        from teleop_core.ports import free_port

        self.spot_api = SpotApiProcess(state_dir, SPOT_CREDENTIALS) if spec.robot == "spot" else None
        self.ros2 = Ros2SimProcess(state_dir, 150 + secrets.randbelow(80)) if spec.robot == "ros2" else None
        self.port = free_port()
        self.token = secrets.token_urlsafe(8)
        self.url = f"http://127.0.0.1:{self.port}"
        cmd = _serve_command(spec, self.port, self.token, pedal_path, state_dir)
        env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
        self.record_dir = state_dir / "record" if spec.record else None
        if self.record_dir is not None:
            cmd += ["--record", str(self.record_dir)]
        if spec.audio:
            cmd += ["--audio", "--microphone", "test-bursts"]
        if network is not None:  # relay-only: the robot through the impaired link, pages straight to TURN
            cmd += ["--relay-only", "--turn", network.robot_turn, "--page-turn", network.turn.url]
            env["TELEOP_TURN_SECRET"] = network.turn.secret
        if self.ros2 is not None:  # the wheeled base and its arm over DDS on this machine, the test pattern as camera
            cmd += ["--robot", "ros2", "--camera", "test-pattern", "--robot-option", f"config={self.ros2.config_path}"]
        if spec.control_process:
            cmd += ["--control-process"]
        if spec.pose_link:
            cmd += ["--pose-link"]
        if self.spot_api is not None:
            cmd += ["--robot", "spot", "--camera", "test-pattern", "--robot-option", "hostname=127.0.0.1"]
            cmd += ["--robot-option", f"port={self.spot_api.port}", "--robot-option", f"ca={self.spot_api.ca}"]
            env.update(SPOT_CREDENTIALS)
        self.log = open(state_dir / "server.log", "w")
        self.proc = subprocess.Popen(cmd, stdout=self.log, stderr=subprocess.STDOUT, env=env)
        self._wait_until_up(state_dir)

    def _wait_until_up(self, state_dir: Path) -> None:
        """Until its health answers (60 s at most); a Spot is then powered on, deliberately."""
        import httpx

        deadline = time.time() + 60
        while True:
            try:
                if httpx.get(f"{self.url}/api/health", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if self.proc.poll() is not None or time.time() > deadline:
                self.stop()
                raise RuntimeError(f"the server did not start; see {state_dir / 'server.log'}")
            time.sleep(0.2)
        if self.spot_api is not None:  # a real Spot is powered on deliberately: here, by the benchmark
            r = httpx.post(
                f"{self.url}/api/robot/power",
                json={"on": True},
                headers={"Authorization": f"Bearer {self.token}"},
                timeout=30,
            )
            if r.status_code != 204:
                self.stop()
                raise RuntimeError(f"powering the Spot API sim failed: {r.status_code} {r.text}")

    @property
    def auth(self) -> dict:
        return {"Authorization": f"Bearer {self.token}"}

    def get(self, path: str) -> dict:
        import httpx

        return httpx.get(f"{self.url}{path}", headers={"Authorization": f"Bearer {self.token}"}, timeout=30).json()

    def stop(self) -> dict:
        """Stop the server (and the robot's own process); the Spot API sim's arm timing, or
        the cmd_vel the ROS 2 sim got, if there was one."""
        if self.proc.poll() is None:
            self.proc.terminate()  # uvicorn stops as gracefully on SIGTERM as on Ctrl-C
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        self.log.close()
        if self.ros2 is not None:
            return self.ros2.stop()
        return self.spot_api.stop() if self.spot_api is not None else {}


class TestNetwork:
    """coturn on loopback and the impaired link in front of it, for one run."""

    __test__ = False

    def __init__(self, profile_name: str):
        from teleop_netlab.impaired_link import ImpairedLink
        from teleop_netlab.profiles import profile
        from teleop_netlab.turn_server import TurnServer

        self.profile = profile(profile_name)
        self.turn = TurnServer(secret=secrets.token_urlsafe(16)).start()
        self.link = ImpairedLink(("127.0.0.1", self.turn.port), self.profile, seed=11).start()
        self.robot_turn = f"turn:127.0.0.1:{self.link.port}?transport=udp"
        self.outage_at: float | None = None

    def during(self, elapsed: float, seconds: float) -> None:
        """The profile's outage, once, in the middle of the run."""
        if self.profile.outage_s and self.outage_at is None and elapsed >= seconds / 2 - self.profile.outage_s / 2:
            self.outage_at = time.time()
            self.link.outage(self.profile.outage_s)

    def stop(self) -> dict:
        summary = self.link.summary()
        self.link.stop()
        self.turn.stop()
        return summary


# -- clients -------------------------------------------------------------------------

"""`teleop bench latency`: glass-to-glass, its stages, control, motion-to-photon, pedal
and data-channel latency of the whole stack, with the simulator running.

Each run starts the teleop server on the sim (its own process) at one codec, size and
rate, connects a client (a Python aiortc client, or the real page in headless
Chromium with IWER), drives scripted controller steps with the grip held and a pedal
profile through the pty emulator, and collects the server's raw timings: every
timestamp is on this machine's wall clock, so no clock sync is assumed. A comparison
run with plain aiortc (its pacing, RGB frames, default encoder) sits beside ours.
"""

from __future__ import annotations

import asyncio
import base64
import json
import os
import secrets
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from sim.spot_api.process import SpotApiProcess
from teleop_core.stats import percentiles

HAND0 = np.array([0.2, 1.2, -0.4])
STEP = np.array([0.0, 0.06, 0.0])  # a 6 cm step up: the arm moves in view
STEP_PERIOD = 1.5  # s between steps
POSE_RATE = 72.0  # Hz, a Quest's frame rate
TARGETS = {
    "browser_g2g_p50": 35.0,
    "browser_g2g_p95": 50.0,
    "python_g2g_p50": 25.0,
    "camera_fps": 30.0,
    "control_p99": 2.0,
    "oneway_p95": 10.0,
    "mtp_p50": 100.0,
}


@dataclass(frozen=True)
class RunSpec:
    """One latency run: client, pipeline, codec, size, rate, length."""

    client: str = "python"  # python or browser
    codec: str = "h264"
    eye_size: int = 960
    fps: float = 30.0
    pipeline: str = "low-latency"  # or aiortc-default
    seconds: float = 20.0
    playout_delay: str = "zero"  # or "browser" (ours without the playout-delay extension)
    # "sim": the MuJoCo Spot inside the server; "spot": the server's Spot backend over the
    # Spot API to `teleop sim spot-api` in its own process (the test pattern as the camera,
    # since the sim's renderer does not cross processes).
    robot: str = "sim"
    record: bool = False  # the server also records the run (`--record`): what recording costs
    # A link profile (netlab.profiles): the robot relay-only through coturn, its uplink
    # through the impaired link; None: straight over loopback.
    network: str | None = None
    # Two-way audio on (`--audio`, the measuring microphone's bursts; the page speaks
    # bursts back): mouth-to-ear each way, and what audio costs glass-to-glass.
    audio: bool = False

    @property
    def name(self) -> str:
        ours = "ours" if self.pipeline == "low-latency" else "plain-aiortc"
        if self.pipeline == "low-latency" and self.playout_delay != "zero":
            ours += "-browser-playout"
        where = "" if self.robot == "sim" else "-spot-api"
        where += "-recording" if self.record else ""
        where += f"-net-{self.network}" if self.network else ""
        where += "-audio" if self.audio else ""
        return f"{self.client}-{ours}-{self.codec}-{2 * self.eye_size}x{self.eye_size}@{self.fps:g}{where}"


# -- processes -----------------------------------------------------------------------


def _cpu_seconds(pid: int) -> float:
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return 0.0


def _descendants(pid: int) -> list[int]:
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


class Server:
    """`teleop serve` in its own process: on the sim, or on the Spot backend against
    `teleop sim spot-api` (started first)."""

    def __init__(self, spec: RunSpec, pedal_path: str, state_dir: Path, network=None):
        from teleop_server.serve import free_port

        self.spot_api = SpotApiProcess(state_dir, SPOT_CREDENTIALS) if spec.robot == "spot" else None
        self.port = free_port()
        self.token = secrets.token_urlsafe(8)
        self.url = f"http://127.0.0.1:{self.port}"
        cmd = [
            sys.executable,
            "-m",
            "teleop_server.cli",
            "serve",
            "--exit-with-parent",  # a killed benchmark leaves no server taking a core
            "--http",
            "--host",
            "127.0.0.1",
            "--port",
            str(self.port),
            f"--token={self.token}",  # a token may begin with "-"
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
        ]
        env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
        self.record_dir = state_dir / "record" if spec.record else None
        if self.record_dir is not None:
            cmd += ["--record", str(self.record_dir)]
        if spec.audio:
            cmd += ["--audio", "--microphone", "test-bursts"]
        if network is not None:  # relay-only: the robot through the impaired link, pages straight to TURN
            cmd += ["--relay-only", "--turn", network.robot_turn, "--page-turn", network.turn.url]
            env["TELEOP_TURN_SECRET"] = network.turn.secret
        if self.spot_api is not None:
            cmd += ["--robot", "spot", "--camera", "test-pattern", "--robot-option", "hostname=127.0.0.1"]
            cmd += ["--robot-option", f"port={self.spot_api.port}", "--robot-option", f"ca={self.spot_api.ca}"]
            env.update(SPOT_CREDENTIALS)
        self.log = open(state_dir / "server.log", "w")
        self.proc = subprocess.Popen(cmd, stdout=self.log, stderr=subprocess.STDOUT, env=env)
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

    def get(self, path: str) -> dict:
        import httpx

        return httpx.get(f"{self.url}{path}", headers={"Authorization": f"Bearer {self.token}"}, timeout=30).json()

    def stop(self) -> dict:
        """Stop the server (and the Spot API sim); the sim's arm timing, if there was one."""
        if self.proc.poll() is None:
            self.proc.terminate()  # uvicorn stops as gracefully on SIGTERM as on Ctrl-C
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        self.log.close()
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


def _regrip_window(now: float, t0: float) -> bool:
    """The grip released (then pressed again) before the start and shortly before each
    step, as an operator re-grips: the arm engages only on a fresh press, so a hold in
    between (a late heartbeat on a loaded machine) costs one step, not the run."""
    if now < t0 - 0.5:
        return True
    to_next = STEP_PERIOD - ((now - t0) % STEP_PERIOD) if now >= t0 else t0 + STEP_PERIOD - now
    return 0.2 < to_next <= 0.35


def _hand_at(t: float, t0: float) -> np.ndarray:
    return HAND0 + (STEP if int((t - t0) / STEP_PERIOD) % 2 else 0.0)


async def _python_client(server: Server, spec: RunSpec, progress) -> dict:
    from teleop_clients.python_client import TeleopClient, hand

    c = TeleopClient(server.url, server.token, name="bench")
    await c.connect()
    await asyncio.wait_for(c.first_frame.wait(), 30)
    head = {"p": [0.0, 1.6, 0.0], "q": [0.0, 0.0, 0.0, 1.0]}
    steps, t0 = [], time.time() + 1.0
    last_phase = 0
    end = t0 + spec.seconds
    period = 1.0 / POSE_RATE
    next_t = time.time()
    while True:
        now = time.time()
        if now >= end:
            break
        phase = int((now - t0) / STEP_PERIOD) if now >= t0 else 0
        if now >= t0 and phase != last_phase:
            steps.append(now)
            last_phase = phase
        grip = 0.0 if _regrip_window(now, t0) else 1.0
        c.send_pose(right=hand(_hand_at(now, t0) if now >= t0 else HAND0, grip=grip), head=head)
        progress(now - t0)
        next_t += period
        await asyncio.sleep(max(0.0, next_t - time.time()))
    decoded = c.decoded
    await asyncio.sleep(0.3)  # the last frame reports
    raw = await asyncio.get_running_loop().run_in_executor(None, server.get, "/api/latency")
    await c.close()
    return {"steps": steps, "decoded": decoded, "client_pids": [os.getpid()], "raw": raw}


def _browser_client(server: Server, spec: RunSpec, progress, log_dir: Path) -> dict:
    from teleop_clients.browser_operator import BrowserOperator

    with BrowserOperator(log_path=log_dir / "browser.log") as b:
        # A small window: the emulated headset renders on the CPU (SwiftShader) and would
        # otherwise take the cores the server needs; a real headset decodes and draws on its own.
        # One machine, one wall clock: the page need not estimate the server's over the link.
        b.open(url=f"{server.url}/?token={server.token}&clock=shared", xr=True, width=640, height=360)
        b.wait_video(frames=10, timeout_ms=60000)
        b.enter_vr(timeout_ms=60000)
        b.controller(hand="right", position=HAND0.tolist(), quaternion=[0, 0, 0, 1], buttons={"squeeze": 0})
        if spec.audio:  # the robot's bursts heard, the page's own bursts sent
            b.wait_for(expr="teleop.audio.playing", ms=20000, timeout=30)
            b.eval(expr="teleop.audioBench.start()")
        # The eyes' picture at the first frame with the ghost clearly ahead of the arm.
        b.eval(expr="(() => { window.__ghostPicture = teleop.ghostSnapshot(0.5); return 1; })()")
        xr0 = b.eval(expr="teleop.xrFrames")["value"]
        pids = [b.proc.pid] + _descendants(b.proc.pid)
        cpu0 = {p: _cpu_seconds(p) for p in pids}
        steps, t0 = [], time.time() + 1.0
        end = t0 + spec.seconds
        phase_done = 0
        squeeze = 0
        while time.time() < end:
            now = time.time()
            want = 0 if _regrip_window(now, t0) else 1
            if want != squeeze:
                b.controller(hand="right", buttons={"squeeze": want})
                squeeze = want
            phase = int((now - t0) / STEP_PERIOD) if now >= t0 else 0
            if phase != phase_done:
                b.controller(hand="right", position=_hand_at(now, t0).tolist())
                steps.append(now)
                phase_done = phase
            progress(now - t0)
            time.sleep(0.02)
        state = b.state()
        cpu = sum(_cpu_seconds(p) - cpu0.get(p, 0.0) for p in pids)
        audio = b.eval(expr="teleop.audioBench.stop()")["value"] if spec.audio else None
        ghost_steps = b.eval(expr="teleop.ghost.steps")["value"]
        picture = b.eval(
            expr="Promise.race([window.__ghostPicture, new Promise((r) => setTimeout(() => r(null), 2000))])"
        )["value"]
        time.sleep(0.3)  # the last frame reports
        raw = server.get("/api/latency")
    return {
        "audio": audio,
        "ghost_steps": ghost_steps,
        "ghost_picture": picture,
        "steps": steps,
        "decoded": state["stats"]["framesDecoded"],
        "client_cpu_s": cpu,
        "client_pids": pids,
        "xr_frames": state["xrFrames"] - xr0,
        "raw": raw,
    }


# -- analysis ------------------------------------------------------------------------


def _ms(values) -> dict:
    v = [x for x in values if x is not None and np.isfinite(x)]
    out = percentiles(v)
    out["n"] = len(v)
    return out


def analyse(spec: RunSpec, raw: dict, client: dict, steps_wall, emulator_sent: dict, cpu: dict, seconds: float) -> dict:
    cols = raw["frame_columns"]
    rows = [dict(zip(cols, r)) for r in raw["frames"]]
    ok = [r for r in rows if r["presented"] is not None]

    def d(a, b):
        return [(r[b] - r[a]) * 1e3 if r.get(a) is not None and r.get(b) is not None else None for r in ok]

    stages = {
        "render": [r["render_ms"] for r in ok],
        "remap": [r["remap_ms"] for r in ok],
        "convert": d("rendered", "converted"),
        "queue": d("converted", "encode_start"),
        "encode": d("encode_start", "encode_end"),
    }
    if spec.client == "browser":
        # Chromium's receiveTime is not on the page's clock, so network and jitter buffer
        # are one stage: encoded -> handed to the compositor, less the decode time.
        stages["network_jitter_buffer"] = [
            (r["presentation"] - r["encode_end"] - (r["processing"] or 0.0)) * 1e3
            if r["presentation"] and r["encode_end"]
            else None
            for r in ok
        ]
        stages["decode"] = [r["processing"] * 1e3 if r["processing"] is not None else None for r in ok]
        stages["present"] = d("presentation", "presented")
    else:
        stages["network_decode"] = d("encode_end", "presented")
    out = {
        "spec": asdict(spec),
        "name": spec.name,
        "glass_to_glass_ms": _ms(d("capture", "presented")),
        "frame_ready_to_photon_ms": _ms(d("rendered", "presented")),
        "stages_ms": {k: _ms(v) for k, v in stages.items()},
    }
    # Control: created at the client -> arrived -> commanded -> applied at a physics step.
    applied = np.array(raw["arm_applied"]) if raw["arm_applied"] else np.zeros((0, 2))
    created_arrived, arrived_cmd, arrived_applied = [], [], []
    for created, arrived, commanded in raw["control"]:
        created_arrived.append((arrived - created) * 1e3)
        arrived_cmd.append((commanded - arrived) * 1e3)
        if len(applied):
            k = np.searchsorted(applied[:, 0], commanded, side="right") - 1
            if k >= 0 and commanded - applied[k, 0] < 0.005:
                arrived_applied.append((applied[k, 1] - arrived) * 1e3)
    out["control_ms"] = {
        "created_to_arrived": _ms(created_arrived),
        "arrived_to_commanded": _ms(arrived_cmd),
        "arrived_to_applied": _ms(arrived_applied),
    }
    if spec.robot == "spot":
        # Over the Spot API "applied" is the robot accepting the trajectory (the RPC's
        # answer); the sim also says when each one arrived.
        received = np.array(sorted(raw.get("spot_api_arm_received", [])))
        to_received = []
        for asked, accepted in applied:
            k = int(np.searchsorted(received, asked))
            if k < len(received) and received[k] <= accepted:
                to_received.append((received[k] - asked) * 1e3)
        out["control_ms"]["commanded_to_spot_api_received"] = _ms(to_received)
    out["data_channel_one_way_ms"] = _ms(raw["pose_one_way_ms"])
    # Motion to photon: a controller step -> the first presented frame captured after the arm set off.
    onsets = sorted(raw["arm_onsets"])
    mtp, to_moving, to_capture, to_photon = [], [], [], []
    by_capture = sorted(ok, key=lambda r: r["capture"])
    caps = np.array([r["capture"] for r in by_capture])
    for ts in steps_wall:
        later = [o for o in onsets if ts < o < ts + 1.0]
        if not later:
            continue
        to_moving.append((later[0] - ts) * 1e3)
        k = int(np.searchsorted(caps, later[0]))
        if k < len(by_capture) and spec.robot == "sim":  # the test pattern does not show the arm
            frame = by_capture[k]
            mtp.append((frame["presented"] - ts) * 1e3)
            to_capture.append((frame["capture"] - later[0]) * 1e3)
            to_photon.append((frame["presented"] - frame["capture"]) * 1e3)
    out["motion_to_photon_ms"] = _ms(mtp)
    if "ghost_steps" in client:
        # Motion to ghost: the same controller steps -> the page's XR frame that drew the
        # ghost there (the page's own frame timestamps; one machine, one clock).
        seen = sorted((g["seen"], g["drawn"], g["previous"]) for g in client["ghost_steps"] if g.get("drawn"))
        to_ghost, within_frame, next_frame = [], [], 0
        for ts in steps_wall:
            later = [g for g in seen if ts * 1e3 - 50.0 <= g[0] < ts * 1e3 + 500.0]
            if later:
                to_ghost.append(later[0][1] - ts * 1e3)
                within_frame.append(later[0][1] - later[0][0])
                next_frame += later[0][2] < ts * 1e3  # the frame before it began before the step
        out["motion_to_ghost_ms"] = _ms(to_ghost)
        out["ghost_frame_to_drawn_ms"] = _ms(within_frame)
        out["ghost_in_next_xr_frame"] = [next_frame, len(to_ghost)]
        out["xr_fps"] = client.get("xr_frames", 0) / seconds
    # Its parts: the sample's way to the arm and the arm's jerk-limited start (joint speed
    # past 0.05 rad/s), waiting for the next camera frame, and that frame's glass-to-glass.
    out["motion_to_photon_stages_ms"] = {
        "step_to_arm_moving": _ms(to_moving),
        "arm_moving_to_next_capture": _ms(to_capture),
        "capture_to_photon": _ms(to_photon),
    }
    # Pedal: frame written to the pty -> the control loop's first base command with it.
    pedal = [
        (used - emulator_sent[seq]) * 1e3
        for seq, used in raw["pedal_used"]
        if seq in emulator_sent and 0 <= used - emulator_sent[seq] < 1.0
    ]
    out["pedal_to_base_command_ms"] = _ms(pedal)
    presented_numbers = {r["number"] for r in ok}
    out["delivered_fps"] = len(presented_numbers) / seconds
    out["camera_fps"] = raw["camera_frames_in_run"] / seconds
    out["dropped_frames"] = max(0, raw["camera_frames_in_run"] - len(presented_numbers))
    out["encoded_kbit_per_s"] = sum(r["bytes"] for r in ok) * 8 / 1e3 / seconds
    out["cpu_percent"] = cpu
    out["control_tick_ms"] = _ms(raw["control_tick_ms"])
    if spec.audio and client.get("audio"):
        heard_ms, sent_ms = client["audio"]["heard"], client["audio"]["sent"]
        out["mouth_to_ear_ms"] = {
            "robot_to_page": _ms(_first_after([t * 1e3 for t in raw.get("audio_bursts", [])], heard_ms)),
            "page_to_robot": _ms(_first_after(sent_ms, [t * 1e3 for t in raw.get("voice_onsets", [])])),
        }
    return out


def _first_after(sent: list, heard: list, within_ms: float = 800.0) -> list:
    """For each sound sent, how long until it was first heard (ms); unheard ones left out."""
    heard = sorted(heard)
    out = []
    for t in sent:
        k = int(np.searchsorted(heard, t))
        if k < len(heard) and heard[k] - t < within_ms:
            out.append(heard[k] - t)
    return out


FREEZE_S = 0.2  # a gap between shown frames this long is a freeze


def _network_figures(raw: dict, network: TestNetwork, link: dict, start: float, wall: float) -> dict:
    """Freezes, false holds and what the link did, for a run over the test network."""
    cols = raw["frame_columns"]
    shown = sorted(r[cols.index("presented")] for r in raw["frames"] if r[cols.index("presented")] is not None)
    if shown and start + wall > shown[-1]:
        shown.append(start + wall)  # a picture frozen until the run's end is a freeze too
    gaps = np.diff(shown) if len(shown) > 1 else np.zeros(0)
    freezes = gaps[gaps > FREEZE_S]
    outage = None
    if network.outage_at is not None:
        outage = (network.outage_at, network.outage_at + network.profile.outage_s)
    lost = [t for t, kind in raw.get("link_events", []) if kind == "operator_lost" and t >= start]
    # A hold during an outage (or within a second after it, the link's backlog) is real;
    # any other is false: the heartbeat rule stopped the robot on jitter or a loss burst.
    real = [t for t in lost if outage and outage[0] <= t <= outage[1] + 1.0]
    links = [x for x in raw.get("links", []) if x]
    return {
        "profile": network.profile.name,
        "summary": network.profile.summary,
        "freezes": int(len(freezes)),
        "longest_freeze_ms": float(gaps.max() * 1e3) if len(gaps) else None,
        "false_holds": len(lost) - len(real),
        "outage_holds": len(real),
        "hold_after_outage_ms": (real[0] - outage[0]) * 1e3 if real and outage else None,
        "link": link,
        "adaptation": links[-1] if links else None,
        "frame_gaps_s": [[t, float(g)] for t, g in zip(shown[1:], gaps)],
        "outage": outage,
    }


def run_one(spec: RunSpec, out_dir: Path, progress_bar=None) -> dict:
    from pedal.emulator import PROFILES, PedalEmulator

    work = Path(tempfile.mkdtemp(prefix="teleop-latency-"))
    emu = PedalEmulator(PROFILES["sweep"], rate_hz=100.0, link=work / "pedal").start()
    network = TestNetwork(spec.network) if spec.network else None
    try:
        server = Server(spec, str(work / "pedal"), work, network)
    except Exception:
        if network is not None:
            network.stop()
        raise
    try:
        cpu0 = {"server": _cpu_seconds(server.proc.pid), "client": _cpu_seconds(os.getpid())}
        frames0 = server.get("/api/status")["video"]["frames"]
        t_start = time.time()

        def progress(elapsed):
            if network is not None:
                network.during(elapsed, spec.seconds)
            whole = int(min(spec.seconds, max(0.0, elapsed)))
            if progress_bar is not None and whole != progress_bar.n:
                progress_bar.update(whole - progress_bar.n)

        if spec.client == "python":
            client = asyncio.run(_python_client(server, spec, progress))
        else:
            client = _browser_client(server, spec, progress, work)
        wall = time.time() - t_start
        raw = client.pop("raw")
        raw["camera_frames_in_run"] = server.get("/api/status")["video"]["frames"] - frames0
        cpu = {"server": 100 * (_cpu_seconds(server.proc.pid) - cpu0["server"]) / wall}
        if spec.client == "python":
            cpu["client (python)"] = 100 * (_cpu_seconds(os.getpid()) - cpu0["client"]) / wall
        else:
            cpu["client (node + chromium)"] = 100 * client["client_cpu_s"] / wall
        sent = dict(emu.sent_at)
    finally:
        robot_timing = server.stop()
        emu.close()
        link_summary = network.stop() if network is not None else None
    if spec.robot == "spot":  # the arm moves in the Spot API's process: its own record
        raw["arm_onsets"] = robot_timing.get("arm_onsets", [])
        raw["spot_api_arm_received"] = robot_timing.get("arm_received", [])
    result = analyse(spec, raw, client, client["steps"], sent, cpu, wall)
    if network is not None:
        result["network"] = _network_figures(raw, network, link_summary, t_start, wall)
    if server.record_dir is not None:
        written = sum(p.stat().st_size for p in server.record_dir.glob("*/*.mcap"))
        result["record_bytes_per_min"] = 60.0 * written / wall
    (out_dir / "raw").mkdir(parents=True, exist_ok=True)
    picture = client.pop("ghost_picture", None)
    if picture:
        (out_dir / f"ghost_{spec.name}.png").write_bytes(base64.b64decode(picture.split(",", 1)[1]))
    (out_dir / "raw" / f"{spec.name}.json").write_text(json.dumps({"raw": raw, "client": client}, default=float))
    return result


# -- the benchmark -------------------------------------------------------------------


def plan(
    quick: bool,
    matrix: bool,
    clients,
    baseline: bool,
    seconds: float | None,
    playout_compare: bool = False,
    robots=("sim",),
    record: bool = False,
    networks=(),
    audio: bool = False,
) -> list[RunSpec]:
    secs = seconds or (5.0 if quick else 20.0)
    specs = []
    if matrix:
        for codec in ("h264", "vp8"):
            for eye in (480, 960):
                for fps in (30.0, 60.0):
                    specs.append(RunSpec("python", codec, eye, fps, "low-latency", secs))
        networks = tuple(networks) or ("good-4g", "poor-4g", "outage")
    for network in networks:  # ours and plain aiortc through the same link, one after the other
        for client in clients:
            specs.append(RunSpec(client, "h264", 960, 30.0, "low-latency", secs, network=network))
            if baseline:
                specs.append(RunSpec(client, "h264", 960, 30.0, "aiortc-default", secs, network=network))
    for client in clients:
        specs.append(RunSpec(client, "h264", 960, 30.0, "low-latency", secs))
        if record:  # the same run with the recording on, next to it
            specs.append(RunSpec(client, "h264", 960, 30.0, "low-latency", secs, record=True))
        if audio and client == "browser":  # the same run with two-way audio, next to it
            specs.append(RunSpec(client, "h264", 960, 30.0, "low-latency", secs, audio=True))
        if playout_compare and client == "browser":
            specs.append(RunSpec(client, "h264", 960, 30.0, "low-latency", secs, playout_delay="browser"))
        if baseline:
            specs.append(RunSpec(client, "h264", 960, 30.0, "aiortc-default", secs))
        for robot in robots:
            if robot != "sim":
                specs.append(RunSpec(client, "h264", 960, 30.0, "low-latency", secs, robot=robot))
    return specs


def run(
    quick: bool = False,
    out_dir: Path | None = None,
    matrix: bool = False,
    clients=("python", "browser"),
    baseline: bool = True,
    seconds: float | None = None,
    playout_compare: bool = False,
    robots=("sim",),
    record: bool = False,
    networks=(),
    only_networks: bool = False,
    audio: bool = False,
) -> dict:
    from tqdm import tqdm

    out_dir = Path(out_dir or "results/latency")
    out_dir.mkdir(parents=True, exist_ok=True)
    results = []
    specs = plan(quick, matrix, clients, baseline, seconds, playout_compare, robots, record, networks, audio)
    if only_networks:
        specs = [s for s in specs if s.network]
    for spec in specs:
        with tqdm(total=int(spec.seconds), desc=spec.name, unit="s", mininterval=1.0) as bar:
            results.append(run_one(spec, out_dir, bar))
    (out_dir / "latency.json").write_text(json.dumps(results, indent=1, default=float) + "\n")
    (out_dir / "latency.md").write_text(report(results))
    _plots(results, out_dir)
    _network_plots(results, out_dir)
    return flatten(results)


def flatten(results: list[dict]) -> dict:
    flat = {}
    for r in results:
        n = r["name"]
        for k in ("p50", "p95", "p99", "n"):
            flat[f"{n}.g2g_ms_{k}"] = r["glass_to_glass_ms"][k]
        flat[f"{n}.frame_ready_to_photon_ms_p50"] = r["frame_ready_to_photon_ms"]["p50"]
        flat[f"{n}.control_arrived_to_applied_ms_p99"] = r["control_ms"]["arrived_to_applied"]["p99"]
        flat[f"{n}.data_channel_one_way_ms_p95"] = r["data_channel_one_way_ms"]["p95"]
        flat[f"{n}.motion_to_photon_ms_p50"] = r["motion_to_photon_ms"]["p50"]
        if "motion_to_ghost_ms" in r:
            flat[f"{n}.motion_to_ghost_ms_p50"] = r["motion_to_ghost_ms"]["p50"]
            flat[f"{n}.motion_to_ghost_ms_p95"] = r["motion_to_ghost_ms"]["p95"]
        for k in ("p50", "p95", "p99"):
            flat[f"{n}.step_to_arm_moving_ms_{k}"] = r["motion_to_photon_stages_ms"]["step_to_arm_moving"][k]
        if "commanded_to_spot_api_received" in r["control_ms"]:
            received = r["control_ms"]["commanded_to_spot_api_received"]
            flat[f"{n}.commanded_to_spot_api_received_ms_p50"] = received["p50"]
        flat[f"{n}.pedal_to_base_ms_p50"] = r["pedal_to_base_command_ms"]["p50"]
        flat[f"{n}.delivered_fps"] = r["delivered_fps"]
        if "record_bytes_per_min" in r:
            flat[f"{n}.record_bytes_per_min"] = r["record_bytes_per_min"]
        for way, m in r.get("mouth_to_ear_ms", {}).items():
            flat[f"{n}.mouth_to_ear_{way}_ms_p50"] = m["p50"]
            flat[f"{n}.mouth_to_ear_{way}_ms_p95"] = m["p95"]
        flat[f"{n}.camera_fps"] = r["camera_fps"]
        if "network" in r:
            net = r["network"]
            flat[f"{n}.freezes"] = net["freezes"]
            flat[f"{n}.longest_freeze_ms"] = net["longest_freeze_ms"] or 0.0
            flat[f"{n}.false_holds"] = net["false_holds"]
            if net["hold_after_outage_ms"] is not None:
                flat[f"{n}.hold_after_outage_ms"] = net["hold_after_outage_ms"]
    return flat


def _fmt(p: dict) -> str:
    return f"{p['p50']:.1f} / {p['p95']:.1f} / {p['p99']:.1f} (n={p['n']})" if p["n"] else "-"


def report(results: list[dict]) -> str:
    lines = [
        "| run | glass-to-glass p50 / p95 / p99 ms | frame ready -> photon p50 | motion-to-photon p50 | "
        "sample -> actuator p99 | data channel p95 | pedal -> base p50 | fps camera / delivered | CPU % |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in results:
        cpu = ", ".join(f"{k} {v:.0f}" for k, v in r["cpu_percent"].items())
        lines.append(
            f"| {r['name']} | {_fmt(r['glass_to_glass_ms'])} | {r['frame_ready_to_photon_ms']['p50']:.1f} | "
            f"{r['motion_to_photon_ms']['p50']:.0f} | {r['control_ms']['arrived_to_applied']['p99']:.2f} | "
            f"{r['data_channel_one_way_ms']['p95']:.1f} | {r['pedal_to_base_command_ms']['p50']:.2f} | "
            f"{r['camera_fps']:.1f} / {r['delivered_fps']:.1f} | {cpu} |"
        )
    lines += [
        "",
        "Motion-to-photon, its parts (p50 ms): controller step -> arm moving -> next camera frame -> photon",
        "",
    ]
    lines += ["| run | step -> arm moving | -> next capture | -> photon |", "| --- | --- | --- | --- |"]
    for r in results:
        m = r.get("motion_to_photon_stages_ms", {})
        cells = [
            f"{m[k]['p50']:.0f}" if m.get(k, {}).get("n") else "-"
            for k in ("step_to_arm_moving", "arm_moving_to_next_capture", "capture_to_photon")
        ]
        lines.append(f"| {r['name']} | " + " | ".join(cells) + " |")
    ghosts = [r for r in results if "motion_to_ghost_ms" in r]
    if ghosts:
        lines += [
            "",
            "The gripper's ghost in the headset page (p50 / p95 / p99 ms): controller step -> the XR frame "
            "that drew the ghost there, beside motion-to-photon from the same steps; and the XR frame's "
            "own time -> its ghost drawn",
            "",
            "| run | motion-to-ghost | motion-to-photon | XR frame -> ghost drawn | in the first XR frame "
            "after the step | XR frames/s |",
            "| --- | --- | --- | --- | --- | --- |",
        ]
        for r in ghosts:
            first, n = r["ghost_in_next_xr_frame"]
            lines.append(
                f"| {r['name']} | {_fmt(r['motion_to_ghost_ms'])} | {_fmt(r['motion_to_photon_ms'])} | "
                f"{_fmt(r['ghost_frame_to_drawn_ms'])} | {first} of {n} | {r['xr_fps']:.1f} |"
            )
    lines += [
        "",
        "The arm's way (p50 / p95 / p99 ms): controller step -> the arm setting off in the sim; sample "
        "arrived -> applied (in-process: in the actuators; over the Spot API: the robot accepted the "
        "trajectory); commanded -> the Spot API received it",
        "",
        "| run | step -> arm moving | arrived -> applied | commanded -> Spot API received | control tick |",
        "| --- | --- | --- | --- | --- |",
    ]
    for r in results:
        c = r["control_ms"]
        spot = _fmt(c["commanded_to_spot_api_received"]) if "commanded_to_spot_api_received" in c else "-"
        lines.append(
            f"| {r['name']} | {_fmt(r['motion_to_photon_stages_ms']['step_to_arm_moving'])} | "
            f"{_fmt(c['arrived_to_applied'])} | {spot} | {_fmt(r['control_tick_ms'])} |"
        )
    networked = [r for r in results if "network" in r]
    if networked:
        lines += [
            "",
            "Over the test network (relay-only through coturn, the robot's uplink impaired; a freeze is a gap "
            f"of more than {FREEZE_S * 1e3:.0f} ms between shown frames)",
            "",
            "| run | link | g2g p50 / p95 ms | fps delivered | freezes (longest ms) | false holds | "
            "outage -> hold ms | sample -> actuator p99 | data channel p95 | sent kbit/s | adapted to |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
        ]
        for r in networked:
            net, g = r["network"], r["glass_to_glass_ms"]
            a = net.get("adaptation") or {}
            adapted = f"{a.get('target_kbps', '-')} kbit/s, {a.get('fps', '-')} fps x{a.get('scale', 1)}" if a else "-"
            hold = f"{net['hold_after_outage_ms']:.0f}" if net["hold_after_outage_ms"] is not None else "-"
            longest = f"{net['longest_freeze_ms']:.0f}" if net["longest_freeze_ms"] is not None else "-"
            lines.append(
                f"| {r['name']} | {net['summary']} | {g['p50']:.0f} / {g['p95']:.0f} | {r['delivered_fps']:.1f} | "
                f"{net['freezes']} ({longest}) | {net['false_holds']} | {hold} | "
                f"{r['control_ms']['arrived_to_applied']['p99']:.2f} | {r['data_channel_one_way_ms']['p95']:.0f} | "
                f"{r['encoded_kbit_per_s']:.0f} | {adapted} |"
            )
    heard = [r for r in results if "mouth_to_ear_ms" in r]
    if heard:
        lines += [
            "",
            "Two-way audio (`--audio`): mouth-to-ear one way (p50 / p95 / p99 ms), each direction",
            "",
            "| run | robot -> page | page -> robot |",
            "| --- | --- | --- |",
        ]
        for r in heard:
            m = r["mouth_to_ear_ms"]
            lines.append(f"| {r['name']} | {_fmt(m['robot_to_page'])} | {_fmt(m['page_to_robot'])} |")
    recorded = [r for r in results if "record_bytes_per_min" in r]
    if recorded:
        lines += ["", "The record (`--record`): bytes written per minute", "", "| run | MB / min |", "| --- | --- |"]
        lines += [f"| {r['name']} | {r['record_bytes_per_min'] / 1e6:.1f} |" for r in recorded]
    lines += ["", "Stages (p50 ms):", ""]
    names = sorted({k for r in results for k in r["stages_ms"]}, key=lambda k: STAGE_ORDER.index(k))
    lines.append("| run | " + " | ".join(names) + " |")
    lines.append("| --- |" + " --- |" * len(names))
    for r in results:
        vals = [
            f"{r['stages_ms'][k]['p50']:.1f}" if k in r["stages_ms"] and r["stages_ms"][k]["n"] else "-" for k in names
        ]
        lines.append(f"| {r['name']} | " + " | ".join(vals) + " |")
    return "\n".join(lines) + "\n"


STAGE_ORDER = [
    "render",
    "remap",
    "convert",
    "queue",
    "encode",
    "network_decode",
    "network_jitter_buffer",
    "decode",
    "present",
]


def _network_plots(results: list[dict], out_dir: Path) -> None:
    """One picture per link profile: glass-to-glass over the run and the gaps between
    shown frames, ours beside plain aiortc, the outage shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    by_profile: dict[str, list[dict]] = {}
    for r in results:
        if "network" in r:
            by_profile.setdefault(r["network"]["profile"], []).append(r)
    for name, runs in by_profile.items():
        fig, (top, bottom) = plt.subplots(2, 1, figsize=(9, 6), dpi=110, sharex=True)
        for r in runs:
            doc = json.loads((out_dir / "raw" / f"{r['name']}.json").read_text())["raw"]
            cols = doc["frame_columns"]
            rows = sorted(
                (x[cols.index("presented")], (x[cols.index("presented")] - x[cols.index("capture")]) * 1e3)
                for x in doc["frames"]
                if x[cols.index("presented")] is not None
            )
            if not rows:
                continue
            t0 = rows[0][0]
            label = "ours" if r["spec"]["pipeline"] == "low-latency" else "plain aiortc"
            label += f" ({r['spec']['client']})"
            top.plot([t - t0 for t, _ in rows], [g for _, g in rows], ".", ms=2, label=label)
            gaps = r["network"]["frame_gaps_s"]
            bottom.plot([t - t0 for t, _ in gaps], [g * 1e3 for _, g in gaps], ".", ms=3, label=label)
            outage = r["network"]["outage"]
            if outage:
                for ax in (top, bottom):
                    ax.axvspan(outage[0] - t0, outage[1] - t0, color="red", alpha=0.08)
        top.set_ylabel("glass-to-glass (ms)")
        top.set_yscale("log")
        top.set_title(f"Over the test network: {name} ({runs[0]['network']['summary']})")
        top.legend(fontsize=7)
        bottom.axhline(FREEZE_S * 1e3, color="grey", lw=0.6, ls="--")
        bottom.set_ylabel("gap between shown frames (ms)")
        bottom.set_xlabel("s into the run")
        for ax in (top, bottom):
            ax.grid(alpha=0.3)
        fig.tight_layout()
        fig.savefig(out_dir / f"network_{name}.png")
        plt.close(fig)


def _plots(results: list[dict], out_dir: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    raw_dir = out_dir / "raw"
    fig, ax = plt.subplots(figsize=(9, 4.8), dpi=110)
    data, labels = [], []
    for r in results:
        doc = json.loads((raw_dir / f"{r['name']}.json").read_text())["raw"]
        cols = doc["frame_columns"]
        g = [
            (x[cols.index("presented")] - x[cols.index("capture")]) * 1e3
            for x in doc["frames"]
            if x[cols.index("presented")] is not None
        ]
        if g:
            data.append(g)
            labels.append(r["name"].replace("-h264", "\nh264"))
    if data:
        ax.boxplot(data, showfliers=False)
        ax.set_xticks(range(1, len(labels) + 1), labels, fontsize=7)
    ax.set_ylabel("glass-to-glass (ms)")
    ax.set_title("Glass-to-glass latency, sim running (boxes: p25-p75, whiskers 1.5 IQR)")
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(out_dir / "latency_distribution.png")
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(9, 4.8), dpi=110)
    bottoms = np.zeros(len(results))
    colours = plt.get_cmap("tab10")
    for i, stage in enumerate(STAGE_ORDER):
        vals = np.array(
            [
                r["stages_ms"].get(stage, {}).get("p50", np.nan) if r["stages_ms"].get(stage, {}).get("n") else 0.0
                for r in results
            ],
            float,
        )
        vals = np.nan_to_num(vals)
        if not vals.any():
            continue
        ax.bar(range(len(results)), vals, bottom=bottoms, label=stage, color=colours(i % 10))
        bottoms += vals
    ax.set_xticks(range(len(results)), [r["name"].replace("-h264", "\nh264") for r in results], fontsize=7)
    ax.set_ylabel("ms (median per stage)")
    ax.set_title("Where glass-to-glass goes")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(out_dir / "latency_stages.png")
    plt.close(fig)

    ghosts = [r for r in results if r.get("motion_to_ghost_ms", {}).get("n")]
    if ghosts:
        fig, ax = plt.subplots(figsize=(7, 4.2), dpi=110)
        x = np.arange(len(ghosts))
        for k, (key, label) in enumerate((("motion_to_ghost_ms", "ghost"), ("motion_to_photon_ms", "video"))):
            p50 = np.array([r[key]["p50"] if r[key]["n"] else np.nan for r in ghosts])
            p95 = np.array([r[key]["p95"] if r[key]["n"] else np.nan for r in ghosts])
            ax.bar(x + (k - 0.5) * 0.38, p50, 0.38, yerr=[np.zeros_like(p50), p95 - p50], capsize=4, label=label)
        ax.axhline(1000 / 72, color="k", ls="--", lw=1, label="one headset frame (72 Hz)")
        ax.set_xticks(x, [r["name"].replace("-h264", "\nh264") for r in ghosts], fontsize=7)
        ax.set_ylabel("controller step -> shown (ms): p50, bar to p95")
        ax.set_title("Motion-to-ghost against motion-to-photon")
        ax.legend(fontsize=8)
        ax.grid(axis="y", alpha=0.3)
        fig.tight_layout()
        fig.savefig(out_dir / "motion_to_ghost.png")
        plt.close(fig)

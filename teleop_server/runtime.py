"""The running stack behind the web server: robot, video, control loop, clients.

Created and torn down by the app's lifespan; every part that has a thread is
started and stopped here, in order, so Ctrl-C leaves the robot stopped.
"""

from __future__ import annotations

import asyncio
import logging
import sys
import time

from teleop_hardware import registry
from teleop_hardware.camera import StereoCamera
from teleop_hardware.input_device import InputDevice
from teleop_hardware.robot import Robot
from teleop_server.arm_preview import ArmPreview
from teleop_server.assembly import (
    configure_transport,
    make_arm_process,
    make_audio,
    make_camera,
    make_inputs,
    make_pose_link,
    make_robot,
)
from teleop_server.config import ServerConfig
from teleop_server.console import ConsoleHub
from teleop_server.control_loop import ControlLoop
from teleop_server.estop import EStopLatch, ResetRefused
from teleop_server.fleet_host import make_fleet_link
from teleop_server.operators import ControlArbiter
from teleop_server.peer_session import PeerSession
from teleop_webrtc.patches import PATCHES
from teleop_webrtc.video_track import FrameSource

log = logging.getLogger(__name__)

GIL_SWITCH_INTERVAL = 0.0005  # s
LISTEN_PERIOD = 0.02  # s between "still reading" marks for the control loop's watchdog
WATCH_PERIOD = 0.1  # s between the loop watchdog's checks
SESSION_CLOSE_TIMEOUT = 5.0  # s a session may take to close when the server stops
# Long enough that a loaded machine's late ticks are not called dead; the heartbeat and
# frame-age rules hold the robot much sooner.
LOOP_SILENCE = 2.0  # s without a control tick: the control loop has stopped
CAMERA_SILENCE = 2.0  # s without a camera frame: the camera has stopped
# Faults that do not hold the operator: a stopped camera holds through the frame age
# already, and a timeline that cannot be written changes nothing the robot does.
NOT_HOLDING = frozenset({"camera", "timeline"})
NOT_STOPPING = frozenset({"timeline"})


class SessionLimit(Exception):
    """Too many sessions (or too many not yet connected): the caller answers 429."""


def _log_failure(future, what: str) -> None:
    if future.exception() is not None:
        log.error("%s failed: %s", what, future.exception())


def _tell_failure(task: asyncio.Future, session: PeerSession, what: str) -> None:
    if not task.cancelled() and task.exception() is not None:
        session.send({"type": "error", "message": f"{what}: {task.exception()}"})


class TeleopRuntime:
    """The robot, its camera, the input devices, the control loop, the operator
    arbitration, the authority and the pages' sessions, started and stopped in order."""

    def __init__(
        self,
        config: ServerConfig,
        robot: Robot | None = None,
        camera: StereoCamera | None = None,
        inputs: list[InputDevice] | None = None,
    ):
        self.config = config
        self.low_latency = configure_transport(config)
        v = config.video
        self.robot = robot or make_robot(config)
        self.camera = camera or make_camera(config, self.robot)
        self.frames = FrameSource(
            self.camera, rgb=not self.low_latency, keep_luma_every=v.keep_frames_every, projection=v.projection
        )
        from teleop_webrtc import encoder_backends, encoders

        self.encoder = encoder_backends.choose(v.encoder) if self.low_latency else None
        if self.encoder is not None:
            fell_back = self.encoder.asked not in ("auto", self.encoder.name)
            (log.warning if fell_back else log.info)("%s", self.encoder.message)
        self.record = None
        if config.foxglove_port is not None and config.record is None:
            raise ValueError("--foxglove shows the recording live: it needs --record DIR")
        if config.record is not None:
            if not (self.low_latency and v.codec == "h264"):
                raise ValueError("--record keeps the streamed H.264 itself: it needs --codec h264 (low-latency)")
            from teleop_server.mission_record import MissionRecord

            self.record = MissionRecord(self, config.record)
        PATCHES.use_encoders(
            lambda original: encoders.encoder_factory(
                original,
                self.low_latency,
                v.fps,
                self.frames.on_encoded,
                on_access_unit=self._recorded_access_unit if self.record else None,
                keyframe_wanted=self.record.keyframe_wanted if self.record else None,
                backend=self.encoder.backend if self.encoder else encoder_backends.BACKENDS["libx264"],
                intra_refresh=v.intra_refresh,
            )
        )
        self.audio, self.speaker = self._make_audio(config)  # the microphone's tap and the speaker, with --audio
        self.inputs = make_inputs(config) if inputs is None else list(inputs)
        self.estops = EStopLatch()
        self.faults: dict[str, str] = {}  # loop -> what the watchdog saw; health says 503 while any
        arm = make_arm_process(self.robot, config) if config.control.process else None
        self.control = ControlLoop(
            self.robot, arm=arm, settings=config.control, inputs=self.inputs, frame_age=self.frames.age
        )
        self.control.on_event = self._on_control_event
        self.arm_preview = ArmPreview(self.control.arm.config)
        self._preview: tuple[float, dict] | None = None
        self.arbiter = ControlArbiter()
        self.sessions: dict[str, PeerSession] = {}
        self.pose_link = make_pose_link(arm, config, self.sessions)  # with --pose-link, else None
        self.loop: asyncio.AbstractEventLoop | None = None
        self.started = 0.0
        self._tasks: list[asyncio.Task] = []  # the session reaper and the listening marks
        self.console = ConsoleHub(self)
        self.authority = None
        if config.autonomy != "none":
            from teleop_server.autonomy_link import AutonomyLink

            self.authority = AutonomyLink(
                self,
                config.autonomy,
                timeline_path=config.timeline,
                long_loss_after=config.long_loss_after,
                start_level=config.start_level,
                explore_mode=config.explore_mode,
            )

        self.fleet = make_fleet_link(self)  # the control station's link, with --station

    def _make_audio(self, config: ServerConfig):
        """The robot's microphone (tapped for the pages) and speaker, or neither without --audio."""
        if not config.audio:
            return None, None
        from teleop_webrtc.audio import MicrophoneTap

        microphone = MicrophoneTap(
            make_audio(registry.MICROPHONE, config.microphone, config.microphone_options, self.robot)
        )
        speaker_options = dict(config.speaker_options)
        if self.record is not None and config.speaker == "sim" and "wav" not in speaker_options:
            speaker_options["wav"] = str(self.record.folder / "operator_voice.wav")
        return microphone, make_audio(registry.SPEAKER, config.speaker, speaker_options, self.robot)

    # -- lifecycle -------------------------------------------------------------------
    def start(self) -> None:
        # Physics, camera, control and the network share one interpreter: a short GIL
        # switch interval (Python's default is 5 ms) keeps the 500 Hz loops on time.
        sys.setswitchinterval(GIL_SWITCH_INTERVAL)
        self.loop = asyncio.get_running_loop()
        self.robot.start()
        self.camera.start()
        for device in self.inputs:
            device.start()
        self.control.start()
        if self.record is not None:  # first: the autonomy's start is on the record
            self.record.start()
        if self.authority is not None:
            self.authority.start()
        if self.fleet is not None:
            self.fleet.start()
        self.started = time.time()
        self.console.start()
        if self.audio is not None:
            self.audio.start()
        self._tasks = [
            asyncio.ensure_future(self._reap_sessions()),
            asyncio.ensure_future(self._tell_control_we_listen()),
            asyncio.ensure_future(self._watch_loops()),
        ]
        if self.pose_link is not None:
            self._tasks.append(asyncio.ensure_future(self.pose_link.start()))

    async def _tell_control_we_listen(self) -> None:
        """Lets the control loop tell a silent operator from a server too busy to read."""
        while True:
            self.control.listening()
            await asyncio.sleep(LISTEN_PERIOD)

    def check_loops(self) -> dict[str, str]:
        """What is wrong with the control loop, the robot's own loops and the camera, now."""
        now = time.monotonic()
        faults = {}
        if now - self.control.last_tick > LOOP_SILENCE:
            faults["control"] = f"no control tick for {now - self.control.last_tick:.1f} s"
        process = self.control.arm_process
        if process is not None:
            process.supervise()
            if why := process.fault():
                faults["control process"] = why
        robot_fault = self.robot.fault()
        if robot_fault:
            faults["robot"] = robot_fault
        if self.frames.age() > CAMERA_SILENCE:
            faults["camera"] = f"no camera frame for {self.frames.age():.1f} s"
        if self.authority is not None and self.authority.handover.timeline.error:
            faults["timeline"] = self.authority.handover.timeline.error
        return faults

    async def _watch_loops(self) -> None:
        """A watchdog per loop: a loop that stops stops the base, tells the pages, and
        makes /api/health answer 503 until it runs again. It starts with the first frame."""
        while not self.frames.describe():
            await asyncio.sleep(WATCH_PERIOD)
        while True:
            await asyncio.sleep(WATCH_PERIOD)
            faults = self.check_loops()
            if faults != self.faults:
                for name, why in faults.items():
                    if name not in self.faults:
                        log.error("watchdog: %s: %s; the base stops", name, why)
                for name in set(self.faults) - set(faults):
                    log.warning("watchdog: %s runs again", name)
                self.faults = faults
                self.broadcast({"type": "faults", "faults": faults})
            # A robot or control fault holds the operator's input too (once it clears the arm
            # needs a fresh grip); a stopped camera already holds it through the frame age.
            self.control.faulted = bool(set(faults) - NOT_HOLDING)
            if set(faults) - NOT_STOPPING:
                self.robot.stop_base()

    async def _reap_sessions(self) -> None:
        """Close sessions that went silent (a page killed without a goodbye) or never connected."""
        while True:
            await asyncio.sleep(1.0)
            if self.authority is not None:
                self.authority.tick_clock()
            now = time.monotonic()
            for s in list(self.sessions.values()):
                silent = s.silent_for(now)
                if silent > self.config.session_timeout:
                    log.info("session %s (%s) silent for %.0f s: closing", s.id, s.name, silent)
                    await s.close()
                elif not s.connected and now - s.opened > self.config.pending_timeout:
                    log.info("session %s (%s) never connected: closing", s.id, s.name)
                    await s.close()

    async def wait_for_camera(self, timeout: float = 30.0) -> None:
        """Until the first stereo frame, so every client learns the lens at once."""
        deadline = time.monotonic() + timeout
        while not self.frames.describe():
            if time.monotonic() > deadline:
                why = self.camera.fault()
                raise RuntimeError(
                    f"the robot's stereo camera delivered no frame in {timeout:.0f} s" + (f": {why}" if why else "")
                )
            await asyncio.sleep(0.05)

    async def stop(self) -> None:
        """Everything stops, each part whatever the one before it did: a session that fails
        to close must not leave the control loop, the camera or the robot running."""

        def attempt(what: str, step) -> None:
            try:
                step()
            except Exception:
                log.exception("stopping %s failed; stopping the rest", what)

        attempt("the console", self.console.close)
        for task in self._tasks:
            task.cancel()
        for s in list(self.sessions.values()):
            try:
                await asyncio.wait_for(s.close(), SESSION_CLOSE_TIMEOUT)
            except Exception:
                log.exception("closing session %s failed; stopping the rest", s.name)
        if self.fleet is not None:
            attempt("the station's link", self.fleet.stop)
        if self.authority is not None:
            attempt("the autonomy", self.authority.stop)
        if self.pose_link is not None:
            attempt("the pose link", self.pose_link.close)
        attempt("the control loop", self.control.stop)
        for device in self.inputs:
            attempt(device.name, device.stop)
        attempt("the base", self.robot.stop_base)
        if self.audio is not None:
            attempt("the audio", self.audio.stop)
        if self.speaker is not None:
            attempt("the speaker", self.speaker.close)
        attempt("the camera", self.camera.stop)
        attempt("the robot", self.robot.close)
        if self.record is not None:
            attempt("the record", self.record.close)

    def _recorded_access_unit(self, encoder_id: int, video_frame, data: bytes) -> None:
        if self.record is not None:
            self.record.access_unit(encoder_id, self.frames.capture_time_of(video_frame), data)

    # -- sessions --------------------------------------------------------------------
    async def open_session(
        self, name: str, want_control: bool, client_key: str | None = None
    ) -> tuple[PeerSession, dict]:
        sessions = list(self.sessions.values())
        if len(sessions) >= self.config.max_sessions:
            raise SessionLimit(f"this server takes at most {self.config.max_sessions} sessions")
        if sum(not s.connected for s in sessions) >= self.config.max_pending_sessions:
            raise SessionLimit("too many sessions are still connecting; try again in a few seconds")
        session = PeerSession(self, self.unique_name(name), want_control, client_key)
        self.sessions[session.id] = session
        try:
            offer = await session.offer()
        except Exception:
            await session.close()
            raise
        return session, offer

    def join(self, session: PeerSession) -> bool:
        # The same page reconnecting: its old session is dead; the new one takes its place.
        for old in [
            s
            for s in self.sessions.values()
            if s is not session and session.client_key and s.client_key == session.client_key
        ]:
            was_holder = self.arbiter.is_holder(old.id)
            self.sessions.pop(old.id, None)
            self.arbiter.leave(old.id)
            session.want_control = session.want_control or was_holder
            asyncio.ensure_future(old.close())
        got = self.arbiter.join(session.client, session.want_control)
        self.control.set_holder(self.arbiter.holder)
        self.arbiter.broadcast()
        if got and self.authority is not None:
            self.authority.operator_joined(session)
        return got

    def leave(self, session: PeerSession) -> None:
        self.sessions.pop(session.id, None)
        was_holder = self.arbiter.is_holder(session.id)
        self.arbiter.leave(session.id)
        self.control.set_holder(self.arbiter.holder)
        self.arbiter.broadcast()
        if self.pose_link is not None:
            self.pose_link.close_session(session.id)
        if was_holder and self.authority is not None:
            self.authority.operator_lost(f"operator {session.name} disconnected")

    def unique_name(self, name: str) -> str:
        """A name no other session has (a suffix if needed), so the HUD and logs tell pages apart."""
        taken = {s.name for s in self.sessions.values()}
        if name not in taken:
            return name
        n = 2
        while f"{name}-{n}" in taken:
            n += 1
        return f"{name}-{n}"

    def take_control(self, client_id: str) -> None:
        """One action: this client becomes the operator, and the operator takes over the robot.
        Refused while an e-stop is latched; a no-op for the operator already in command."""
        if self.estops.engaged:
            raise PermissionError("e-stopped: reset first")
        if self.arbiter.is_holder(client_id) and (self.authority is None or self.authority.operator_commands()):
            return
        self.arbiter.take(client_id)
        self.control.set_holder(self.arbiter.holder)
        if self.authority is not None:
            self.authority.take_over(self.sessions[client_id])

    def release_control(self, client_id: str) -> None:
        self.arbiter.release(client_id)
        self.control.set_holder(self.arbiter.holder)

    # -- the e-stop ------------------------------------------------------------------
    def estop(self, endpoint: str, by: str, reason: str) -> None:
        """Latch a stop for this endpoint, whatever the autonomy: the base stops and the
        arm brakes now, and nothing commands until the stops are reset."""
        new = self.estops.press(endpoint, by, reason)
        self.control.estop(True)
        self.robot.stop_base()
        if new:
            self._off_loop(self.robot.estop, True)  # a robot's own e-stop (Spot's: settle, then cut)
            log.warning("E-STOP by %s: %s", by, reason)
            if self.authority is not None:
                self.authority.handover.event("estop", by, reason=reason)
            self.broadcast({"type": "estop"} | self.estops.snapshot())

    def reset_estop(self, endpoint: str, by: str, confirm, supervisor: bool = False) -> None:
        """Clear this endpoint's stop (a supervisor's clears all). Motion does not resume
        by itself: the arm needs a fresh grip and the base its input seen at neutral."""
        self.estops.reset(endpoint, confirm, supervisor)
        if not self.estops.engaged:
            log.warning("e-stop reset by %s", by)
            self.control.estop(False)
            self._off_loop(self.robot.estop, False)
            if self.authority is not None:
                self.authority.handover.event("reset", by)
        self.broadcast({"type": "estop"} | self.estops.snapshot())

    def _off_loop(self, fn, *args):
        """Run a call that may wait on the robot's network on a worker thread, so the event
        loop never waits on it; its failure is logged."""
        loop = self.loop
        if loop is None or not loop.is_running():
            return fn(*args)
        future = loop.run_in_executor(None, fn, *args)
        future.add_done_callback(lambda f: _log_failure(f, fn.__name__))
        return future

    async def take_lease(self, from_owner: str | None, by: str) -> None:
        """The operator's confirmed take of a shared robot's lease from `from_owner` (the
        holder the operator was shown), or its acquiring once free: never the server's own."""
        if self.robot.lease() is None:
            raise ValueError("this robot has no lease")
        log.warning("lease: %s takes it from %s", by, from_owner or "nobody (free)")
        await asyncio.get_running_loop().run_in_executor(None, self.robot.take_lease, from_owner)
        lease = self.robot.lease()
        self.broadcast({"type": "lease", "by": by} | ({} if lease is None else lease.snapshot()))

    def stop_robot_behaviour(self, why: str) -> None:
        """The robot's own behaviour (a door) ends before the operator commands."""
        self._off_loop(self.robot.stop_behaviour, why)

    async def set_power(self, on: bool, by: str) -> None:
        """Power on and stand, or sit and power off: an explicit action of the operator."""
        if on and self.estops.engaged:
            raise PermissionError("e-stopped: reset first")
        log.warning("power %s, asked by %s", "on and stand" if on else "off (sitting first)", by)
        await asyncio.get_running_loop().run_in_executor(None, self.robot.set_power, on)
        self.broadcast({"type": "power", "on": on, "by": by})

    def stop_robot(self, credential: str = "operator") -> None:
        """`/api/stop`: the API's own stop, latched for that credential."""
        self.estop(f"api:{credential}", f"API ({credential})", "stop requested through the API")

    def authority_message(self, session: PeerSession, kind: str, body: dict) -> None:
        """E-stop and reset for any page; handover answers and releases for the authority."""
        endpoint = session.endpoint
        if kind == "power":
            if not self.arbiter.is_holder(session.id):
                raise PermissionError("take control first: only the operator powers the robot")
            task = asyncio.ensure_future(self.set_power(bool(body["on"]), f"page {session.name}"))
            task.add_done_callback(lambda t: _tell_failure(t, session, "power"))
            return
        if kind == "lease":
            if not self.arbiter.is_holder(session.id):
                raise PermissionError("take control first: only the operator takes the robot's lease")
            task = asyncio.ensure_future(self.take_lease(body.get("from"), f"page {session.name}"))
            task.add_done_callback(lambda t: _tell_failure(t, session, "lease"))
            return
        if kind == "estop":
            self.estop(endpoint, f"page {session.name}", f"e-stop by {session.name}")
            return
        if kind == "reset":
            try:
                self.reset_estop(endpoint, f"page {session.name}", body.get("confirm"))
            except ResetRefused as e:
                session.send({"type": "error", "message": f"reset: {e}"})
            return
        if self.authority is None:
            session.send({"type": "error", "message": f"{kind}: no autonomy is running on this server"})
            return
        self.authority.handle_operator_message(session, kind, body)

    def _on_control_event(self, event: dict) -> None:
        """From the control loop's thread: handled on the network thread, so the 500 Hz loop
        never waits on the authority or the graph (the loop has held the robot already)."""
        loop = self.loop
        if loop is not None and loop.is_running():
            try:
                loop.call_soon_threadsafe(self._handle_control_event, event)
                return
            except RuntimeError:  # closing
                pass
        self._handle_control_event(event)

    def _handle_control_event(self, event: dict) -> None:
        if self.authority is not None and event.get("client") == self.arbiter.holder:
            if event["type"] == "operator_lost":
                silent = event.get("silent_for")
                self.authority.operator_lost(
                    "operator heartbeat lost" + ("" if silent is None else f" ({silent:.2f} s silent)")
                )
            elif event["type"] == "operator_back":
                self.authority.operator_back("operator heartbeat back")
        for s in list(self.sessions.values()):
            s.send(event)

    def broadcast(self, event: dict) -> None:
        for s in list(self.sessions.values()):
            s.send(event)

    # -- status ----------------------------------------------------------------------
    def preview(self, max_age: float = 0.005) -> dict:
        """The arm's preview (teleop_server.arm_preview), made once for all the pages."""
        now = time.monotonic()
        if self._preview is None or now - self._preview[0] > max_age:
            self._preview = (now, self.arm_preview.message(self.control, self.robot.state()))
        return self._preview[1]

    def telemetry(self, session: PeerSession | None = None) -> dict:
        st = self.robot.state()
        c = self.control
        holder = self.arbiter.holder
        return {
            "type": "telemetry",
            "server_time": time.time() * 1e3,
            "mode": c.commander(),
            "holder": self.sessions[holder].name if holder in self.sessions else None,
            "you": session is not None and holder == session.id,
            "operator_live": c.live,
            "estop": self.estops.snapshot(),
            "hold": c.hold_reason,
            "frame_age_ms": self.frames.age() * 1e3,
            "faults": self.faults,
            "recording": None if self.record is None else self.record.recorder.status(),
            "capabilities": c.capabilities.snapshot(),  # the page offers only what the robot can do
            "fleet": [] if self.fleet is None else self.fleet.peers,  # robots the page may switch to
            "arm_engaged": c.engaged,
            "grip_again": c.arm.needs_release,
            "gripper_follows": c.arm.gripper_follows,
            "base_waiting_for_neutral": c.base_waiting,
            "base_source": c.base_source,
            "base_velocity": list(c.base_velocity),
            "robot": {"time": st.time, "base_pose": st.base_pose.tolist(), "gripper": st.gripper_opening},
            "pedal": next(({"connected": d.present()} for d in self.inputs if d.name == "pedal"), None),
            "lease": None if (lease := self.robot.lease()) is None else lease.snapshot(),
            "inputs": [{"name": d.name, "present": d.present()} for d in self.control.inputs],
            "authority": None if self.authority is None else self.authority.snapshot(),
            "audio": None if self.audio is None else self.audio_status(session),
        }

    def audio_status(self, session: PeerSession | None = None) -> dict:
        """The microphone's level and direction, and whether the operator is heard."""
        holder = self.sessions.get(self.arbiter.holder or "")
        voice = holder.voice if holder is not None else None
        mine = session.voice if session is not None else None
        audio = self.audio
        if audio is None:
            return {}
        direction = audio.direction()
        return {
            "level_db": round(audio.level_db, 1),
            "direction": None if direction is None else [round(float(v), 3) for v in direction],
            "microphone_fault": audio.fault,
            "speaker_fault": voice.fault if voice is not None else None if self.speaker else "no speaker on this robot",
            "operator_heard": bool(voice is not None and voice.heard),
            "voice_level_db": None if voice is None else round(voice.level_db, 1),
            "you_sent": None if mine is None else mine.frames,
        }

    def latency_records(self) -> dict:
        """Raw timings for the latency benchmark (wall clock seconds unless noted)."""
        from teleop_server.latency_records import latency_records

        return latency_records(self)

    def status(self) -> dict:
        t = self.telemetry()
        t.pop("type")
        return t | {
            "uptime_s": time.time() - self.started,
            "clients": self.arbiter.clients(),
            "video": self.frames.describe()
            | {"codec": self.config.video.codec, "fps": self.config.video.fps, "frames": self.frames.frames}
            | ({} if self.encoder is None else {"encoder": self.encoder.name, "encoder_note": self.encoder.message}),
            "control": {
                "rate_hz": self.config.control.rate_hz,
                "ticks": c_stats(self.control),
                "rejected": dict(self.control.rejected),
                "network_stalls": self.control.stalls,
                "pauses": self.control.pauses,
                "scheduling": self.control.scheduling,
            }
            | self.control.latency_summary(),
            "sessions": {
                s.id: {"name": s.name, "rejected": dict(s.rejected), "received": dict(s.received), "codec": s.codec}
                | s.latency_summary()
                for s in self.sessions.values()
            },
        }


def c_stats(control: ControlLoop) -> dict:
    s = control.stats
    return {"ticks": s.ticks, "late": s.late_ticks, "resyncs": s.resyncs, "max_lateness_ms": s.max_lateness * 1e3}

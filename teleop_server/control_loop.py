"""The server's control loop: newest controller sample -> IK -> arm, input devices -> base.

It runs on its own thread at a fixed rate (500 Hz by default; the IK and smoothing
run at the same rate). Inputs arrive from
the data channels on the network thread and only replace the newest value; the
loop never waits on the network. Without a heartbeat from the operator's page within
`heartbeat_timeout` the base stops and the arm brakes and holds; it resumes only on
a fresh grip, so a returning link never makes the arm jump.

Silence is measured against the time the network thread last read its input
(`listening()`), not the wall clock: when the server itself stalls, heartbeats wait
unread in its sockets, and that is not the operator's link failing. A server that
stops listening for longer than the timeout holds the robot too (it cannot hear a
stop), and counts it as a stall instead of an operator loss.

Every time the loop's logic uses comes from the clock it is given (`clock`), and a
tick runs at the time it is handed (`tick(now)`): the server gives the machine's
clocks, the tests a clock they move themselves.
"""

from __future__ import annotations

import collections
import dataclasses
import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ik.arm_teleop import ArmCommand, ArmTeleop
from ik.config import load as load_arm_config
from teleop_control.process_arm import ProcessArm
from teleop_core.clock import SYSTEM_CLOCK, Clock
from teleop_core.ratelog import RateLimitedLog
from teleop_core.realtime import RealTimeLoop
from teleop_core.stats import percentiles
from teleop_hardware.input_device import ControllerSample, InputDevice
from teleop_hardware.robot import Robot
from teleop_server.config import ControlSettings
from teleop_server.headset_input import HeadsetThumbstick
from teleop_server.messages import PoseMessage, Rejections

log = logging.getLogger(__name__)
rate_log = RateLimitedLog(log)

#: The arm follows this hand.
ARM_HAND = "right"
GRIP_PRESSED = 0.5
#: A base command below this (m/s, rad/s) counts as the device at neutral.
NEUTRAL = 1e-3
LATE_SAMPLES = "hand samples arrive too late to steer by (slow link or busy machine)"
LATE_REASON_FOR = 1.0  # s: a late drop this recent, and no usable sample since, is said
MEASURED_ARM_EVERY = 0.1  # s between comparisons of the held arm with the robot's measured one


def arm_sample(msg: PoseMessage, clock_offset: float) -> ControllerSample:
    """The arm's hand in a pose message (it has one), on this machine's clock."""
    h = msg.hands[ARM_HAND]
    return ControllerSample(
        t=msg.t / 1e3 + clock_offset,
        position=h.pose.position,
        orientation=h.pose.orientation,
        grip=h.grip >= GRIP_PRESSED,
        trigger=h.trigger,
    )


class ClockMapper:
    """Client timestamps -> this machine's monotonic clock.

    The offset is the smallest (arrival - sent) seen over the last `window` seconds,
    i.e. the fastest recent delivery; a sample's lateness is how much slower than that
    it arrived. The window lets the mapping follow a client whose delay grows for good
    (a busier machine) instead of calling every later sample late.
    """

    def __init__(self, window: float = 2.0):
        self.window = window
        self._recent: collections.deque = collections.deque()  # (arrival, delay), delays increasing
        self.offset: float | None = None

    def map(self, sent: float, arrival: float) -> tuple[float, float]:
        d = arrival - sent
        q = self._recent
        while q and q[-1][1] >= d:  # a monotonic queue: the window's minimum at the front
            q.pop()
        q.append((arrival, d))
        while q[0][0] < arrival - self.window:
            q.popleft()
        self.offset = q[0][1]
        return sent + self.offset, d - self.offset


class Linked(Protocol):
    """A pose that came on the page's pose link: when, and its seq in the control process's
    link block (0: the link did not hand it on)."""

    @property
    def arrival(self) -> float: ...
    @property
    def arrival_mono(self) -> float: ...
    @property
    def seq(self) -> int: ...
    @property
    def written(self) -> float: ...


@dataclass(frozen=True)
class _Inputs:
    """What a tick read of the network thread's inputs."""

    holder: str | None
    pose: PoseMessage | None
    fresh: bool
    arrival: float
    heartbeat: float
    heard_until: float
    live: bool
    deaf: bool
    clock_offset: float
    starved: bool


@dataclass
class ControlTimes:
    """Per applied controller sample: created (client wall), arrived, applied (server wall)."""

    created: float
    arrived: float
    applied: float  # the arm command was issued to the robot (the sim applies it at its next step)
    offered: float | None = None  # handed to the control process (in shared memory), where there is one


class ControlLoop:
    """The fixed-rate loop that turns the operator's newest input into robot commands.

    `inputs` are the base devices in priority order (a pedal first); the headset's
    thumbstick is always last. The first present device drives the base.
    """

    def __init__(
        self,
        robot: Robot,
        arm: ArmTeleop | ProcessArm | None = None,
        settings: ControlSettings | None = None,
        inputs: Sequence[InputDevice] = (),
        commander: Callable[[], str] | None = None,
        frame_age: Callable[[], float] | None = None,
        clock: Clock = SYSTEM_CLOCK,
    ):
        self.robot = robot
        self.capabilities = robot.capabilities()
        self.clock = clock
        self.settings = settings or ControlSettings()
        # The arm's model first: a robot may read it, and where its arm is, from the robot.
        # A robot without an arm is never sent one's joints; the Spot's stands in for the clutch.
        model = robot.arm_model() if self.capabilities.arm and arm is None else None
        state = robot.state()
        if arm is None:
            config = dataclasses.replace(load_arm_config(arm=model), control_rate_hz=self.settings.rate_hz)
            arm = ArmTeleop(
                config, q0=state.arm_q, gripper0=state.gripper_opening, sample_timeout=self.settings.arm_sample_timeout
            )
        self.arm = arm
        # An arm run in a control process of its own (teleop_control) takes each sample as it
        # arrives and commands the robot itself; this loop gates it, watches it and brakes.
        self.arm_process = arm if isinstance(arm, ProcessArm) else None
        self.arm_elsewhere = self.arm_process is not None
        self._operating = False
        self._braked = False  # the arm was told to stay where it is since its process went
        self.thumbstick = HeadsetThumbstick(self.settings.mapping, self.settings.heartbeat_timeout)
        self.inputs: list[InputDevice] = [*inputs, self.thumbstick]
        self._commander = commander
        self._frame_age = frame_age  # s since the newest camera frame was captured
        self._lock = threading.Lock()
        self._holder: str | None = None
        self._pose: PoseMessage | None = None
        self._pose_arrival = 0.0  # the clock's wall time
        self._pose_arrival_mono = -math.inf
        self._late_at = -math.inf  # when the holder's last sample was dropped as late
        self._pose_fresh = False
        self._last_t: float | None = None
        self._mapper = ClockMapper()
        self._heartbeat = -float("inf")
        self._heard_until: float | None = None  # input sent before this has been read
        self._listened_at: float | None = None
        self.deaf = False
        self.estopped = False  # a stop is latched (teleop_server.estop): nothing moves
        self.faulted = False  # the runtime's watchdog saw a loop, the robot or the camera fail
        self.video_stale = False
        self.hold_reason: str | None = "nobody in command"  # why the operator's input is not moving the robot now
        self.base_waiting: str | None = None  # a base device seen away from neutral since the last hold
        self._base_armed: str | None = None  # the device seen at neutral since the last hold
        self.last_tick = clock.monotonic()  # the loop's heartbeat, for the runtime's watchdog
        self.stalls = 0  # times the network thread went quiet for longer than the timeout
        self.pauses = 0  # times the operator's command was paused (stale video, a server too busy)
        self._paused = False
        self.live = False
        self.engaged = False
        self.arm_command: ArmCommand | None = None
        self.arm_sample_page_t: float | None = None  # the page's own `t` (ms) of the newest sample the arm took
        self._measured_at = -math.inf  # when the clutch-out arm was last compared with the robot's
        self.base_velocity = (0.0, 0.0)
        self.base_source = "none"
        self.rejected = Rejections()
        self.events: collections.deque[dict] = collections.deque(maxlen=1000)  # for the authority and the HUD
        self.timings: collections.deque[ControlTimes] = collections.deque(maxlen=20000)
        self.tick_times: collections.deque[float] = collections.deque(maxlen=20000)
        self.on_event: Callable[[dict], None] | None = None
        self._loop = RealTimeLoop(
            lambda: self.tick(self.clock.monotonic()),
            1.0 / self.settings.rate_hz,
            "control",
            realtime_priority=self.settings.realtime_priority,
        )

    # -- lifecycle -------------------------------------------------------------------
    def start(self) -> None:
        if self.arm_process is not None:  # from the arm as the connected robot measures it
            state = self.robot.state()
            self.arm_process.start(state.arm_q, state.gripper_opening)
            self.robot.attach_arm_elsewhere(self.arm_process)
        self._loop.start()

    def stop(self) -> None:
        self._loop.stop()
        self.robot.stop_base()
        if self.arm_process is not None:
            self.robot.attach_arm_elsewhere(None)
            self.arm_process.close()

    @property
    def stats(self):
        return self._loop.stats

    @property
    def scheduling(self) -> str:
        return self._loop.scheduling

    def set_commander(self, commander: Callable[[], str]) -> None:
        """Who commands comes from here (the authority) from now on."""
        self._commander = commander

    # -- inputs (any thread) ---------------------------------------------------------
    def set_holder(self, client_id: str | None) -> None:
        """A different operator (or none) now controls: brake, disengage, forget old input."""
        with self._lock:
            if client_id == self._holder:
                return
            self._holder = client_id
            self._pose = None
            self._pose_fresh = False
            self.thumbstick.clear()
            self._last_t = None
            self._mapper = ClockMapper()
            # A new holder is live only from its first heartbeat or pose, never before.
            self._heartbeat = -float("inf")
        self.arm.hold(self.clock.monotonic())

    def estop(self, engaged: bool) -> None:
        """Latch or clear the e-stop (any thread). Latching stops the base and brakes the
        arm now, and the next tick holds both; clearing resumes nothing by itself."""
        self.estopped = engaged
        if engaged:
            self.robot.stop_base()
            self.arm.hold(self.clock.monotonic())

    def heartbeat(self, client_id: str) -> None:
        with self._lock:
            if client_id == self._holder:
                self._heartbeat = self.clock.monotonic()

    def listening(self) -> None:
        """Called by the network thread every few tens of ms: it is running, and what
        reached its sockets before its previous call has been read."""
        now = self.clock.monotonic()
        with self._lock:
            self._heard_until, self._listened_at = self._listened_at, now

    def submit(self, client_id: str, msg: PoseMessage, linked: Linked | None = None) -> str | None:
        """Offer a pose message; returns why it was dropped, or None. Latest wins. `linked`:
        it came on the page's pose link, which gave the control process its sample already
        where its seq is set (its arrival, not this one, is the sample's)."""
        if linked is None:
            arrival, arrival_mono = self.clock.time(), self.clock.monotonic()
        else:
            arrival, arrival_mono = linked.arrival, linked.arrival_mono
        released_at = None
        reason: str | None
        with self._lock:
            if client_id != self._holder:
                reason = "not in control"
            elif self._last_t is not None and msg.t <= self._last_t:
                reason = "stale (older than the newest)"
            else:
                made, lateness = self._mapper.map(msg.t / 1e3, arrival_mono)
                reason = "late" if lateness > self.settings.max_sample_lateness else None
                if reason is not None:
                    self._late_at = arrival_mono
                    hand = msg.hands.get(ARM_HAND)
                    if hand is not None and hand.grip < GRIP_PRESSED:
                        released_at = made
            if reason is None:
                self._pose, self._last_t = msg, msg.t
                self._pose_arrival, self._pose_arrival_mono = arrival, arrival_mono
                self._pose_fresh = True
                self.thumbstick.feed(msg, arrival_mono)
                self._heartbeat = max(self._heartbeat, arrival_mono)
        if reason is None and self.arm_process is not None and self._operating and ARM_HAND in msg.hands:
            if linked is not None and linked.seq:  # the link wrote it: its times, for the figures
                self.arm_process.linked(linked.seq, msg.t / 1e3, arrival, linked.written)
                self.arm_sample_page_t = msg.t
            else:  # to the control process now, not at this loop's next tick
                self._feed_arm(msg, self._mapper.offset or 0.0, arrival)
        if reason is not None:
            self.rejected.add(reason)
        if released_at is not None:
            # Too late to steer by, but it shows the grip let go: the next press is fresh.
            self.arm.release_seen(released_at)
        return reason

    # -- the loop --------------------------------------------------------------------
    def commander(self) -> str:
        if self._commander is not None:
            return self._commander()
        return "operator" if self._holder is not None else "nobody"

    @property
    def holder(self) -> str | None:
        return self._holder

    def _emit(self, event: dict) -> None:
        self.events.append(event)
        if self.on_event is not None:
            try:
                self.on_event(event)
            except Exception:
                log.exception("control event handler failed")

    def _read_inputs(self, now: float) -> _Inputs:
        """What the network thread left for this tick, read under the lock at once."""
        with self._lock:
            holder = self._holder
            fresh, self._pose_fresh = self._pose_fresh, False
            timeout = self.settings.heartbeat_timeout
            heard_until = now if self._heard_until is None else self._heard_until
            return _Inputs(
                holder=holder,
                pose=self._pose,
                fresh=fresh,
                arrival=self._pose_arrival,
                heartbeat=self._heartbeat,
                heard_until=heard_until,
                live=holder is not None and heard_until - self._heartbeat <= timeout,
                deaf=self._listened_at is not None and now - self._listened_at > timeout,
                clock_offset=self._mapper.offset or 0.0,
                # The holder's samples come, but too late to steer by (a slow link or a busy
                # machine): say so rather than leave the arm unmoving with no reason shown.
                starved=(
                    now - self._late_at < LATE_REASON_FOR
                    and now - self._pose_arrival_mono > self.settings.arm_sample_timeout
                ),
            )

    def _follow_link(self, got: _Inputs) -> None:
        """Note a network thread gone quiet, and the holder's link lost or back."""
        if got.deaf != self.deaf:
            self.deaf = got.deaf
            if got.deaf:
                self.stalls += 1
                timeout = self.settings.heartbeat_timeout
                log.warning("the network thread has not run for %.0f ms: holding the robot", timeout * 1e3)
        if got.live != self.live:
            self.live = got.live
            if got.holder is not None:
                kind = "operator_back" if got.live else "operator_lost"
                event: dict = {"type": kind, "client": got.holder, "time": self.clock.time()}
                if not got.live and math.isfinite(got.heartbeat):
                    # How long the server had heard nothing: the heartbeat timeout and a tick, however late
                    # the last input came in (a link's delay or a backlog is before it).
                    event["silent_for"] = round(got.heard_until - got.heartbeat, 4)
                self._emit(event)

    def _feed_arm(self, msg: PoseMessage, clock_offset: float, arrival: float | None = None) -> bool:
        """The arm's hand from a fresh pose message; False when the arm refused it. With
        `arrival`, offered to the control process as it arrives."""
        sample = arm_sample(msg, clock_offset)
        if arrival is not None and self.arm_process is not None:
            reason = self.arm_process.offer(sample, msg.t / 1e3, arrival)
        else:
            reason = self.arm.feed(sample)
        if reason is not None:
            self.rejected.add(reason)
            return False
        self.arm_sample_page_t = msg.t
        return True

    def tick(self, now: float) -> None:
        """One pass of the loop at monotonic time `now`: the newest input to commands."""
        t0 = time.perf_counter()  # the tick's own cost, a figure only
        got = self._read_inputs(now)
        self._follow_link(got)
        blind = self._check_video(now)
        # The operator may command; stale video or a server too busy to read only pauses them.
        commanding = got.live and not self.estopped and not self.faulted and self.commander() == "operator"
        operating = commanding and not got.deaf and not blind
        if commanding and not operating and not self._paused:
            self.pauses += 1
        self._paused = commanding and not operating
        fresh = got.fresh
        if not operating:
            self.hold_reason = self._why_holding(got.holder, got.live, got.deaf)
            if commanding:
                # A pause: the base stops and the arm brakes; what the hand did meanwhile is
                # dropped, and the same held grip and base input go on once it clears.
                self.arm.pause()
            else:
                # A hold: only a grip released and pressed again, and a base input seen at
                # neutral, move the robot after it.
                self.arm.hold(now)
                self._base_armed = None
            fresh = False
        else:
            self.hold_reason = LATE_SAMPLES if got.starved else None
        self._operating = operating
        if self.arm_process is not None:
            self.arm_process.beat(now, operating, self.robot.state().arm_q, got.holder)
        msg = got.pose
        if fresh and msg is not None and ARM_HAND in msg.hands and not self.arm_elsewhere:
            fresh = self._feed_arm(msg, got.clock_offset)
        if not self.engaged and now - self._measured_at >= MEASURED_ARM_EVERY:
            self._measured_at = now
            if self.arm.follow_measured(self.robot.state().arm_q):
                rate_log.warning("arm-resync", "the arm is not where it was held: holding it where it is")
        cmd = self.arm.tick(now)
        self.engaged = cmd.engaged
        self.arm_command = cmd  # what the robot was last asked (the record samples it)
        if self.arm_process is not None:
            self._watch_arm_process(self.arm_process, cmd)
        else:
            self._command_arm(cmd)
            if fresh and msg is not None:
                self.timings.append(ControlTimes(msg.t / 1e3, got.arrival, self.clock.time()))
        if operating:
            vx, wz = self._base_command(now)
            self.robot.command_base(vx, 0.0, wz, timeout=self.settings.base_command_timeout)
        elif self.base_source != "none":
            self.robot.stop_base()
            self.base_velocity, self.base_source = (0.0, 0.0), "none"
        self.last_tick = now
        self.tick_times.append(time.perf_counter() - t0)

    def _command_arm(self, cmd: ArmCommand) -> None:
        try:
            if self.capabilities.arm:  # a robot without an arm is never sent one's joints
                self.robot.command_arm(cmd.q)
            if self.capabilities.gripper:
                self.robot.command_gripper(cmd.gripper)
        except Exception:
            rate_log.exception("arm", "arm command refused")

    def _watch_arm_process(self, process: ProcessArm, cmd: ArmCommand) -> None:
        """The control process commands the arm; while it is down the arm is told, once, to
        stay where it is measured (the base stops by the runtime's watchdog)."""
        for a in process.take_applied():
            offered = a.offered if math.isfinite(a.offered) else None
            self.timings.append(ControlTimes(a.created, a.arrived, a.applied, offered))
        if process.down:
            if not self._braked:
                self._braked = True
                try:
                    self.robot.command_arm(self.robot.state().arm_q)
                except Exception:
                    rate_log.exception("arm", "arm command refused")
        else:
            self._braked = False
            self.robot.arm_commanded_elsewhere(cmd.q)

    def _check_video(self, now: float) -> bool:
        """True while the newest camera frame is too old to steer by: the operator would move blind."""
        if self._frame_age is None:
            return False
        try:
            age = self._frame_age()
        except Exception:
            age = float("inf")
        stale = age > self.settings.max_frame_age
        if stale != self.video_stale:
            self.video_stale = stale
            log.warning("video %s (newest frame %.0f ms old)", "stale: holding" if stale else "back", age * 1e3)
            kind = "video_stale" if stale else "video_back"
            self._emit({"type": kind, "age_ms": age * 1e3, "time": self.clock.time()})
        return stale

    def _why_holding(self, holder, live: bool, deaf: bool) -> str:
        if self.estopped:
            return "e-stop"
        if holder is None:
            return "no operator"
        if deaf:
            return "server busy"
        if not live:
            return "operator link lost"
        if self.video_stale:
            return "video stale"
        if self.faulted:
            return "fault"
        return f"{self.commander()} in command"

    def _base_command(self, now: float) -> tuple[float, float]:
        """The first present device in priority order drives the base; none: zero."""
        v, source = (0.0, 0.0), "none"
        for device in self.inputs:
            try:
                reading = device.base_velocity(now)
            except Exception:
                rate_log.exception(device.name, "input device %s failed", device.name)
                continue
            if reading is not None:
                v, source = (reading.v_x, reading.yaw_rate), reading.source
                break
        # After any hold or a change of device, the base moves only once the device has
        # been seen at neutral: a held lean or stick never drives off by itself.
        if source != self._base_armed:
            if source != "none" and abs(v[0]) < NEUTRAL and abs(v[1]) < NEUTRAL:
                self._base_armed = source
            else:
                self.base_waiting = None if source == "none" else source
                v = (0.0, 0.0)
        if source == self._base_armed:
            self.base_waiting = None
        self.base_velocity, self.base_source = v, source
        return v

    # -- figures ---------------------------------------------------------------------
    def latency_summary(self) -> dict:
        t = list(self.timings)
        arrive_to_apply = [(x.applied - x.arrived) * 1e3 for x in t]
        create_to_apply = [(x.applied - x.created) * 1e3 for x in t]
        offered = [(x.offered - x.arrived) * 1e3 for x in t if x.offered is not None]
        return {
            "samples": len(t),
            "arrival_to_shared_memory_ms": percentiles(offered) if offered else None,
            "arrival_to_command_ms": percentiles(arrive_to_apply),
            "created_to_command_ms": percentiles(create_to_apply),
            "tick_ms": percentiles(np.asarray(self.tick_times) * 1e3),
        }

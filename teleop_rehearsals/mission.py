"""`teleop mission drug-lab`: the paper's field experiment, rehearsed in the sim.

The lab holds three hazards: two bottles of "toxic chemical" and a person. The
autonomy starts at level 1 and explores; the operator (a person in a headset, or the
scripted operator driving the real page) answers its requests: each bottle is
gripped through clutch control, carried to the waste box with arm and pedal, and
dropped in; the person is declined. One intervention is "teleoperation first": the
operator takes over before being asked, and hands back at level 2 by picking the next
job. Faults can be injected: the operator's link dropping mid-carry, the pedal
unplugged mid-drive. At the end a report (JSON and a page with the graph over the
lab's map) says what happened.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from teleop_rehearsals.report import mission_figures, write_report
from teleop_rehearsals.work_folder import work_folder

log = logging.getLogger(__name__)

HAZARDS = ("bottle_1", "bottle_2", "person_1")
# The second bottle stands on the south side of table 1, across from the first.
BOTTLE_2_POSE = (6.3, 3.75)
FAULTS = ("drop-link", "unplug-pedal")
GRASP_ATTEMPTS = 3  # a missed grasp is tried again, at most this often in all
LOOSE_GRIP = 0.04  # m from the tool point: a bottle this far off it is held by the jaws' tips
# The emulated headset's display: WebGL renders on the CPU here, beside the robot stack
# (Chromium's GPU process took about two thirds of a core at 60 Hz during the mission,
# about half at 30); a headset at 30 Hz still sends a pose a frame.
DISPLAY_HZ = 30
# The test pattern's eyes (px a side) and rate in the rehearsal through the Spot API.
SPOT_PATTERN_EYE, SPOT_PATTERN_FPS = 320, 15
OPERATORS = ("scripted", "person")
ROBOTS = ("sim", "spot", "ros2")
ENDS = ("bottles", "hazards", "explored")


@dataclass
class MissionConfig:
    """What a mission rehearsal runs: operator, faults, bottles, limits, where the report goes."""

    out_dir: Path = Path("results/mission")
    # "sim": the MuJoCo Spot in the server's process; "spot": the same sim in its own
    # process behind the Spot API, the server on the Spot backend (as with a real robot);
    # "ros2": `teleop sim ros2`'s base without an arm in the lab, over DDS (no bottle to carry).
    robot: str = "sim"
    record: bool = False  # also record the run (MCAP and manifest) in out_dir/record
    console: bool = False  # a supervisor's console in a second browser, screenshot at each request and the end
    eye_size: int = 480
    faults: tuple = ()
    bottles: tuple = ("bottle_1", "bottle_2")  # which bottles the operator brings to the box
    time_limit: float = 900.0
    long_loss_after: float = 4.0
    # The emulated headset renders on the same two CPU cores as the server; its heartbeats
    # come late often enough that the headset default (0.3 s) would hold the robot at random.
    heartbeat_timeout: float = 0.8
    # The sim renders on the CPU beside the whole stack and the browser: its frames come
    # late more often than a real camera's, so the frame-age hold waits longer than 0.3 s.
    max_frame_age: float = 1.0
    # When the mission is over: "bottles" once the bottles are handled, "hazards" once
    # every hazard is found and answered (the person too), "explored" once the lab is
    # explored as well (the autonomy has nothing left worth doing).
    until: str = "explored"
    # "scripted": the scripted operator in headless Chromium; "person": a person in a headset
    # answers the requests on the HUD (the server listens on host:port over HTTPS).
    operator: str = "scripted"
    host: str = "0.0.0.0"
    port: int = 8443
    pedal: str | None = None  # the person's pedal (serial port); the left thumbstick without one
    state_dir: Path | None = None  # where the certificate is kept (the server's default if None)
    token: str | None = None  # the operator token (a fresh one, printed, if None)
    loopback_ice: bool = False  # offer 127.0.0.1 (a headset client on this machine)

    def __post_init__(self):
        if self.operator not in OPERATORS:
            raise ValueError(f"operator must be one of {OPERATORS}, got {self.operator!r}")
        if self.until not in ENDS:
            raise ValueError(f"until must be one of {ENDS}, got {self.until!r}")
        if self.robot == "ros2" and (self.bottles or self.until == "bottles" or self.faults):
            raise ValueError(
                "the ROS 2 base has no arm: no bottle to carry (bottles=(), until explored or hazards, no faults)"
            )


@dataclass
class MissionLog:
    """What happened in a mission, for the report: narration, trail, grasps, link holds."""

    events: list = field(default_factory=list)
    faults: dict = field(default_factory=dict)
    trail: list = field(default_factory=list)
    grasp_attempts: dict = field(default_factory=dict)  # bottle -> grasps tried

    def say(self, text: str) -> None:
        self.events.append({"time": time.time(), "text": text})
        log.info(text)
        print(text, flush=True)


def _placed() -> dict:
    """Where the mission moves objects from the lab's defaults."""
    from sim.lab import BOTTLE_HALF_HEIGHT, TABLE_HEIGHT

    return {"bottle_2": [BOTTLE_2_POSE[0], BOTTLE_2_POSE[1], TABLE_HEIGHT + BOTTLE_HALF_HEIGHT + 0.002]}


def _setup_robot(cfg: MissionConfig):
    from sim.robot import SimRobot
    from teleop_hardware import description as desc

    robot = SimRobot(arm_q=desc.ARM_READY)
    for name, position in _placed().items():
        robot.place_object(name, position)
    return robot


@contextlib.contextmanager
def _robot_and_lab(cfg: MissionConfig, work: Path):
    """The robot the server drives and the lab's ground truth: the sim in this process, or
    (`robot="spot"`) the sim behind its Spot API in its own and the Spot backend here, or
    (`robot="ros2"`) the wheeled base of another make over DDS in its own."""
    if cfg.robot == "spot":
        from teleop_rehearsals.spot_link import spot_in_its_own_process

        with spot_in_its_own_process(work, _placed()) as (robot, lab):
            yield robot, lab
    elif cfg.robot == "ros2":
        from teleop_rehearsals.ros2_link import ros2_in_its_own_process

        with ros2_in_its_own_process(work, _placed()) as (robot, lab):
            yield robot, lab
    else:
        from sim.lab_view import LocalLabView

        robot = _setup_robot(cfg)
        yield robot, LocalLabView(robot)


def run(cfg: MissionConfig, stop: threading.Event | None = None) -> dict:
    """The mission with the configured operator; returns the report (also written to out_dir).
    With a person, `stop` set by the caller ends the mission as Ctrl-C does."""
    if cfg.robot not in ROBOTS:
        raise ValueError(f"robot must be one of {ROBOTS}, not {cfg.robot!r}")
    if cfg.operator == "person":
        if cfg.robot != "sim":
            raise ValueError("a person rehearses on the sim; for a Spot run teleop serve --robot spot")
        return _run_with_person(cfg, stop or threading.Event())
    return _run_scripted(cfg)


@contextlib.contextmanager
def _trail(robot, mlog: MissionLog):
    """Where the base went, every 0.2 s, for the distance and the map."""
    stop = threading.Event()

    def track():
        while not stop.is_set():
            x, y, _ = robot.state().base_pose
            mlog.trail.append((float(x), float(y), time.time()))
            time.sleep(0.2)

    tracker = threading.Thread(target=track, daemon=True)
    tracker.start()
    try:
        yield
    finally:
        stop.set()


def _run_with_person(cfg: MissionConfig, stop: threading.Event) -> dict:
    """The lab, the server over HTTPS and the autonomy at level 1; a person in a headset
    answers the autonomy's requests. Ends as `cfg.until` says, at the time limit, when the
    caller sets `stop`, or with Ctrl-C; the report is written in every case."""
    from teleop_rehearsals.scripted_operator import bottle_in_box
    from teleop_server.config import DEFAULT_STATE_DIR, ServerConfig, VideoSettings
    from teleop_server.runtime import TeleopRuntime
    from teleop_server.serve import ServerThread, banner

    out, timeline = _mission_folder(cfg)
    mlog = MissionLog()
    scfg = ServerConfig(
        host=cfg.host,
        port=cfg.port,
        token=cfg.token,
        loopback_ice=cfg.loopback_ice,
        autonomy="builtin",
        start_level=1,
        inputs=[("pedal", {"port": cfg.pedal})] if cfg.pedal else [],
        timeline=timeline,
        long_loss_after=cfg.long_loss_after,
        state_dir=cfg.state_dir or DEFAULT_STATE_DIR,
        video=VideoSettings(eye_size=cfg.eye_size),
    )
    robot = _setup_robot(cfg)
    runtime = TeleopRuntime(scfg, robot=robot)
    t0 = time.time()
    result = {}
    with ServerThread(scfg, runtime=runtime), _trail(robot, mlog):
        print(banner(scfg), flush=True)
        mlog.say(
            "the autonomy explores at level 1; its requests appear on the headset's HUD "
            "(A accepts, B declines or hands back, X hands back at level 2)"
        )
        try:
            result["ended"] = _supervise(cfg, runtime, robot, mlog, t0, bottle_in_box, stop)
        except KeyboardInterrupt:
            result["ended"] = "stopped with Ctrl-C"
        mlog.say(f"mission over: {result['ended']}")
        t_over = time.time()
        status = runtime.status()
        report = mission_figures(cfg, runtime, mlog, status, robot, t0, timeline, bottle_in_box, t_over)
    report.update(result)
    write_report(report, runtime.authority.autonomy, mlog.trail, out)
    return report


def _hazards_handled(auto) -> bool:
    """Every hazard is in the graph, and each the autonomy asks about (what this robot can
    act on: no bottle for a base without an arm) was answered, not new, not waiting."""
    asking = {label for r in auto.recorder.rules if r.behavior == "requestTeleop" for label in r.labels}
    with auto.lock:
        nodes = [auto.graph.node(o) if o in auto.graph.g else None for o in HAZARDS]
    return all(n is not None and (n["label"] not in asking or n["status"] not in ("new", "requested")) for n in nodes)


def _over(cfg: MissionConfig, s, auto) -> str | None:
    """Why the mission is over once its bottles are done (None: not yet), as `cfg.until`
    says. Handled: every hazard found and answered (the person too) and nothing pending;
    explored: also the autonomy idle with nothing worth doing (its idle reason alone can
    still be the one from before the last hand-back)."""
    if cfg.until == "bottles":
        return "the bottles handled"
    if not (s.pending is None and s.commander == "autonomy" and _hazards_handled(auto)):
        return None
    if cfg.until == "hazards":
        return "every hazard handled"
    return "every hazard handled and the lab explored" if auto.idle_reason == "nothing worth doing" else None


def _supervise(cfg, runtime, robot, mlog, t0, bottle_in_box, stop: threading.Event) -> str:
    """Tell the person what happens (requests, who commands, bottles landing) until the end."""
    h, auto = runtime.authority.handover, runtime.authority.autonomy
    last_request, last_mode, in_box = None, None, set()
    while time.time() - t0 < cfg.time_limit:
        if stop.is_set():
            return "stopped"
        s = h.state
        if s.pending is not None and s.pending.id != last_request:
            last_request = s.pending.id
            mlog.say(f"request: {s.pending.reason}: answer on the headset (A accept, B decline)")
        mode = (s.commander, s.level, s.link)
        if mode != last_mode:
            last_mode = mode
            mlog.say(f"in command: {s.commander}, level {s.level}, link {s.link}")
        for bottle in set(cfg.bottles) - in_box:
            if bottle_in_box(robot, bottle):
                in_box.add(bottle)
                mlog.say(f"{bottle} is in the waste box")
        if in_box >= set(cfg.bottles) and (why := _over(cfg, s, auto)):
            return why
        time.sleep(0.25)
    return "time limit"


def _server_config(cfg: MissionConfig, work: Path, timeline: Path, out: Path):
    """The server as the mission runs it: on this machine, the built-in autonomy, the pty's pedal."""
    from teleop_server.config import ServerConfig, VideoSettings

    spot = cfg.robot == "spot"
    remote = cfg.robot != "sim"  # the robot in a process of its own
    scfg = ServerConfig(
        http=True,
        host="127.0.0.1",
        port=0,
        loopback_ice=True,
        autonomy="builtin",
        # A Spot waits for the operator to power it on and release it to the autonomy.
        start_level=None if spot else 1,
        inputs=[("pedal", {"port": str(work / "pedal")})],
        timeline=timeline,
        long_loss_after=cfg.long_loss_after,
        state_dir=work,
        # Through the Spot API the sim renders nothing for the server: the page sees the
        # test pattern (a real Spot's fisheye pair is the `v4l2` camera), small, since
        # the operator steers by the lab's ground truth and every pixel encoded, decoded
        # and drawn costs the same two cores as the three processes and the browser.
        video=VideoSettings(eye_size=SPOT_PATTERN_EYE, fps=SPOT_PATTERN_FPS)
        if remote
        else VideoSettings(eye_size=cfg.eye_size),
        camera="test-pattern" if remote else "sim",
        record=out / "record" if cfg.record else None,
    )
    scfg.control.heartbeat_timeout = cfg.heartbeat_timeout
    scfg.control.max_frame_age = cfg.max_frame_age
    # The page's poses on a loaded 2-core machine come up to a second late (pose one-way
    # p99 near 1 s through the Spot API): later than that is dropped.
    scfg.control.max_sample_lateness = 1.0
    if remote:
        scfg.control.arm_sample_timeout = 1.0  # three processes and a browser on two cores
    return scfg


def _run_scripted(cfg: MissionConfig) -> dict:
    result: dict = {}
    with work_folder("teleop-mission-", result) as work:
        return _scripted(cfg, work, result)


def _scripted(cfg: MissionConfig, work: Path, result: dict) -> dict:
    from teleop_clients.browser_operator import BrowserOperator
    from teleop_rehearsals.scripted_operator import Feet, bottle_in_box
    from teleop_server.runtime import TeleopRuntime
    from teleop_server.serve import ServerThread

    out, timeline = _mission_folder(cfg)
    mlog = MissionLog()
    feet = Feet(work / "pedal")
    scfg = _server_config(cfg, work, timeline, out)
    with _robot_and_lab(cfg, work) as (robot, lab):
        runtime = TeleopRuntime(scfg, robot=robot)
        t0 = time.time()
        with ServerThread(scfg, runtime=runtime) as srv, _trail(lab, mlog):
            h = runtime.authority.handover
            auto = runtime.authority.autonomy
            with BrowserOperator(log_path=out / "browser.log") as b, _supervisor(cfg, srv, out) as shoot:
                op = _into_the_headset(cfg, b, srv, runtime, lab, feet, mlog, t0)
                mlog.say("operator in the headset; the autonomy explores at level 1")
                try:
                    _mission(cfg, op, h, auto, lab, mlog, t0, feet, b, shoot)
                except Exception as e:
                    mlog.say(f"mission stopped: {type(e).__name__}: {e}")
                    result["error"] = f"{type(e).__name__}: {e}"
                mlog.say("mission over")
                t_over = time.time()  # what follows (the page closing) is not part of the mission
                shoot("console_end")
                status = runtime.status()
                try:
                    b.screenshot(path=str(out / "headset_view.png"), selector="#xr-canvas")
                except Exception:
                    pass
            report = mission_figures(cfg, runtime, mlog, status, lab, t0, timeline, bottle_in_box, t_over)
    feet.close()
    report.update(result)
    write_report(report, auto, mlog.trail, out)
    return report


def _into_the_headset(cfg, b, srv, runtime, lab, feet, mlog, t0):
    """The page in the emulated headset, the robot powered on and released to the autonomy
    at level 1 first where it is a Spot behind its API: the scripted operator in it."""
    from teleop_rehearsals.scripted_operator import ScriptedOperator

    spot, h = cfg.robot == "spot", runtime.authority.handover
    # Small and at 30 Hz, for the CPU the emulated headset renders with; tall enough that
    # the page's HUD and its buttons (Power on among them) fit.
    b.open(
        url=f"{srv.url}/?token={srv.config.token}&name=officer", xr=True, width=640, height=440, display_hz=DISPLAY_HZ
    )
    b.wait_video(frames=5, timeout_ms=90000)
    if spot:
        _power_on(b, runtime, h, mlog)
    b.enter_vr(timeout_ms=90000)
    op = ScriptedOperator(
        b,
        runtime,
        feet,
        lab=lab,
        say=mlog.say,
        power_on=(lambda: _power_on_again(srv, runtime)) if spot else None,
        deadline=t0 + cfg.time_limit,
    )
    if spot:
        # In command, then released to the autonomy at level 1.
        op.press_until("A", lambda: h.commander == "operator", "command")
        op.press_until("B", lambda: h.commander == "autonomy", "the autonomy at level 1")
    return op


@contextlib.contextmanager
def _supervisor(cfg: MissionConfig, srv, out: Path):
    """With `console`: the supervision console in its own browser, and a function that
    screenshots it (a no-op without)."""
    if not cfg.console:
        yield lambda name: None
        return
    from teleop_clients.browser_operator import BrowserOperator

    with BrowserOperator(log_path=out / "console.log") as c:
        c.open(
            url=f"{srv.url}/console?token={srv.config.supervisor_token}&name=supervisor",
            xr=False,
            page_only=True,
            width=1400,
            height=900,
        )
        c.wait_for(expr="window.teleopConsole && window.teleopConsole.stats.fulls > 0", ms=60000, timeout=70)

        def shoot(name: str) -> None:
            try:
                c.sleep(ms=600)  # the next pushed update drawn
                c.screenshot(path=str(out / f"{name}.png"))
            except Exception as e:  # a picture is never worth the mission
                log.warning("console screenshot %s failed: %s", name, e)

        yield shoot


def _power_on(b, runtime, h, mlog) -> None:
    """What an operator does first on a real Spot: power it on from the page (confirmed)."""
    mlog.say("operator powers the Spot on from the page (confirmed)")
    b.click_and_confirm(selector="#power-on")
    deadline = time.time() + 30
    while not runtime.robot.powered and time.time() < deadline:
        time.sleep(0.2)
    if not runtime.robot.powered:
        raise RuntimeError(f"the Spot did not power on: {runtime.robot.fault()}")


def _power_on_again(srv, runtime) -> None:
    """In the headset the page's buttons are out of reach: the operator's API does it."""
    import httpx

    r = httpx.post(
        f"{srv.url}/api/robot/power",
        json={"on": True},
        headers={"Authorization": f"Bearer {srv.config.token}"},
        timeout=40,
    )
    if r.status_code != 204:
        raise RuntimeError(f"powering the Spot on again failed: {r.status_code} {r.text}")


def _mission(cfg, op, h, auto, robot, mlog, t0, feet, b, shoot=lambda name: None, fleet=None) -> None:
    """The operator's part until the end; `fleet`: the other robots' requests answered at the
    fleet console between the headset's (its `tick`), and whether they are done too (`over`)."""
    done: set = set()
    teleop_first = cfg.bottles[-1] if len(cfg.bottles) > 1 else None
    while time.time() - t0 < cfg.time_limit:
        if fleet is not None:
            fleet.tick()
        s = h.state
        hud = op.hud()
        req = hud.get("request")
        if req and s.pending is not None:
            obj = req.get("object")
            with auto.lock:
                label = auto.graph.node(obj)["label"] if obj in auto.graph.g else ""
            if label == "person" or obj not in cfg.bottles or obj in done:
                mlog.say(f"request: {req['reason']} -> decline (marked; nothing to carry)")
                op.press_until("B", lambda: h.state.pending is None, "the decline")
                continue
            shoot(f"console_request_{obj}")
            mlog.say(f"request: {req['reason']} -> accept")
            op.press_until("A", lambda: h.commander == "operator", "command after accepting")
            _intervention(cfg, op, h, obj, mlog, feet, b, first=not done)
            done.add(obj)
            mlog.say("operator hands back at level 1 (B)")
            op.press_until("B", lambda: h.commander == "autonomy", "the autonomy taking over")
            continue
        # Teleoperation first: the operator sees the second bottle coming and takes over unasked.
        heading_to = ((hud.get("autonomy") or {}).get("job") or {}).get("target")  # the HUD shows it
        if teleop_first and teleop_first not in done and heading_to == teleop_first and s.commander == "autonomy":
            bx, by, _ = robot.body_position(teleop_first)
            x, y, _ = robot.state().base_pose
            if math.hypot(bx - x, by - y) < 3.5:
                mlog.say(f"operator sees {teleop_first} and takes over unasked (A)")
                op.press_until("A", lambda: h.commander == "operator", "command after taking over")
                _intervention(cfg, op, h, teleop_first, mlog, feet, b, first=False)
                done.add(teleop_first)
                jobs = op.hud().get("jobs") or []
                mlog.say(
                    "operator hands back at level 2, picking the next job (X): "
                    + (f"{jobs[0]['behavior']} {jobs[0]['target']}" if jobs else "none offered")
                )
                op.press_until("X", lambda: h.commander == "autonomy" and h.state.level == 2, "level 2", hand="left")
                continue
        # At level 2 the autonomy does the picked job, then waits: the operator puts it back at level 1.
        if s.commander == "autonomy" and s.level == 2 and auto.job is None and auto.idle_reason.startswith("waiting"):
            mlog.say("the picked job is done; operator returns the robot to level 1 (A, then B)")
            op.press_until("A", lambda: h.commander == "operator", "command")
            op.press_until("B", lambda: h.commander == "autonomy" and h.state.level == 1, "level 1")
            continue
        if set(cfg.bottles) <= done and _over(cfg, s, auto) and (fleet is None or fleet.over()):
            return
        time.sleep(0.4)
    raise TimeoutError("the mission ran out of time")


def _intervention(cfg, op, h, bottle, mlog, feet, b, first: bool) -> None:
    robot = op.lab
    held = False
    for attempt in range(1, GRASP_ATTEMPTS + 1):
        # A person sees a miss (the bottle knocked aside, the jaws closed on nothing) and
        # tries again from where the bottle is now.
        mlog.grasp_attempts[bottle] = attempt
        # Held: the jaws closed on it and it came up with the tool (a tool that stopped
        # short beside a bottle still standing on the table holds nothing).
        closed = op.pick_up(bottle)
        held = closed and np.linalg.norm(robot.body_position(bottle) - robot.tool_position()) < 0.1
        mlog.say(f"{bottle} {'in the gripper' if held else 'NOT in the gripper'} (attempt {attempt})")
        if held:
            break
        op.let_go_and_back_off(bottle)
        if not op.on_a_table(bottle):
            # Knocked off its table: not something to pick up from a table's edge. A person
            # says so and leaves it (the report shows it not in the box).
            mlog.say(f"{bottle} is no longer on a table (at {np.round(robot.body_position(bottle), 2).tolist()})")
            break
    if not held:
        # Nothing to carry: a person says so and hands back rather than drive an empty
        # gripper to the box (the report shows the bottle not in the box).
        mlog.say(f"{bottle} not picked up after {GRASP_ATTEMPTS} attempts; nothing to carry")
        return
    if first and "unplug-pedal" in cfg.faults:
        mlog.say("fault: the pedal is unplugged mid-drive")
        feet.lean_for(0.35, 0.0)
        time.sleep(1.5)
        moving = float(robot.state().base_velocity[0])
        control = op.rt.control
        feet.unplug()
        pulled, pulled_sim = time.time(), robot.state().time
        # Two clocks: the server's answer (zero commanded) in wall time, and the robot's
        # stop in simulated time too, which a machine too busy to keep physics in real
        # time stretches in wall time only.
        zeroed = op.wait_for(lambda: control.base_velocity == (0.0, 0.0), 5, "zero velocity commanded", 0.01)
        zeroed_after = time.time() - pulled
        stopped = op.wait_for(lambda: abs(robot.state().base_velocity[0]) < 1e-3, 5, "the base to stop", 0.02)
        mlog.faults["unplug-pedal"] = {
            "moving_before_m_s": moving,
            "zero_commanded_after_s": zeroed_after if zeroed else None,
            "stopped": bool(stopped),
            "stopped_after_s": time.time() - pulled,
            "stopped_after_sim_s": robot.state().time - pulled_sim,
        }
        mlog.say(f"base stopped {time.time() - pulled:.2f} s after the pedal went; plugging it back in")
        feet.stand()
        feet.plug()
        time.sleep(1.0)
    if first and "drop-link" in cfg.faults:
        # The link stays down past the long-loss time until the robot is back at the last
        # good node (a busy machine drives it there slower), at most a minute.
        mlog.say("fault: the operator's link drops mid-carry until the robot is back at the last good node")
        x0 = robot.state().base_pose.copy()
        b.drop_link(hold_ms=60_000)
        lost = op.wait_for(lambda: h.state.link != "ok", 5, "the server to notice", 0.05)
        held_on_loss = h.commander == "nobody"
        op.wait_for(lambda: h.state.link == "long", cfg.long_loss_after + 5, "the long-loss return", 0.1)
        op.wait_for(lambda: not h.state.returning, 55, "the return to the last good node", 0.2)
        home = h.state.commander == "nobody"
        still_held = np.linalg.norm(robot.body_position(bottle) - robot.tool_position()) < 0.1
        b.restore_link()
        op.wait_for(lambda: h.commander == "operator", 30, "the operator to resume", 0.2)
        mlog.faults["drop-link"] = {
            "noticed": bool(lost),
            "held_on_loss": held_on_loss,
            "returned_home": home,
            "bottle_still_held": bool(still_held),
            "moved_m": float(np.linalg.norm(robot.state().base_pose[:2] - x0[:2])),
        }
        mlog.say("link back: the operator resumes")
    # A bottle hanging off the jaws' tips (a grasp that closed off centre) is carried as a
    # person would carry it: at half the pace.
    loose = np.linalg.norm(robot.body_position(bottle) - robot.tool_position()) > LOOSE_GRIP
    if loose:
        mlog.say(f"{bottle} hangs off the jaws: carrying it slowly")
    op.drop_in_box(approach=(1, 0) if bottle == "bottle_1" else (0, -1), bottle=bottle, slow=loose)


def _mission_folder(cfg: MissionConfig) -> tuple[Path, Path]:
    """The report folder, and a fresh timeline file in it."""
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    timeline = out / "timeline.jsonl"
    timeline.unlink(missing_ok=True)
    return out, timeline

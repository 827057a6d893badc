"""A scripted operator for the mission rehearsal: a person in a headset, replaced by a
script that presses the same buttons, moves the same controllers and leans on the
same pedal.

What reaches the robot is only what a headset and a pedal send: controller poses and
buttons through the real page (headless Chromium, IWER's Quest 3), pedal frames
through the pty. Where a person would look at the video to decide (where the bottle
is, where the gripper is), the script reads the simulator's ground truth instead.
"""

from __future__ import annotations

import logging
import math
import time
from pathlib import Path

import numpy as np

from ik.rotations import XR_TO_ROBOT, exp_so3, matrix_to_quat, quat_to_matrix, rot_z
from pedal.emulator import PedalEmulator, stance
from pedal.mapping import MappingConfig
from sgraph_link.grid import plan_path

log = logging.getLogger(__name__)

HAND_HOME = np.array([0.2, 1.1, -0.35])  # where the operator's right hand rests (XR, local-floor)
ROLL_90 = [0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4)]  # hand rolled 90 degrees: jaws sideways
IDENTITY = [0.0, 0.0, 0.0, 1.0]
JAW_OFFSET = 0.046  # m from the tool point toward the finger: the bottle's centre when going in (1.4 cm
# clear of the fixed jaw; the closing finger presses it onto the jaw)
BOX_DROP_BOTTLE_HEIGHT = 0.58  # bottle centre over the waste box when letting go (its base 9 cm lower)
GRASP_DEPTH = 0.025
KNOCKED_ASIDE = 0.03  # m the bottle may move on the way in before the grasp is given up
ROUGHLY = 0.03  # m: near enough for a move that only has to clear something (tuck, lift, over the box)
REACHED = 0.03  # m from the grasp point: farther, a person does not close the gripper
SHUT = 0.1  # an opening below this after closing: the jaws met nothing (a bottle holds them at 0.4)
JAWS_SETTLED = 0.4  # s of the robot's time with the opening unchanged: the jaws have closed
#: The HUD's arm lines after which a person stops moving the hand on (teleop_server.arm_preview).
STOPPED_LINES = ("blocked", "stopped at")
TUCKED_REACH = 0.55  # m ahead of the body centre: the gripper just past the body's front


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


class Feet:
    """The operator on the foot pedal: a lean and a turn, sent at 100 Hz through a pty."""

    def __init__(self, link: Path, cfg: MappingConfig = MappingConfig()):
        self.link = Path(link)
        self.cfg = cfg
        self.forward = 0.0
        self.turn = 0.0
        self.emulator = None
        self.plug()

    def plug(self) -> None:
        self.emulator = PedalEmulator(lambda t: stance(self.forward, self.turn), rate_hz=100.0, link=self.link).start()

    def unplug(self) -> None:
        if self.emulator is not None:
            self.emulator.close()
            self.emulator = None

    def lean_for(self, v: float, w: float) -> None:
        """The stance that asks for body velocity v (m/s) and yaw rate w (rad/s)."""
        c = self.cfg

        def inverse(u, top):
            if abs(u) < 1e-3:
                return 0.0
            a = min(1.0, abs(u) / top) ** (1.0 / c.curve)
            return math.copysign(c.dead_band + (1 - c.dead_band) * a + 0.01, u)

        self.forward = inverse(v, c.max_forward if v >= 0 else c.max_backward)
        self.turn = inverse(w, c.max_yaw_rate)

    def stand(self) -> None:
        self.forward = self.turn = 0.0

    def close(self) -> None:
        self.unplug()


class ScriptedOperator:
    """An operator made of buttons, controller poses and pedal frames; ground truth stands in for eyes."""

    def __init__(self, browser, runtime, feet: Feet, lab=None, say=print, power_on=None, deadline: float = math.inf):
        from sim.lab_view import LocalLabView

        self.b = browser
        self.rt = runtime
        # The operator's eyes (ground truth, observation only): the sim in this process,
        # or the one behind the Spot API in its own.
        self.lab = lab or LocalLabView(runtime.robot)
        self.feet = feet
        self.say = say
        self.power_on = power_on  # how this operator powers a robot that cut its power (None: cannot)
        self.deadline = deadline  # wall clock: the mission's time limit
        self.hand = HAND_HOME.copy()
        self._moved_at = time.monotonic()
        self.watch: str | None = None  # a carried object to keep an eye on while driving
        self.gripping = False
        self._dropped = False
        self.quat = list(IDENTITY)
        self.b.controller(
            hand="right", position=self.hand.tolist(), quaternion=self.quat, buttons={"squeeze": 0, "trigger": 0}
        )
        self.b.controller(hand="left", position=[-0.2, 1.1, -0.35], quaternion=IDENTITY)

    # -- what the HUD shows ----------------------------------------------------------
    def hud(self) -> dict:
        t = self.b.state().get("telemetry") or {}
        return t.get("authority") or {}

    def _in_time(self) -> None:
        if time.time() > self.deadline:
            raise TimeoutError("the mission ran out of time")

    def wait_for(self, pred, timeout: float, what: str, period: float = 0.3):
        self._in_time()
        deadline = time.time() + timeout
        while time.time() < deadline:
            v = pred()
            if v:
                return v
            time.sleep(period)
        raise TimeoutError(f"waited {timeout:.0f} s for {what}")

    def hud_arm_line(self) -> str:
        """The HUD's line on the arm (why it will not be where the hand asks), or its hold."""
        try:
            ghost = self.b.eval(expr="teleop.ghost")["value"] or {}
        except Exception as e:  # a page too busy to answer says so too
            return f"nothing readable ({type(e).__name__})"
        return str(ghost.get("text") or (ghost.get("server") or {}).get("why") or "nothing")

    # -- buttons ---------------------------------------------------------------------
    def press_until(self, button: str, done, what: str, hand: str = "right", timeout: float = 30.0) -> None:
        """Press and watch the HUD, as a person does: hold the button until it shows the
        effect (3 s at most), and press again if it never came. On a loaded machine the
        page's XR frames come so far apart that a short press can fall between two of them;
        a button held down acts once, on the frame that first sees it."""
        name = {"A": "a-button", "B": "b-button", "X": "x-button", "Y": "y-button"}[button]
        deadline = time.time() + timeout
        while True:
            self._in_time()
            self.b.controller(hand=hand, buttons={name: 1})
            held = time.time() + 3.0
            while time.time() < held and not done():
                time.sleep(0.05)
            self.b.controller(hand=hand, buttons={name: 0})
            seen = time.time() + 1.5  # the server may still be acting on it
            while time.time() < seen and not done():
                time.sleep(0.05)
            if done():
                time.sleep(0.2)
                return
            if time.time() > deadline:
                raise TimeoutError(f"waited {timeout:.0f} s for {what}")
            self.say(f"operator: the HUD does not show {what} yet; pressing {button} again")

    def grip(self, on: bool, tries: int = 3) -> None:
        """Clutch in or out. In is always a fresh press (released, then pressed): after any
        hold the arm follows only such a press, as the HUD's "grip again" says. A person
        moves the hand once the HUD shows the arm engaged; on a loaded machine the page's
        frames come late, and a hand moving before then would be lost to the clutch."""
        self.gripping = on
        if not on:
            self.b.controller(hand="right", buttons={"squeeze": 0})
            time.sleep(0.4)
            return
        control = self.rt.control
        for _ in range(tries):
            self._in_time()
            fault = self.rt.robot.fault() or ""
            if "motor power" in fault and self.power_on is not None:
                self.say(f"operator: the HUD says {fault}; powering it on again")
                self.power_on()
            self.b.controller(hand="right", buttons={"squeeze": 0})
            time.sleep(0.3)
            # A person keeps the grip open until the HUD stops saying "grip again": on a
            # loaded machine the page's frames (and so its samples) come few and late, and a
            # release too short for one to reach the server leaves the arm waiting for it.
            deadline = time.time() + 3.0
            while time.time() < deadline and control.arm.needs_release:
                time.sleep(0.05)
            self.b.controller(hand="right", buttons={"squeeze": 1})
            deadline = time.time() + 5.0
            while time.time() < deadline and not control.engaged:
                time.sleep(0.05)
            if control.engaged:
                time.sleep(0.2)
                return
        why = control.hold_reason or (
            "grip again: the release never reached the server" if control.arm.needs_release else "no reason shown"
        )
        self.say(f"operator: the arm did not engage ({why})")

    def trigger(self, value: float) -> None:
        """Set the trigger. After a hold the gripper waits for the trigger to come to its
        opening (the HUD says so): bring it there first, then to `value`."""
        arm = self.rt.control.arm
        if not arm.gripper_follows:
            self.b.controller(hand="right", buttons={"trigger": float(np.clip(1.0 - arm.gripper_target, 0, 1))})
            self.wait_for(lambda: arm.gripper_follows, 20, "the gripper to take the trigger", period=0.05)
        self.b.controller(hand="right", buttons={"trigger": value})

    # -- the arm, through the clutch -------------------------------------------------
    def _pose(self):
        x, y, yaw = self.lab.state().base_pose
        return float(x), float(y), float(yaw)

    def move_hand(self, to, seconds: float) -> None:
        self.b.move(hand="right", to=[float(v) for v in to], seconds=max(0.3, seconds), rate=20)
        self.hand = np.asarray(to, float)
        self._moved_at = time.monotonic()

    def roll(self, quat, seconds: float = 1.5, steps: int = 10) -> None:
        """Turn the hand to `quat` smoothly, as a wrist would, holding still while the HUD
        shows a pause (what the hand does then is dropped)."""
        if self.gripping and self.rt.control.arm.needs_release:
            self.grip(True)
        q0, q1 = np.asarray(self.quat, float), np.asarray(quat, float)
        if np.dot(q0, q1) < 0:
            q1 = -q1
        control = self.rt.control
        for k in range(1, steps + 1):
            deadline = time.time() + 10.0
            while control.hold_reason is not None and time.time() < deadline:
                time.sleep(0.05)
            q = q0 + (q1 - q0) * k / steps
            self.b.controller(hand="right", quaternion=(q / np.linalg.norm(q)).tolist())
            time.sleep(seconds / steps)
        self.quat = list(quat)
        time.sleep(0.5)

    def square_the_jaws(self, tol_deg: float = 8.0) -> None:
        """Look at the gripper and turn the hand by what is missing to have it level and its
        jaws sideways (a late grip or a pause may have dropped part of a turn, and a clutch
        engaged on a tilted gripper keeps the tilt), as a person would."""
        before = None
        for _ in range(3):
            self.wait_until_still(0.3)
            yaw = self._pose()[2]
            axes = rot_z(-yaw) @ self.lab.body_axes("arm_tool")
            along, jaw = axes[:, 0], axes[:, 2]
            # The gripper's axis tilted out of the level, undone about the level line across it.
            tilt = math.atan2(along[2], math.hypot(along[0], along[1]))
            across = np.cross(along, [0.0, 0.0, 1.0])
            level = exp_so3(across / np.linalg.norm(across) * -tilt) if np.linalg.norm(across) > 1e-6 else np.eye(3)
            along, jaw = level @ along, level @ jaw
            # Then the turn about the gripper's own axis that brings the jaw level, the short way.
            phi = math.atan2(-jaw[2], np.cross(along, jaw)[2])
            if abs(phi) > math.pi / 2:
                phi -= math.copysign(math.pi, phi)
            if abs(phi) < math.radians(tol_deg) and abs(tilt) < math.radians(tol_deg):
                return
            self.say(
                f"operator: the jaws are {math.degrees(phi):.0f} deg off sideways, the gripper "
                f"{math.degrees(tilt):.0f} deg off level; turning the hand"
            )
            if before is not None and max(abs(phi - before[0]), abs(tilt - before[1])) < math.radians(3):
                self.say("operator: the arm did not turn with the hand; gripping again")
                self.grip(True)
            before = (phi, tilt)
            turn = exp_so3(along / np.linalg.norm(along) * phi) @ level  # in the body's axes
            hand = XR_TO_ROBOT.T @ turn @ XR_TO_ROBOT @ quat_to_matrix(self.quat)
            self.roll(matrix_to_quat(hand).tolist(), 1.0, steps=6)

    def body_point(self, ahead: float, z: float) -> np.ndarray:
        """The world point `ahead` metres in front of the body centre, at height z."""
        x, y, yaw = self._pose()
        return np.array([x + ahead * math.cos(yaw), y + ahead * math.sin(yaw), z])

    def move_tool(
        self, target_world, speed: float = 0.2, tol: float = 0.012, tries: int = 5, settle: float = 0.6
    ) -> float:
        """Move the gripped tool point to a world position: hand moves, watch, correct."""
        err = last = math.inf
        for _ in range(tries):
            if self.gripping and self.rt.control.arm.needs_release:
                self.say("operator: the HUD says grip again")
                self.grip(True)
            x, y, yaw = self._pose()
            delta = np.asarray(target_world, float) - self.lab.tool_position()
            err = float(np.linalg.norm(delta))
            if err < tol:
                break
            if err > 0.8 * last:
                # The last move did not bring the tool closer: read the HUD's arm line, as a
                # person would. Blocked (pressing on something) or stopped at a limit, moving
                # the hand on would only press harder or walk it away: stop and say so.
                line = self.hud_arm_line()
                self.say(f"operator: the tool is still {1e3 * err:.0f} mm off; the HUD says {line!r}")
                if line.lower().startswith(STOPPED_LINES):
                    break
            last = err
            c, s = math.cos(yaw), math.sin(yaw)
            body = np.array([c * delta[0] + s * delta[1], -s * delta[0] + c * delta[1], delta[2]])
            hand_delta = XR_TO_ROBOT.T @ body  # robot axes -> WebXR axes
            self.move_hand(self.hand + hand_delta, err / speed)
            self.wait_until_still(settle)
        return err

    def wait_until_still(self, settle: float, limit: float = 6.0) -> None:
        """Watch the arm come to rest before judging where it is, as a person would. On a
        loaded machine physics falls behind the wall clock and the page's frames come late:
        a correction judged while the server still reads poses from before the hand stopped,
        or while the HUD shows a pause, would add to a move still under way and overshoot
        into the bottle."""
        time.sleep(settle)
        control = self.rt.control
        deadline, still = time.time() + limit, 0

        def caught_up() -> bool:
            newest = control.arm.newest_sample
            return newest is not None and newest.t > self._moved_at + 0.05 and control.hold_reason is None

        while time.time() < deadline and not caught_up():
            time.sleep(0.05)
        while time.time() < deadline and still < 3:
            still = still + 1 if float(np.abs(self.lab.state().arm_dq).max()) < 0.02 else 0
            time.sleep(0.05)

    def wait_physics(self, seconds: float, limit: float = 20.0) -> None:
        """Wait until the robot has lived `seconds` (its own clock), at most `limit` s."""
        start, deadline = self.lab.state().time, time.time() + limit
        while self.lab.state().time - start < seconds and time.time() < deadline:
            time.sleep(0.05)

    # -- the base, through the pedal -------------------------------------------------
    def drive_to(
        self,
        x: float,
        y: float,
        yaw: float | None = None,
        tol: float = 0.1,
        timeout: float = 60.0,
        speed: float = 0.45,
        turn: float = 0.7,
    ) -> None:
        # `timeout` on the robot's own clock (a busy machine slows the sim, and the base with
        # it), and never more than four times that on the wall's.
        start, deadline = self.lab.state().time, time.time() + 4 * timeout
        try:
            while self.lab.state().time - start < timeout and time.time() < deadline:
                px, py, pyaw = self._pose()
                dx, dy = x - px, y - py
                dist = math.hypot(dx, dy)
                if dist > tol:
                    err = _wrap(math.atan2(dy, dx) - pyaw)
                    w = float(np.clip(1.6 * err, -turn, turn))
                    v = 0.0 if abs(err) > 0.35 else min(speed, 0.9 * dist + 0.05) * math.cos(err)
                elif yaw is not None and abs(_wrap(yaw - pyaw)) > 0.04:
                    v, w = 0.0, float(np.clip(1.6 * _wrap(yaw - pyaw), -turn, turn))
                else:
                    return
                if self.rt.control.base_waiting:  # after a hold: the HUD asks for neutral first
                    self.feet.stand()
                    time.sleep(0.2)
                    continue
                self.feet.lean_for(v, w)
                if self.watch is not None and not self._dropped:
                    gap = np.linalg.norm(self.lab.tool_position() - self.lab.body_position(self.watch))
                    if gap > 0.1:
                        self._dropped = True
                        self.say(
                            f"operator: the bottle left the gripper at base ({px:.2f}, {py:.2f}, {pyaw:.2f}), "
                            f"v {v:.2f} w {w:.2f}, tool {np.round(self.lab.tool_position(), 2).tolist()}"
                        )
                time.sleep(0.05)
            raise TimeoutError(f"could not drive to ({x:.2f}, {y:.2f})")
        finally:
            self.feet.stand()
            time.sleep(0.5)

    def drive_path(
        self, x: float, y: float, yaw: float | None = None, gentle: bool = False, slow: bool = False
    ) -> None:
        """Around obstacles: the way a person would take (A* on the autonomy's map); `gentle`
        while carrying, `slow` while carrying something loosely held."""
        px, py, _ = self._pose()
        autonomy = self.rt.authority.autonomy if self.rt.authority else None
        grid = None
        if autonomy is not None:
            with autonomy.lock:  # a copy, while the autonomy is not changing it
                grid = self._with_tables(autonomy.recorder.map) if autonomy.recorder.map is not None else None
        path = plan_path(grid, (px, py), (x, y), radius=0.45) if grid is not None else None
        # Carrying: no sudden swings; carrying something loosely held: half the pace.
        kw = {"speed": 0.15, "turn": 0.2} if slow else {"speed": 0.3, "turn": 0.35} if gentle else {}
        for wx, wy in (path or [(x, y)])[:-1]:
            self.drive_to(wx, wy, tol=0.25, **kw)
        self.drive_to(x, y, yaw, **kw)

    def _with_tables(self, grid):
        """The map as the operator sees the room: the lidar passes under table tops that
        the raised arm (and what it carries) would hit, so mark them as obstacles."""
        from sgraph_link.grid import OCCUPIED, Grid

        g = Grid(grid.x0, grid.y0, grid.resolution, grid.cells.copy())
        for cx, cy, hx, hy in self.lab.table_tops():
            r0, c0 = g.index(cx - hx, cy - hy)
            r1, c1 = g.index(cx + hx, cy + hy)
            g.cells[max(0, r0) : r1 + 1, max(0, c0) : c1 + 1] = OCCUPIED
        return g

    # -- the job ---------------------------------------------------------------------
    def on_a_table(self, bottle: str) -> bool:
        """Whether the bottle still stands over a table top, not below it (on the floor)."""
        from sim.lab import TABLE_HEIGHT

        bx, by, bz = self.lab.body_position(bottle)
        top = TABLE_HEIGHT - 0.05
        return bz > top and any(abs(bx - cx) <= hx and abs(by - cy) <= hy for cx, cy, hx, hy in self.lab.table_tops())

    def grasp_pose(self, bottle: str) -> tuple[float, float, float]:
        """Stand square to the table edge nearest the bottle, close enough to reach it."""
        bx, by, _ = self.lab.body_position(bottle)
        best = None
        for cx, cy, hx, hy in self.lab.table_tops():
            if abs(bx - cx) <= hx and abs(by - cy) <= hy:
                for nx, ny, d in (
                    (0, 1, cy + hy - by),
                    (0, -1, by - (cy - hy)),
                    (1, 0, cx + hx - bx),
                    (-1, 0, bx - (cx - hx)),
                ):
                    if best is None or d < best[2]:
                        best = (nx, ny, d)
        nx, ny, d = best if best else (0, 1, 0.0)
        stand_off = d + 0.55 + 0.12  # the table edge, half the body, a margin
        return bx + nx * stand_off, by + ny * stand_off, math.atan2(-ny, -nx)

    def pick_up(self, bottle: str) -> bool:
        """Drive up, reach in, close and lift; False where it backed off without closing."""
        gx, gy, gyaw = self.grasp_pose(bottle)
        # Get the hand ready where there is room: jaws sideways, open, tucked in close to the
        # body at the bottle's height, so nothing sticks out over the table while driving up.
        self.grip(True)  # clutch in: the arm follows the hand
        self.trigger(0.0)
        self.roll(ROLL_90)
        self.square_the_jaws()
        self.move_tool(self.body_point(TUCKED_REACH, self.lab.body_position(bottle)[2] + 0.06), tol=ROUGHLY)
        self.grip(False)  # clutch out: the arm holds while the base moves
        self.say(f"operator: driving to {bottle} with the pedal")
        start = self.lab.body_position(bottle)
        self.drive_path(gx, gy, gyaw)
        self.grip(True)
        self.square_the_jaws()  # a tilt the drive or the clutch left would meet the table's edge
        bottle_pos = self.lab.body_position(bottle)
        if np.linalg.norm(bottle_pos - start) > 0.01:
            self.say(f"operator: the bottle moved {1e3 * np.linalg.norm(bottle_pos - start):.0f} mm on the way in")
        axes = self.lab.body_axes("arm_tool")
        jaw = axes[:, 2]  # the finger's side: a gripped bottle sits this way from the tool point
        x, y, yaw = self._pose()
        toward = axes[:, 0] * [1, 1, 0]  # in along the gripper's own axis, level
        toward /= np.linalg.norm(toward)
        # Deep in the jaw (the tool point 2.5 cm past the bottle's centre), so the closing
        # finger cannot squeeze it out of the tip.
        grasp_at = bottle_pos - jaw * JAW_OFFSET + toward * GRASP_DEPTH
        tool = self.lab.tool_position()
        # Up to the bottle's height first, well back from the table's edge; then in.
        back = float(np.dot(tool - grasp_at, toward))
        errors, shifts = [], []
        for target, speed, tol in (
            (grasp_at + toward * min(back, -0.25) + [0, 0, 0.01], 0.2, 0.012),
            (grasp_at - toward * 0.12 + [0, 0, 0.004], 0.15, 0.004),
            (grasp_at + [0, 0, 0.004], 0.06, 0.006),
        ):
            errors.append(self.move_tool(target, speed=speed, tol=tol, tries=8, settle=1.0))
            shifts.append(np.linalg.norm(self.lab.body_position(bottle) - bottle_pos))
        self.say("operator: bottle shift after each move " + ", ".join(f"{1e3 * v:.0f}" for v in shifts) + " mm")
        moved = np.linalg.norm(self.lab.body_position(bottle) - bottle_pos)
        self.say(
            f"operator: jaw {np.round(jaw, 2).tolist()}, axis {np.round(axes[:, 0], 2).tolist()}, "
            f"opening {self.lab.state().gripper_opening:.2f}"
        )
        self.say(
            f"operator: tool at the bottle (moves off by {', '.join(f'{1e3 * e:.0f}' for e in errors)} mm; "
            f"the bottle moved {1e3 * moved:.0f} mm; base at ({x:.2f}, {y:.2f}, {yaw:.2f}))"
        )
        if moved > KNOCKED_ASIDE:
            # Closing now would grip nothing: a person backs off and tries again from where it is.
            self.say(f"operator: the bottle was knocked {1e3 * moved:.0f} mm aside on the way in; backing off")
            return False
        if errors[-1] > REACHED:
            # The arm did not get there (a pause, the reach): closing would grip nothing.
            self.say(f"operator: the tool stopped {1e3 * errors[-1]:.0f} mm short of the grasp; backing off")
            return False
        self.say(f"operator: closing the gripper on {bottle}")
        opening = self.close_gripper()
        if opening < SHUT:
            # The jaws met nothing: lifting now would only sweep the table. A person sees it
            # in the video and backs off to try again from where the bottle is.
            self.say(f"operator: the jaws closed on nothing (opening {opening:.2f}); backing off")
            return False
        self.move_tool(self.lab.tool_position() + [0, 0, 0.18], tol=ROUGHLY)  # lift
        self.move_tool(self.body_point(TUCKED_REACH, self.lab.tool_position()[2]), tol=ROUGHLY)  # in close to carry
        gap = np.linalg.norm(self.lab.tool_position() - self.lab.body_position(bottle))
        self.say(
            f"operator: lifted; the bottle {1e3 * gap:.0f} mm from the tool point, "
            f"gripper {self.lab.state().gripper_opening:.2f}"
        )
        self.grip(False)  # clutch out: the arm holds, the gripper stays closed
        return True

    def close_gripper(self, limit: float = 20.0) -> float:
        """Pull the trigger and watch the jaws close, as a person does in the video: until
        the opening has not moved for a while of the robot's own time (on the bottle, or
        shut), however late physics runs; a hold meanwhile (the gripper waits for the
        trigger again) is answered as the HUD asks. The opening it came to."""
        arm = self.rt.control.arm
        self.trigger(1.0)
        deadline = time.time() + limit
        last = still_since = None
        while time.time() < deadline:
            if not arm.gripper_follows:
                self.trigger(1.0)
            st = self.lab.state()
            if last is not None and abs(st.gripper_opening - last) < 0.002 and arm.gripper_target < 0.01:
                still_since = st.time if still_since is None else still_since
                if st.time - still_since >= JAWS_SETTLED:
                    break
            else:
                still_since = None
            last = st.gripper_opening
            time.sleep(0.05)
        return float(self.lab.state().gripper_opening)

    def let_go_and_back_off(self, bottle: str) -> None:
        """A grasp that missed: open, lift clear and tuck in, ready to try again."""
        self.grip(True)
        self.trigger(0.0)
        self.wait_physics(0.8)
        self.move_tool(self.lab.tool_position() + [0, 0, 0.15], tol=ROUGHLY)
        self.move_tool(self.body_point(TUCKED_REACH, self.lab.tool_position()[2]), tol=ROUGHLY)
        self.grip(False)

    def drop_in_box(
        self, box: str = "waste_box", approach=(1, 0), bottle: str | None = None, slow: bool = False
    ) -> None:
        bx, by, _ = self.lab.body_position(box)
        ax, ay = approach
        self.say("operator: carrying it to the waste box")
        self.watch, self._dropped = bottle, False
        self.drive_path(bx + ax * 0.85, by + ay * 0.85, math.atan2(-ay, -ax), gentle=True, slow=slow)
        self.watch = None
        if bottle is not None:
            gap = np.linalg.norm(self.lab.tool_position() - self.lab.body_position(bottle))
            self.say(f"operator: at the box, the bottle {1e3 * gap:.0f} mm from the tool point")
        self.grip(True)
        # Aim the bottle, not the tool point, at the box: it hangs off the jaw.
        off = np.zeros(3) if bottle is None else self.lab.tool_position() - self.lab.body_position(bottle)
        if np.linalg.norm(off) > 0.1:
            self.say("operator: the bottle is no longer in the gripper")
            off = np.array([0.0, 0.0, 0.08])
        drop = np.array([bx, by, BOX_DROP_BOTTLE_HEIGHT]) + off
        # Over the box's inner half metre, a few centimetres either way: the bottle's base
        # hangs 9 cm above the rim all the way from the carrying height.
        self.move_tool(drop, tol=ROUGHLY, tries=6)
        self.say(
            f"operator: letting go over the box (tool at {np.round(self.lab.tool_position(), 2).tolist()}, "
            f"box at {np.round([bx, by], 2).tolist()})"
        )
        self.trigger(0.0)
        self.wait_physics(1.5)
        if bottle is not None:
            self.say(f"operator: {bottle} now at {np.round(self.lab.body_position(bottle), 2).tolist()}")
        self.move_tool(self.lab.tool_position() + [0, 0, 0.12], tol=ROUGHLY)
        self.roll(IDENTITY, 0.8)
        self.grip(False)
        self.move_hand(HAND_HOME, 1.0)


def bottle_in_box(robot, bottle: str, box: str = "waste_box") -> bool:
    from sim.lab import WASTE_BOX_INNER

    bx, by, bz = robot.body_position(bottle)
    cx, cy, _ = robot.body_position(box)
    ix, iy, h = WASTE_BOX_INNER
    return abs(bx - cx) < ix / 2 and abs(by - cy) < iy / 2 and bz < h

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

from ik.rotations import XR_TO_ROBOT
from pedal.emulator import PedalEmulator, stance
from pedal.mapping import MappingConfig
from sgraph_link.grid import plan_path
from sim.lab import BOTTLE_HALF_HEIGHT, TABLE_HEIGHT

log = logging.getLogger(__name__)

HAND_HOME = np.array([0.2, 1.1, -0.35])  # where the operator's right hand rests (XR, local-floor)
ROLL_90 = [0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4)]  # hand rolled 90 degrees: jaws sideways
IDENTITY = [0.0, 0.0, 0.0, 1.0]
JAW_OFFSET = 0.036  # m from the tool point toward the finger, where a gripped bottle sits
BOX_DROP_HEIGHT = 0.66  # tool height over the waste box when letting go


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
    def __init__(self, browser, runtime, feet: Feet, say=print):
        self.b = browser
        self.rt = runtime
        self.robot = runtime.robot  # the operator's eyes (ground truth): observation only
        self.feet = feet
        self.say = say
        self.hand = HAND_HOME.copy()
        self.quat = list(IDENTITY)
        self.b.controller(hand="right", position=self.hand.tolist(), quaternion=self.quat,
                          buttons={"squeeze": 0, "trigger": 0})
        self.b.controller(hand="left", position=[-0.2, 1.1, -0.35], quaternion=IDENTITY)

    # -- what the HUD shows ----------------------------------------------------------
    def hud(self) -> dict:
        t = self.b.state().get("telemetry") or {}
        return t.get("authority") or {}

    def wait_for(self, pred, timeout: float, what: str, period: float = 0.3):
        deadline = time.time() + timeout
        while time.time() < deadline:
            v = pred()
            if v:
                return v
            time.sleep(period)
        raise TimeoutError(f"waited {timeout:.0f} s for {what}")

    # -- buttons ---------------------------------------------------------------------
    def press(self, button: str, hand: str = "right", hold: float = 0.35) -> None:
        """A press long enough for the page's XR loop (a few frames a second here) to see."""
        name = {"A": "a-button", "B": "b-button", "X": "x-button", "Y": "y-button"}[button]
        self.b.controller(hand=hand, buttons={name: 1})
        time.sleep(hold)
        self.b.controller(hand=hand, buttons={name: 0})
        time.sleep(0.2)

    def grip(self, on: bool) -> None:
        self.b.controller(hand="right", buttons={"squeeze": 1 if on else 0})
        time.sleep(0.4)

    def trigger(self, value: float) -> None:
        self.b.controller(hand="right", buttons={"trigger": value})

    # -- the arm, through the clutch -------------------------------------------------
    def _pose(self):
        x, y, yaw = self.robot.state().base_pose
        return float(x), float(y), float(yaw)

    def move_hand(self, to, seconds: float) -> None:
        self.b.move(hand="right", to=[float(v) for v in to], seconds=max(0.3, seconds), rate=20)
        self.hand = np.asarray(to, float)

    def roll(self, quat, seconds: float = 1.5, steps: int = 10) -> None:
        """Turn the hand to `quat` smoothly, as a wrist would."""
        q0, q1 = np.asarray(self.quat, float), np.asarray(quat, float)
        if np.dot(q0, q1) < 0:
            q1 = -q1
        for k in range(1, steps + 1):
            q = q0 + (q1 - q0) * k / steps
            self.b.controller(hand="right", quaternion=(q / np.linalg.norm(q)).tolist())
            time.sleep(seconds / steps)
        self.quat = list(quat)
        time.sleep(0.5)

    def move_tool(self, target_world, speed: float = 0.2, tol: float = 0.012, tries: int = 5) -> float:
        """Move the gripped tool point to a world position: hand moves, watch, correct."""
        err = math.inf
        for _ in range(tries):
            x, y, yaw = self._pose()
            delta = np.asarray(target_world, float) - self.robot.tool_position()
            err = float(np.linalg.norm(delta))
            if err < tol:
                break
            c, s = math.cos(yaw), math.sin(yaw)
            body = np.array([c * delta[0] + s * delta[1], -s * delta[0] + c * delta[1], delta[2]])
            hand_delta = XR_TO_ROBOT.T @ body  # robot axes -> WebXR axes
            self.move_hand(self.hand + hand_delta, err / speed)
            time.sleep(0.6)
        return err

    # -- the base, through the pedal -------------------------------------------------
    def drive_to(self, x: float, y: float, yaw: float | None = None, tol: float = 0.1, timeout: float = 60.0,
                 speed: float = 0.45) -> None:
        deadline = time.time() + timeout
        try:
            while time.time() < deadline:
                px, py, pyaw = self._pose()
                dx, dy = x - px, y - py
                dist = math.hypot(dx, dy)
                if dist > tol:
                    err = _wrap(math.atan2(dy, dx) - pyaw)
                    w = float(np.clip(1.6 * err, -0.7, 0.7))
                    v = 0.0 if abs(err) > 0.35 else min(speed, 0.9 * dist + 0.05) * math.cos(err)
                elif yaw is not None and abs(_wrap(yaw - pyaw)) > 0.04:
                    v, w = 0.0, float(np.clip(1.6 * _wrap(yaw - pyaw), -0.6, 0.6))
                else:
                    return
                self.feet.lean_for(v, w)
                time.sleep(0.05)
            raise TimeoutError(f"could not drive to ({x:.2f}, {y:.2f})")
        finally:
            self.feet.stand()
            time.sleep(0.5)

    def drive_path(self, x: float, y: float, yaw: float | None = None) -> None:
        """Around obstacles: the way a person would take (A* on the autonomy's map)."""
        px, py, _ = self._pose()
        grid = self.rt.authority.autonomy.recorder.map if self.rt.authority and self.rt.authority.autonomy else None
        path = plan_path(grid, (px, py), (x, y), radius=0.45) if grid is not None else None
        for wx, wy in (path or [(x, y)])[:-1]:
            self.drive_to(wx, wy, tol=0.25)
        self.drive_to(x, y, yaw)

    # -- the job ---------------------------------------------------------------------
    def grasp_pose(self, bottle: str) -> tuple[float, float, float]:
        """Stand square to the table edge nearest the bottle, close enough to reach it."""
        bx, by, _ = self.robot.body_position(bottle)
        m = self.robot.model
        best = None
        for g in range(m.ngeom):
            name = m.geom(g).name
            if not name.endswith("_top"):
                continue
            cx, cy, _ = self.robot.data.geom_xpos[g]
            hx, hy, _ = m.geom_size[g]
            if abs(bx - cx) <= hx and abs(by - cy) <= hy:
                for nx, ny, d in ((0, 1, cy + hy - by), (0, -1, by - (cy - hy)), (1, 0, cx + hx - bx),
                                  (-1, 0, bx - (cx - hx))):
                    if best is None or d < best[2]:
                        best = (nx, ny, d)
        nx, ny, d = best if best else (0, 1, 0.0)
        stand_off = d + 0.55 + 0.12  # the table edge, half the body, a margin
        return bx + nx * stand_off, by + ny * stand_off, math.atan2(-ny, -nx)

    def pick_up(self, bottle: str) -> None:
        gx, gy, gyaw = self.grasp_pose(bottle)
        # Get the hand ready where there is room: jaws sideways, open, up at the bottle's height.
        self.grip(True)  # clutch in: the arm follows the hand
        self.trigger(0.0)
        self.roll(ROLL_90)
        self.move_tool(self.robot.tool_position() + [0, 0, self.robot.body_position(bottle)[2] + 0.06
                                                     - self.robot.tool_position()[2]])
        self.grip(False)  # clutch out: the arm holds while the base moves
        self.say(f"operator: driving to {bottle} with the pedal")
        self.drive_path(gx, gy, gyaw)
        self.grip(True)
        bottle_pos = self.robot.body_position(bottle)
        axes = self.robot.data.body("arm_tool").xmat.reshape(3, 3).copy()
        jaw = axes[:, 2]  # the finger's side: a gripped bottle sits this way from the tool point
        x, y, yaw = self._pose()
        toward = axes[:, 0] * [1, 1, 0]  # in along the gripper's own axis, level
        toward /= np.linalg.norm(toward)
        grasp_at = bottle_pos - jaw * JAW_OFFSET
        tool = self.robot.tool_position()
        # Up to the bottle's height first, well back from the table's edge; then in.
        back = float(np.dot(tool - grasp_at, toward))
        errors = [self.move_tool(grasp_at + toward * min(back, -0.25) + [0, 0, 0.01]),
                  self.move_tool(grasp_at - toward * 0.12 + [0, 0, 0.004]),
                  self.move_tool(grasp_at + [0, 0, 0.004], speed=0.08)]
        moved = np.linalg.norm(self.robot.body_position(bottle) - bottle_pos)
        self.say(f"operator: jaw {np.round(jaw, 2).tolist()}, axis {np.round(axes[:, 0], 2).tolist()}, "
                 f"opening {self.robot.state().gripper_opening:.2f}")
        self.say(f"operator: tool at the bottle (moves off by {', '.join(f'{1e3 * e:.0f}' for e in errors)} mm; "
                 f"the bottle moved {1e3 * moved:.0f} mm; base at ({x:.2f}, {y:.2f}, {yaw:.2f}))")
        self.say(f"operator: closing the gripper on {bottle}")
        self.trigger(1.0)
        time.sleep(1.2)
        self.move_tool(self.robot.tool_position() + [0, 0, 0.18])  # lift
        self.grip(False)  # clutch out: the arm holds, the gripper stays closed

    def drop_in_box(self, box: str = "waste_box", approach=(1, 0)) -> None:
        bx, by, _ = self.robot.body_position(box)
        ax, ay = approach
        self.say("operator: carrying it to the waste box")
        self.drive_path(bx + ax * 0.85, by + ay * 0.85, math.atan2(-ay, -ax))
        self.grip(True)
        self.move_tool([bx, by, BOX_DROP_HEIGHT + 0.12])
        self.move_tool([bx, by, BOX_DROP_HEIGHT])
        self.say("operator: letting go over the box")
        self.trigger(0.0)
        time.sleep(1.5)
        self.move_tool(self.robot.tool_position() + [0, 0, 0.12])
        self.roll(IDENTITY, 0.8)
        self.grip(False)
        self.move_hand(HAND_HOME, 1.0)


def bottle_in_box(robot, bottle: str, box: str = "waste_box") -> bool:
    from sim.lab import WASTE_BOX_INNER

    bx, by, bz = robot.body_position(bottle)
    cx, cy, _ = robot.body_position(box)
    ix, iy, h = WASTE_BOX_INNER
    return abs(bx - cx) < ix / 2 and abs(by - cy) < iy / 2 and bz < h


assert TABLE_HEIGHT and BOTTLE_HALF_HEIGHT

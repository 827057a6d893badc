"""Arm IK, jerk-limited smoothing and clutch retargeting."""

import itertools
import math

import mujoco
import numpy as np
import pytest

from ik.arm_teleop import ArmTeleop
from ik.bench import scripted_hand, xr_sample
from ik.config import load
from ik.retarget import ControllerSample
from ik.rotations import XR_TO_ROBOT, exp_so3, log_so3, matrix_to_quat, quat_to_matrix
from ik.solver import ArmIK
from sim.model import build
from teleop_hardware import description as desc

CFG = load()
DT = CFG.dt


def _grid_targets(ik):
    """Tool poses from a grid over the arm's joint space: reachable by construction."""
    grid = itertools.product([-1.0, 0.0, 1.0], [-1.6, -1.0, -0.5], [1.0, 1.6, 2.3], [0.0, 0.6], [-0.8, 0.5], [0.0, 1.0])
    return [ik.tool_pose(np.array(q)) for q in grid]


def test_solver_reaches_grid_targets_within_1mm_and_1deg():
    ik = ArmIK()
    targets = _grid_targets(ik)
    worst_p, worst_r = 0.0, 0.0
    for t in targets:
        _, pe, re = ik.solve(t, q0=desc.ARM_READY)
        worst_p, worst_r = max(worst_p, pe), max(worst_r, re)
    assert len(targets) == 216
    assert worst_p < 1e-3, worst_p
    assert math.degrees(worst_r) < 1.0, worst_r


def test_ik_solution_puts_the_mujoco_tool_at_the_target():
    ik = ArmIK()
    sim = build(with_lab=False)
    m, d = sim.model, mujoco.MjData(sim.model)
    rng = np.random.default_rng(11)
    for t in rng.choice(_grid_targets(ik), 25, replace=False):
        q, pe, _ = ik.solve(t, q0=desc.ARM_READY)
        mujoco.mj_resetData(m, d)
        for name, v in zip(desc.ARM_JOINTS, q):
            d.qpos[m.jnt_qposadr[m.joint(name).id]] = v
        mujoco.mj_kinematics(m, d)
        body = d.body(desc.BODY_LINK)
        tool_in_body = body.xmat.reshape(3, 3).T @ (d.body(desc.TOOL_FRAME).xpos - body.xpos)
        assert np.linalg.norm(tool_in_body - t[:3, 3]) < 1e-3


def test_xr_to_robot_frame_convention():
    # WebXR forward (-z) is robot +x, WebXR right (+x) is robot -y, WebXR up (+y) is robot +z.
    np.testing.assert_allclose(XR_TO_ROBOT @ [0, 0, -1], [1, 0, 0])
    np.testing.assert_allclose(XR_TO_ROBOT @ [1, 0, 0], [0, -1, 0])
    np.testing.assert_allclose(XR_TO_ROBOT @ [0, 1, 0], [0, 0, 1])
    r = exp_so3([0.3, -0.2, 1.1])
    np.testing.assert_allclose(quat_to_matrix(matrix_to_quat(r)), r, atol=1e-12)
    np.testing.assert_allclose(log_so3(r), [0.3, -0.2, 1.1], atol=1e-12)


def test_60s_trajectory_respects_velocity_acceleration_and_jerk_limits():
    arm = ArmTeleop(q0=desc.ARM_READY)
    n = int(60.0 / DT)
    qs, vs, accs = [], [], []
    for k in range(n):
        t = k * DT
        p, r = scripted_hand(t)
        arm.feed(xr_sample(t, p, r, grip=k > 0))  # a press needs the grip seen released first
        cmd = arm.tick(t)
        qs.append(cmd.q)
        vs.append(arm.joints.velocity)
        accs.append(arm.joints.acceleration)
    qs, vs, accs = map(np.asarray, (qs, vs, accs))
    assert np.all(np.isfinite(qs))
    tol = 1 + 1e-6
    assert np.all(np.abs(vs) <= CFG.max_velocity * tol + 1e-9)
    assert np.all(np.abs(accs) <= CFG.max_acceleration * tol + 1e-9)
    jerk = np.diff(accs, axis=0) / DT
    assert np.all(np.abs(jerk) <= CFG.max_jerk * tol + 1e-6)
    steps = np.abs(np.diff(qs, axis=0))
    assert np.all(steps <= CFG.max_velocity * DT * tol + 1e-12)
    # The arm did move through the workspace (this is not a test of a frozen arm).
    assert np.ptp(qs[:, 0]) > 0.3 and np.ptp(qs[:, 4]) > 0.3


def _run_still(arm, t, p, r, ticks, grip=True):
    for k in range(ticks):
        t += DT
        # A fresh arm engages on a press after the grip was seen released, so the first
        # sample of a fresh arm is a released one.
        arm.feed(xr_sample(t, p, r, grip=grip and not (k == 0 and arm.needs_release)))
        cmd = arm.tick(t)
    return t, cmd


def test_engaging_never_moves_the_arm_and_motion_maps_scaled_and_rotated():
    rng = np.random.default_rng(5)
    arm = ArmTeleop(q0=desc.ARM_READY)
    t = 0.0
    for cycle in range(6):
        # The hand somewhere random, not gripping; the arm at rest.
        p_hand = rng.uniform(-0.5, 0.5, 3)
        r_hand = exp_so3(rng.uniform(-1, 1, 3))
        t, before = _run_still(arm, t, p_hand, r_hand, 150, grip=False)
        q_rest = before.q.copy()
        t, cmd = _run_still(arm, t, p_hand, r_hand, 1, grip=True)  # the instant of engaging
        assert cmd.engaged
        assert np.max(np.abs(cmd.q - q_rest)) < 1e-6
        t, cmd = _run_still(arm, t, p_hand, r_hand, 100, grip=True)  # holding still
        assert np.max(np.abs(cmd.q - q_rest)) < 1e-4
        tool0 = arm.ik.tool_pose(cmd.q)
        # Move the hand by 6 cm in a random direction (robot-aligned axes) and hold.
        d = rng.normal(size=3)
        d *= 0.06 / np.linalg.norm(d)
        t, cmd = _run_still(arm, t, p_hand + d, r_hand, 400, grip=True)
        tool1 = arm.ik.tool_pose(cmd.q)
        moved = tool1[:3, 3] - tool0[:3, 3]
        assert np.linalg.norm(moved - CFG.retarget["translation_scale"] * d) < 2e-3, (cycle, moved, d)
        t, cmd = _run_still(arm, t, p_hand + d, r_hand, 200, grip=False)  # release


def test_the_arm_engages_from_stow_and_follows_without_jumping():
    """The stowed arm rests with the shoulder on its hard limit, inside the IK's margin:
    the first command from there must neither fail (an infeasible QP holds the arm and
    asks for grip again, over and over) nor pull the joint back in by itself."""
    arm = ArmTeleop(q0=desc.ARM_STOW)
    lower = arm.ik.lower_limits  # the margin kept clear of each hard limit
    assert desc.ARM_STOW[1] < lower[1]  # the case: sh1 past the margin at rest
    p_hand, r_hand = np.array([0.2, 1.1, -0.35]), np.eye(3)
    t, cmd = _run_still(arm, 0.0, p_hand, r_hand, 20, grip=False)
    t, cmd = _run_still(arm, t, p_hand, r_hand, 100, grip=True)  # engaged, holding still
    assert cmd.engaged and not arm.needs_release, cmd.clamp
    tool0 = arm.ik.tool_pose(cmd.q)
    stowed = arm.ik.tool_pose(desc.ARM_STOW)
    assert np.linalg.norm(tool0[:3, 3] - stowed[:3, 3]) < 1e-3  # not pulled in without a command
    assert np.abs(cmd.q - desc.ARM_STOW).max() < 0.01
    d = np.array([0.08, 0.0, 0.10])  # forward and up, out of the stow
    q_prev, worst = cmd.q, 0.0
    for k in range(1, 501):
        t, cmd = _run_still(arm, t, p_hand + d * min(1.0, k / 250), r_hand, 1, grip=True)
        worst = max(worst, float(np.abs(cmd.q - q_prev).max()))
        q_prev = cmd.q
        assert cmd.engaged, (k, cmd.clamp)
        assert cmd.q[1] >= desc.ARM_STOW[1] - 1e-9  # never further past the margin
    moved = arm.ik.tool_pose(cmd.q)[:3, 3] - tool0[:3, 3]
    assert np.linalg.norm(moved - CFG.retarget["translation_scale"] * d) < 5e-3, moved
    assert worst <= max(CFG.max_velocity) * DT * 1.01  # no tick moved a joint faster than its limit
    assert cmd.q[1] > lower[1]  # and the shoulder came back inside its margin by moving


def test_release_freezes_the_arm():
    arm = ArmTeleop(q0=desc.ARM_READY)
    t = 0.0
    p, r = np.zeros(3), np.eye(3)
    t, _ = _run_still(arm, t, p, r, 5)
    for k in range(60):  # a fast hand motion, then let go mid-motion
        t += DT
        arm.feed(xr_sample(t, p + [0.0, 0.004 * k, 0.0], r))
        arm.tick(t)
    t, cmd = _run_still(arm, t, p + [0.0, 0.3, 0.0], r, 200, grip=False)
    q_frozen = cmd.q.copy()
    t, cmd = _run_still(arm, t, p + [0.3, -0.3, 0.2], r, 300, grip=False)  # hand wanders, not gripping
    assert np.max(np.abs(cmd.q - q_frozen)) < 1e-9
    assert np.allclose(arm.joints.velocity, 0.0)


@pytest.mark.parametrize(
    "bad",
    [
        dict(position=(float("nan"), 0.0, 0.0)),
        dict(orientation=(0.0, 0.0, 0.0, 0.0)),
        dict(position=(1e6, 0.0, 0.0)),
        dict(orientation=(0.0, float("inf"), 0.0, 1.0)),
    ],
)
def test_bad_samples_are_rejected_with_a_reason_and_the_arm_holds(bad):
    arm = ArmTeleop(q0=desc.ARM_READY)
    t, cmd = _run_still(arm, 0.0, np.zeros(3), np.eye(3), 50)
    q_before = cmd.q.copy()
    good = xr_sample(t + DT, np.zeros(3), np.eye(3))
    sample = ControllerSample(
        good.t, bad.get("position", good.position), bad.get("orientation", good.orientation), grip=True
    )
    reason = arm.feed(sample)
    assert reason is not None
    cmd = arm.tick(t + DT)
    assert np.max(np.abs(cmd.q - q_before)) < 1e-4
    assert sum(arm.rejected.values()) == 1


def test_stale_and_glitching_samples_are_dropped():
    arm = ArmTeleop(q0=desc.ARM_READY)
    t, _ = _run_still(arm, 0.0, np.zeros(3), np.eye(3), 20)
    assert arm.feed(xr_sample(t - 0.5, np.zeros(3), np.eye(3))) is not None  # older than the newest
    assert arm.feed(xr_sample(t + DT, np.array([2.0, 0, 0]), np.eye(3))) is not None  # 2 m in 4 ms


def test_samples_stop_coming_means_hold():
    arm = ArmTeleop(q0=desc.ARM_READY)
    t = 0.0
    for k in range(50):
        t += DT
        arm.feed(xr_sample(t, np.array([0.0, 0.003 * k, 0.0]), np.eye(3), grip=k > 0))
        arm.tick(t)
    for _ in range(400):  # the link goes quiet for 1.6 s
        t += DT
        cmd = arm.tick(t)
    assert not cmd.engaged
    assert np.allclose(arm.joints.velocity, 0.0)


def test_unreachable_target_is_clamped_to_the_workspace_with_a_reason():
    arm = ArmTeleop(q0=desc.ARM_READY)
    t, _ = _run_still(arm, 0.0, np.zeros(3), np.eye(3), 5)
    t, cmd = _run_still(arm, t, np.array([3.0, 0.0, 0.0]), np.eye(3), 1)
    assert cmd.clamp is None or "reach" in cmd.clamp  # the jump filter may hold the first one
    arm2 = ArmTeleop(q0=desc.ARM_READY)
    t = 0.0
    clamps = set()
    for k in range(1500):
        t += DT
        arm2.feed(xr_sample(t, np.array([min(0.002 * k, 1.5), 0.0, 0.0]), np.eye(3), grip=k > 0))
        cmd = arm2.tick(t)
        clamps.add(cmd.clamp)
    assert "beyond reach" in clamps
    tool = arm2.ik.tool_pose(cmd.q)[:3, 3]
    assert np.linalg.norm(tool - np.array(CFG.workspace["shoulder"])) <= CFG.workspace["reach"] + 0.01


def test_trigger_closes_the_gripper_smoothly():
    arm = ArmTeleop(q0=desc.ARM_READY, gripper0=1.0)
    t = 0.0
    openings = []
    for k in range(200):
        t += DT
        # Released at first (the open gripper's own opening: the trigger takes it), then pressed.
        arm.feed(xr_sample(t, np.zeros(3), np.eye(3), grip=False, trigger=1.0 if k else 0.0))
        openings.append(arm.tick(t).gripper)
    assert openings[-1] == pytest.approx(0.0, abs=1e-6)
    assert np.max(np.abs(np.diff(openings))) <= CFG.gripper["max_velocity"] * DT + 1e-9


def test_a_grip_held_through_a_hold_does_not_move_the_arm_until_pressed_again():
    arm = ArmTeleop(q0=desc.ARM_READY)
    t, _ = _run_still(arm, 0.0, np.zeros(3), np.eye(3), 5)  # released, then pressed: engaged
    t, cmd = _run_still(arm, t, np.zeros(3), np.eye(3), 5)
    assert cmd.engaged
    arm.hold()  # a hand-over, an e-stop reset, a reconnect
    q_held = arm.joints.position.copy()
    for k in range(100):  # the grip still held, the hand moving 10 cm
        t += DT
        arm.feed(xr_sample(t, np.array([0.0, 0.001 * k, 0.0]), np.eye(3), grip=True))
        cmd = arm.tick(t)
    assert not cmd.engaged and arm.needs_release
    assert np.max(np.abs(cmd.q - q_held)) < 0.02  # only the brake's last few mm
    t, cmd = _run_still(arm, t, np.array([0.0, 0.1, 0.0]), np.eye(3), 3, grip=False)
    t, cmd = _run_still(arm, t, np.array([0.0, 0.1, 0.0]), np.eye(3), 3, grip=True)
    assert cmd.engaged  # released and pressed again: the arm follows from here


def test_a_release_made_after_the_hold_counts_even_from_a_sample_too_old_to_steer_by():
    """A loaded machine delivers the release late: a sample older than the sample timeout
    still shows the operator let go after the hold, so the next press engages; one made
    before the hold does not, and without the hold's time only a timely sample counts."""
    arm = ArmTeleop(q0=desc.ARM_READY, sample_timeout=0.3)
    t, cmd = _run_still(arm, 0.0, np.zeros(3), np.eye(3), 5)
    t, cmd = _run_still(arm, t, np.zeros(3), np.eye(3), 5)
    assert cmd.engaged
    arm.hold(t)
    held = t
    arm.feed(xr_sample(held - 0.1, np.zeros(3), np.eye(3), grip=False))  # let go before the hold
    arm.tick(held + 1.0)
    assert arm.needs_release
    arm.release_seen(held - 0.05)
    assert arm.needs_release
    arm.feed(xr_sample(held + 0.1, np.zeros(3), np.eye(3), grip=False))  # after it, 0.9 s old
    arm.tick(held + 1.0)
    assert not arm.needs_release
    t, cmd = _run_still(arm, held + 1.0, np.zeros(3), np.eye(3), 3, grip=True)
    assert cmd.engaged
    other = ArmTeleop(q0=desc.ARM_READY, sample_timeout=0.3)
    other.hold()  # no time: the late release cannot be placed after it
    other.release_seen(1e9)
    other.feed(xr_sample(5.0, np.zeros(3), np.eye(3), grip=False))
    other.tick(6.0)
    assert other.needs_release


def test_the_gripper_keeps_its_opening_until_the_trigger_comes_to_it():
    arm = ArmTeleop(q0=desc.ARM_READY, gripper0=0.0)  # closed on a bottle
    t, openings = 0.0, []
    for trigger in [0.0] * 150 + list(np.linspace(0.0, 1.0, 50)) + list(np.linspace(1.0, 0.6, 100)) + [0.6] * 200:
        t += DT
        arm.feed(xr_sample(t, np.zeros(3), np.eye(3), grip=False, trigger=float(trigger)))
        openings.append(arm.tick(t).gripper)
    # The released trigger (desired: open) did not drop the bottle; once the trigger rose to
    # the gripper's closed opening the gripper followed it back to 0.4 open.
    assert max(openings[:200]) < 0.05
    assert arm.gripper_follows
    assert openings[-1] == pytest.approx(0.4, abs=0.02)


def test_a_clutch_out_arm_holds_where_the_robot_measures_it_never_where_it_was():
    """A robot backend that starts elsewhere (a real Spot's arm wherever it was left) or
    an arm moved by someone else: the held arm takes the measured joints, and engaging
    there never drives it back to the old hold."""
    arm = ArmTeleop(q0=desc.ARM_STOW)
    t, cmd = _run_still(arm, 0.0, [0.2, 1.1, -0.35], np.eye(3), 20, grip=False)
    assert np.abs(cmd.q - desc.ARM_STOW).max() < 1e-6
    assert arm.follow_measured(desc.ARM_READY)
    assert not arm.follow_measured(desc.ARM_READY + 0.01)  # within the servo's own error: no change
    t, cmd = _run_still(arm, t, [0.2, 1.1, -0.35], np.eye(3), 5, grip=False)
    assert np.abs(cmd.q - desc.ARM_READY).max() < 1e-6
    t, cmd = _run_still(arm, t, [0.2, 1.1, -0.35], np.eye(3), 200, grip=True)
    assert cmd.engaged and np.abs(cmd.q - desc.ARM_READY).max() < 1e-4
    assert not arm.follow_measured(desc.ARM_STOW)  # engaged: the operator commands, not the sensor

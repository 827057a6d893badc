"""An arm of another make, known only through its URDF: the IK, the limits, the
smoothing and the workspace built from it, on the same paths as the Spot arm's tests
(tests/test_ik.py): sweeps, a stretch past the reach, the wrist through alignment."""

import itertools
import math

import mujoco
import numpy as np
import pytest

from ik.arm_teleop import ArmTeleop
from ik.bench import scripted_hand, xr_sample
from ik.config import load
from ik.solver import ArmIK
from sim.ros2_robot import model
from teleop_hardware.arm import arm_from_urdf, spot_arm

KEEPOUT = model.ARM_KEEPOUT
ARM = arm_from_urdf(
    model.urdf(),
    model.ARM_JOINTS,
    floor_z=model.ARM_FLOOR_Z,
    keepout=KEEPOUT,
    stow=model.ARM_STOW,
    ready=model.ARM_READY,
)
CFG = load(arm=ARM)
DT = CFG.dt


def test_the_arm_is_read_from_its_urdf_with_its_own_ranges_and_speeds():
    assert ARM.joints == model.ARM_JOINTS and ARM.tool_frame == model.TOOL_FRAME and ARM.dof == 6
    for lim, joint in zip(ARM.limits, model.ARM):
        assert (lim.lower, lim.upper, lim.velocity) == (joint.lower, joint.upper, joint.velocity)
    # Teleoperation's speeds: a fraction of the URDF's, never above the cap; not the Spot's.
    assert np.all(CFG.max_velocity <= ARM.velocity() * 0.5 + 1e-12) and np.all(CFG.max_velocity <= 1.5)
    assert not np.allclose(CFG.max_velocity, load().max_velocity)
    assert np.allclose(ARM.shoulder, np.add(model.ARM_MOUNT, model.ARM[0].origin))
    assert spot_arm().joints != ARM.joints


def _grid_targets(ik):
    """Tool poses from a grid over the arm's joint space: reachable by construction, and
    clear of its singular poses (manipulability under the IK's damping threshold, where it
    slows and stops short by design)."""
    grid = itertools.product([-1.0, 0.0, 1.0], [-0.6, 0.3, 0.9], [0.6, 1.2, 1.8], [-2.0, -1.0], [-1.2, 1.0], [0.0, 1.0])
    out = []
    for q in grid:
        pose = ik.tool_pose(np.array(q))
        jac = ik.arm_jacobian()
        if np.sqrt(max(np.linalg.det(jac @ jac.T), 0.0)) > 2 * float(CFG.ik["manipulability_threshold"]):
            out.append(pose)
    return out


def test_its_ik_reaches_grid_targets_within_1mm_and_1deg_and_puts_the_mujoco_tool_there():
    ik = ArmIK(CFG)
    sim = model.build()
    m, d = sim, mujoco.MjData(sim)
    targets = _grid_targets(ik)
    worst_p, worst_r = 0.0, 0.0
    rng = np.random.default_rng(3)
    checked = set(rng.choice(len(targets), 20, replace=False).tolist())
    for i, t in enumerate(targets):
        q, pe, re = ik.solve(t, q0=ARM.ready)
        worst_p, worst_r = max(worst_p, pe), max(worst_r, re)
        assert np.all(q >= ARM.lower()) and np.all(q <= ARM.upper())
        if i in checked:  # the MuJoCo robot, built from the same tables, puts its tool there
            mujoco.mj_resetData(m, d)
            for name, v in zip(ARM.joints, q):
                d.qpos[m.jnt_qposadr[m.joint(name).id]] = v
            mujoco.mj_kinematics(m, d)
            base = d.body("base_link")
            tool = base.xmat.reshape(3, 3).T @ (d.body(model.TOOL_FRAME).xpos - base.xpos)
            assert np.linalg.norm(tool - t[:3, 3]) < 1e-3
    assert len(targets) >= 100, len(targets)  # most of the grid
    assert worst_p < 1e-3, worst_p
    assert math.degrees(worst_r) < 1.0, worst_r


def test_60s_adversarial_path_respects_its_velocity_acceleration_and_jerk_limits():
    arm = ArmTeleop(CFG, q0=ARM.ready)
    fk = ArmIK(CFG)
    n = int(60.0 / DT)
    qs, vs, accs, tools = [], [], [], []
    for k in range(n):
        t = k * DT
        p, r = scripted_hand(t)
        arm.feed(xr_sample(t, p, r, grip=k > 0))  # a press needs the grip seen released first
        cmd = arm.tick(t)
        qs.append(cmd.q)
        vs.append(arm.joints.velocity)
        accs.append(arm.joints.acceleration)
        if k % 50 == 0:
            tools.append(fk.tool_pose(cmd.q)[:3, 3])
    qs, vs, accs, tools = map(np.asarray, (qs, vs, accs, tools))
    assert np.all(np.isfinite(qs))
    tol = 1 + 1e-6
    assert np.all(np.abs(vs) <= CFG.max_velocity * tol + 1e-9)
    assert np.all(np.abs(accs) <= CFG.max_acceleration * tol + 1e-9)
    jerk = np.diff(accs, axis=0) / DT
    assert np.all(np.abs(jerk) <= CFG.max_jerk * tol + 1e-6)
    assert np.all(np.abs(np.diff(qs, axis=0)) <= CFG.max_velocity * DT * tol + 1e-12)
    assert np.all(qs >= ARM.lower() - 1e-9) and np.all(qs <= ARM.upper() + 1e-9)
    # The arm did move through the workspace, and its tool stayed out of the body and above the floor.
    assert np.ptp(tools, axis=0).min() > 0.1, np.ptp(tools, axis=0)
    assert np.all(tools[:, 2] >= model.ARM_FLOOR_Z - 0.02)
    inside = np.all((tools > np.add(KEEPOUT[0], 0.02)) & (tools < np.subtract(KEEPOUT[1], 0.02)), axis=1)
    assert not inside.any()


def test_the_same_path_without_the_smoothing_would_break_its_limits():
    """The limits above are this arm's, and binding: the IK's raw answer on the same path
    moves faster than the smoothing lets the arm."""
    ik = ArmIK(CFG)
    ik.set_q(ARM.ready)
    arm = ArmTeleop(CFG, q0=ARM.ready)
    raw = []
    for k in range(int(30.0 / DT)):
        t = k * DT
        p, r = scripted_hand(t)
        arm.feed(xr_sample(t, p, r, grip=k > 0))
        arm.tick(t)
        raw.append(arm.intent.ik_q)
    speed = np.abs(np.diff(np.asarray(raw), axis=0)).max(axis=0) / DT
    assert np.any(speed > CFG.max_velocity * 1.5), speed


@pytest.mark.parametrize("bad", ["velocity", "range"])
def test_a_urdf_joint_without_a_speed_or_a_range_is_refused(bad):
    urdf = model.urdf()
    urdf = urdf.replace(' velocity="2"', "", 1) if bad == "velocity" else urdf.replace(' lower="-2.2"', "", 1)
    with pytest.raises(ValueError, match="no speed limit" if bad == "velocity" else "no range"):
        arm_from_urdf(urdf, model.ARM_JOINTS)

"""The simulated Spot: one description for sim and IK, base and arm behaviour, grasping."""

import math

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from sim.lab import BOTTLE_HALF_HEIGHT
from sim.model import build
from sim.robot import SimRobot
from teleop_hardware import description as desc


@pytest.fixture(scope="module")
def sim_model():
    return build()


def test_model_compiles_with_lab_and_labels(sim_model):
    m = sim_model.model
    assert m.opt.timestep <= 0.002
    labels = {o.label for o in sim_model.objects}
    assert {"person", "bottle", "door", "waste_box"} <= labels
    for o in sim_model.objects:
        assert m.body(o.body).id > 0
    for j in desc.ARM_JOINTS:
        assert m.actuator(f"{j}_pos").id >= 0


def test_urdf_and_mujoco_agree_on_arm_forward_kinematics(sim_model):
    """Pinocchio on the URDF and MuJoCo on its compiled scene: same tool pose, 1e-6 m."""
    pmodel = pin.buildModelFromUrdf(str(desc.URDF_PATH))
    pdata = pmodel.createData()
    tool = pmodel.getFrameId(desc.TOOL_FRAME)
    m = sim_model.model
    d = mujoco.MjData(m)
    rng = np.random.default_rng(7)
    ranges = m.jnt_range[[m.joint(j).id for j in desc.ARM_JOINTS]]
    body_id = m.body(desc.BODY_LINK).id
    for _ in range(50):
        q_arm = rng.uniform(ranges[:, 0], ranges[:, 1])
        q = pin.neutral(pmodel)
        mujoco.mj_resetData(m, d)
        d.qpos[m.jnt_qposadr[m.joint("base_x").id]] = rng.uniform(-3, 3)
        d.qpos[m.jnt_qposadr[m.joint("base_yaw").id]] = rng.uniform(-3, 3)
        for name, v in zip(desc.ARM_JOINTS, q_arm):
            q[pmodel.joints[pmodel.getJointId(name)].idx_q] = v
            d.qpos[m.jnt_qposadr[m.joint(name).id]] = v
        pin.framesForwardKinematics(pmodel, pdata, q)
        mujoco.mj_kinematics(m, d)
        r_body = d.xmat[body_id].reshape(3, 3)
        p_mj = r_body.T @ (d.xpos[m.body(desc.TOOL_FRAME).id] - d.xpos[body_id])
        rot_mj = r_body.T @ d.xmat[m.body(desc.TOOL_FRAME).id].reshape(3, 3)
        placement = pdata.oMf[tool]
        np.testing.assert_allclose(p_mj, placement.translation, atol=1e-6)
        np.testing.assert_allclose(rot_mj, placement.rotation, atol=1e-6)


def _expected_distance(v, accel, duration):
    """Distance of a trapezoid: ramp to v, hold until the command expires, ramp down."""
    t_ramp = v / accel
    return v * t_ramp + v * (duration - t_ramp)


def test_base_velocity_command_moves_expected_distance_and_stops_after_timeout():
    robot = SimRobot()
    start = robot.state().base_pose.copy()
    lim = robot.base.limits
    robot.command_base(1.0, 0.0, 0.0, timeout=2.0)
    robot.run_for(1.0)
    assert robot.state().base_velocity[0] == pytest.approx(1.0, abs=1e-6)
    robot.run_for(3.0)  # the command expired at 2 s; no new command
    s = robot.state()
    assert np.allclose(s.base_velocity, 0.0)
    moved = s.base_pose[:2] - start[:2]
    assert moved[0] == pytest.approx(_expected_distance(1.0, lim.linear_accel, 2.0), abs=0.01)
    assert abs(moved[1]) < 0.005
    before = s.base_pose.copy()
    robot.run_for(1.0)
    assert np.allclose(robot.state().base_pose, before, atol=1e-3), "base must stay stopped"


def test_base_velocity_is_in_the_body_frame():
    robot = SimRobot(base_pose=(2.0, 7.5, math.pi / 2))  # facing +y
    robot.command_base(0.5, 0.0, 0.0, timeout=1.0)
    robot.run_for(2.0)
    pose = robot.state().base_pose
    assert pose[1] - 7.5 == pytest.approx(_expected_distance(0.5, robot.base.limits.linear_accel, 1.0), abs=0.01)
    assert abs(pose[0] - 2.0) < 0.005


def test_base_yaw_rate_and_stop():
    robot = SimRobot()
    robot.command_base(0.0, 0.0, 0.5, timeout=10.0)
    robot.run_for(2.0)
    robot.stop_base()
    robot.run_for(1.0)
    s = robot.state()
    expected = _expected_distance(0.5, robot.base.limits.yaw_accel, 2.0)
    assert s.base_pose[2] == pytest.approx(expected, abs=0.01)
    assert s.base_velocity[2] == 0.0


def test_base_rejects_nan_command_and_keeps_previous():
    robot = SimRobot()
    robot.command_base(0.4, 0.0, 0.0, timeout=1.0)
    with pytest.raises(ValueError):
        robot.command_base(float("nan"), 0.0, 0.0)
    robot.run_for(0.5)
    assert robot.state().base_velocity[0] > 0.3


def test_base_stalls_against_a_wall_without_winding_up():
    robot = SimRobot(base_pose=(1.2, 7.5, math.pi))  # facing the west wall, 1.2 m away
    robot.command_base(1.0, 0.0, 0.0, timeout=3.0)
    robot.run_for(3.0)
    x = robot.state().base_pose[0]
    assert x > 0.55, "the body shell must not pass through the wall"
    robot.command_base(-0.5, 0.0, 0.0, timeout=0.5)
    robot.run_for(0.2)
    assert robot.state().base_pose[0] >= x - 0.02, "backing off starts from where the base is, not a jump"


def test_arm_reaches_joint_targets():
    robot = SimRobot(arm_q=desc.ARM_READY)
    rng = np.random.default_rng(3)
    for _ in range(4):
        target = desc.ARM_READY + rng.uniform(-0.4, 0.4, 6)
        robot.command_arm(target)
        robot.run_for(2.0)
        err = np.abs(robot.state().arm_q - target)
        assert err.max() < 0.01, err


def test_arm_target_nan_rejected_and_out_of_range_clamped():
    robot = SimRobot()
    with pytest.raises(ValueError):
        robot.command_arm([0, float("nan"), 0, 0, 0, 0])
    robot.command_arm([0, -1.2, 1.9, 0, 5.0, 0])  # wr0 beyond its limit
    robot.run_for(2.0)
    assert robot.state().arm_q[4] == pytest.approx(1.8326, abs=0.01)


def _grasp_configuration(robot, height):
    """Wrist level, jaws closing sideways, tool point at `height`: bisect on the shoulder."""
    m, d = robot.model, mujoco.MjData(robot.model)
    lo, hi = -1.6, -0.2
    for _ in range(40):
        sh1 = 0.5 * (lo + hi)
        el0 = 1.7
        q = np.array([0.0, sh1, el0, 0.0, -(sh1 + el0), math.pi / 2])
        d.qpos[:] = robot.data.qpos
        d.qpos[robot._arm_qadr] = q
        mujoco.mj_kinematics(m, d)
        z = d.body(desc.TOOL_FRAME).xpos[2]
        lo, hi = (sh1, hi) if z > height else (lo, sh1)
    return q, d.body(desc.TOOL_FRAME).xpos.copy(), d.body(desc.TOOL_FRAME).xmat.reshape(3, 3).copy()


def test_grasped_bottle_can_be_lifted():
    robot = SimRobot(base_pose=(6.0, 2.75, math.pi / 2))  # facing table_1 from the south
    bottle_center_height = 0.75 + BOTTLE_HALF_HEIGHT
    q, _, rot = _grasp_configuration(robot, bottle_center_height)
    robot.command_gripper(1.0)
    robot.command_arm(q)
    robot.data.qpos[robot._arm_qadr] = q  # start in the grasp pose: this test is about holding
    robot.data.ctrl[robot._arm_act] = q  # and the servos' set-point with it
    robot.run_for(1.0)
    tool = robot.tool_position()
    # Bottle between the jaws: offset from the tool point toward the finger by its radius.
    jaw_normal = rot[:, 2]
    pos = tool + jaw_normal * 0.036
    robot.place_object("bottle_1", [pos[0], pos[1], 0.75 + BOTTLE_HALF_HEIGHT])
    robot.run_for(0.5)
    robot.command_gripper(0.0)
    robot.run_for(1.0)
    z0 = robot.body_position("bottle_1")[2]
    lifted = q.copy()
    lifted[1] -= 0.35
    lifted[4] += 0.35
    robot.command_arm(lifted)
    robot.run_for(2.0)
    z1 = robot.body_position("bottle_1")[2]
    assert z1 - z0 > 0.1, (z0, z1)
    assert np.linalg.norm(robot.body_position("bottle_1") - robot.tool_position()) < 0.08
    robot.command_gripper(1.0)  # and it falls when released
    robot.run_for(1.5)
    assert robot.body_position("bottle_1")[2] < z1 - 0.05

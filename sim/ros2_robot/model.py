"""The robot of another make: a wheeled base with a six-joint arm and a one-finger
gripper, its MuJoCo model and the URDF it publishes on `robot_description`, both built
from the same tables.

The body glides on servoed planar joints (x, y, yaw: the velocity the wheels would
give, within the base's limits, as the Spot's sim does); the wheels turn to match, so
`joint_states` reads as a real base's. The arm is not the Spot's: its own chain
(shoulder pan, lift, elbow, three wrist joints, axes z y y y z y as common industrial
arms have), its own ranges and speeds; the server knows it only through the URDF.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

WHEEL_RADIUS = 0.1
TRACK = 0.5  # m between the left and right wheels
WHEELBASE = 0.4
BODY = (0.6, 0.45, 0.2)  # m
WHEELS = ("front_left_wheel_joint", "front_right_wheel_joint", "rear_left_wheel_joint", "rear_right_wheel_joint")
PLANAR = ("base_x", "base_y", "base_yaw")
#: Where the arm stands on the body (m, base_link frame): the front of its top plate.
ARM_MOUNT = (0.15, 0.0, BODY[2] / 2)


@dataclass(frozen=True)
class ArmJoint:
    """One joint of the arm: its parent link, origin in it, axis, range (rad) and top speed (rad/s)."""

    name: str
    parent: str
    child: str
    origin: tuple[float, float, float]
    axis: tuple[float, float, float]
    lower: float
    upper: float
    velocity: float
    length: float  # the child link's drawn length along its z (m)


ARM = (
    ArmJoint("joint1", "arm_base_link", "link1", (0, 0, 0.08), (0, 0, 1), -3.05, 3.05, 2.0, 0.06),
    ArmJoint("joint2", "link1", "link2", (0, 0, 0.06), (0, 1, 0), -2.2, 2.2, 2.0, 0.40),
    ArmJoint("joint3", "link2", "link3", (0, 0, 0.40), (0, 1, 0), -2.7, 2.7, 2.5, 0.35),
    ArmJoint("joint4", "link3", "link4", (0, 0, 0.35), (0, 1, 0), -3.05, 3.05, 3.0, 0.08),
    ArmJoint("joint5", "link4", "link5", (0, 0, 0.08), (0, 0, 1), -3.05, 3.05, 3.0, 0.08),
    ArmJoint("joint6", "link5", "link6", (0, 0, 0.08), (0, 1, 0), -3.05, 3.05, 3.5, 0.0),
)
ARM_JOINTS = tuple(j.name for j in ARM)
#: The tool frame: on the last joint's axis, x along it (the approach direction).
TOOL_FRAME = "tool0"
TOOL_ORIGIN = ((0.0, 0.10, 0.0), (0.0, 0.0, 1.5708))  # xyz, rpy in link6
GRIPPER_JOINT = "gripper_finger_joint"
#: The finger's hinge in the tool frame, and its angle open (closed is 0).
GRIPPER_HINGE = (-0.08, 0.0, 0.02)
GRIPPER_OPEN = -0.8
#: Poses (rad): folded over the body's front, and the tool 0.7 m ahead of the mount, both
#: pointing forward with the wrist clear of its singular pose (joint5 at a quarter turn).
ARM_STOW = (0.0, -0.6, 2.6, -2.0, -1.5708, 0.0)
ARM_READY = (0.0, 0.8, 1.2, -2.0, -1.5708, 0.0)
#: The tool stays above this and out of this box around the body (m, base_link frame): the
#: floor is WHEEL_RADIUS + 0.02 below base_link. For the backend's configuration.
ARM_FLOOR_Z = -0.07
ARM_KEEPOUT = ((-0.35, -0.28, -0.2), (0.35, 0.28, 0.15))


@dataclass(frozen=True)
class BaseLimits:
    """How fast the base goes and speeds up."""

    max_speed: float = 1.0  # m/s
    max_turn: float = 1.5  # rad/s
    max_accel: float = 1.5  # m/s^2
    max_turn_accel: float = 3.0  # rad/s^2


def _wheel_positions():
    for name in WHEELS:
        x = WHEELBASE / 2 if name.startswith("front") else -WHEELBASE / 2
        y = TRACK / 2 if "left" in name else -TRACK / 2
        yield name, x, y


def _rpy_quat(rpy) -> list[float]:
    q = np.zeros(4)
    mujoco.mju_euler2Quat(q, np.asarray(rpy, float), "XYZ")
    return q.tolist()


def camera_rig():
    """Its stereo fisheye pair: on the front of the top plate, before the arm, as the Spot's
    sits at the base of its arm (the same rig, so the same renderer draws it)."""
    from sim.model import CameraRigConfig

    return CameraRigConfig(mount=(BODY[0] / 2 - 0.03, 0.0, BODY[2] / 2 + 0.05), pitch_deg=10.0)


def build(arm: bool = True, lab: bool = False):
    return build_world(arm, lab).model


def build_world(arm: bool = True, lab: bool = False, cameras: bool = False):
    """The robot alone on a floor, or in the drug lab of the Spot's sim (its walls, doors,
    tables, bottles and person), the robot's geoms in the group perception's rays skip;
    with `cameras`, its stereo fisheye rig (a `SimModel`, which the sim's renderer takes)."""
    from sim.lab import ROBOT_CONAFFINITY, ROBOT_CONTYPE, add_lab
    from sim.model import ROBOT_GEOM_GROUP, SimModel, add_eyes, set_render_options

    spec = mujoco.MjSpec()
    spec.modelname = "wheeled_base_arm" if arm else "wheeled_base"
    spec.compiler.degree = False  # ranges in radians, as the URDF gives them
    spec.option.timestep = 0.005
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST  # stiff velocity servos stay stable
    objects, doors = add_lab(spec) if lab else ([], {})
    if not lab:
        spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[20, 20, 0.1], rgba=[0.5, 0.5, 0.5, 1])
    base = spec.worldbody.add_body(name="base_link", pos=[0, 0, WHEEL_RADIUS + 0.02])
    for name, axis, kind in zip(PLANAR, ([1, 0, 0], [0, 1, 0], [0, 0, 1]), ("slide", "slide", "hinge")):
        jtype = mujoco.mjtJoint.mjJNT_SLIDE if kind == "slide" else mujoco.mjtJoint.mjJNT_HINGE
        base.add_joint(name=name, type=jtype, axis=axis, damping=0.0)
        spec.add_actuator(name=f"{name}_vel", target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT).set_to_velocity(
            kv=2000.0 if kind == "slide" else 100.0
        )
    base.add_geom(
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[b / 2 for b in BODY],
        mass=40.0,
        rgba=[0.9, 0.7, 0.1, 1],
        contype=ROBOT_CONTYPE,
        conaffinity=ROBOT_CONAFFINITY,
        group=ROBOT_GEOM_GROUP,
    )
    rig = camera_rig()
    if cameras:
        set_render_options(spec, rig)
        add_eyes(spec, base, rig)
    else:  # where its cameras would look from, for perception's detector
        base.add_site(name="eye_left", pos=list(rig.eye_position("left")))
    for name, x, y in _wheel_positions():
        wheel = base.add_body(name=name.replace("_joint", ""), pos=[x, y, -0.02], quat=[0.7071068, 0.7071068, 0, 0])
        wheel.add_joint(name=name, type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 0, 1])
        wheel.add_geom(
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            size=[WHEEL_RADIUS, 0.03, 0],
            mass=1.0,
            rgba=[0.1, 0.1, 0.1, 1],
            contype=0,
            conaffinity=0,
            group=ROBOT_GEOM_GROUP,
        )
        spec.add_actuator(name=f"{name}_vel", target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT).set_to_velocity(kv=0.5)
    if arm:
        _build_arm(spec, base)
    if not lab:
        spec.option.gravity = [0, 0, 0]  # the planar joints carry the body; nothing falls
    return SimModel(model=spec.compile(), objects=objects, door_targets=doors, rig=rig)


def _build_arm(spec, base) -> None:
    """The arm's bodies and position servos (stiff, damped: a joint trajectory controller's
    tracking, not its dynamics; gravity compensated, as a real arm's controller does); its
    geoms touch nothing (the sim checks no contact)."""
    from sim.model import ROBOT_GEOM_GROUP

    bodies = {"arm_base_link": base.add_body(name="arm_base_link", pos=list(ARM_MOUNT))}
    grey = [0.75, 0.75, 0.8, 1]
    bodies["arm_base_link"].add_geom(
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[0.06, 0.04, 0],
        pos=[0, 0, 0.04],
        mass=2.0,
        rgba=grey,
        contype=0,
        group=ROBOT_GEOM_GROUP,
    )
    for j in ARM:
        body = bodies[j.parent].add_body(name=j.child, pos=list(j.origin), gravcomp=1.0)
        body.add_joint(name=j.name, type=mujoco.mjtJoint.mjJNT_HINGE, axis=list(j.axis), range=[j.lower, j.upper])
        body.add_geom(
            type=mujoco.mjtGeom.mjGEOM_CAPSULE,
            fromto=[0, 0, 0, 0, 0, max(j.length, 0.02)],
            size=[0.04, 0, 0],
            mass=1.0,
            rgba=grey,
            contype=0,
            conaffinity=0,
            group=ROBOT_GEOM_GROUP,
        )
        spec.add_actuator(name=f"{j.name}_pos", target=j.name, trntype=mujoco.mjtTrn.mjTRN_JOINT).set_to_position(
            kp=400.0, kv=40.0
        )
        bodies[j.child] = body
    xyz, rpy = TOOL_ORIGIN
    tool = bodies["link6"].add_body(name=TOOL_FRAME, pos=list(xyz), quat=_rpy_quat(rpy), gravcomp=1.0)
    dark = [0.2, 0.2, 0.25, 1]
    touch_nothing = {"contype": 0, "conaffinity": 0, "group": ROBOT_GEOM_GROUP}
    tool.add_geom(
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[0.04, 0.025, 0.006],
        pos=[-0.04, 0, -0.02],
        mass=0.2,
        rgba=dark,
        **touch_nothing,
    )
    finger = tool.add_body(name="gripper_finger", pos=list(GRIPPER_HINGE), gravcomp=1.0)
    finger.add_joint(name=GRIPPER_JOINT, type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 1, 0], range=[GRIPPER_OPEN, 0.0])
    finger.add_geom(
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[0.04, 0.025, 0.006],
        pos=[0.04, 0, -0.02],
        mass=0.1,
        rgba=dark,
        **touch_nothing,
    )
    spec.add_actuator(
        name=f"{GRIPPER_JOINT}_pos", target=GRIPPER_JOINT, trntype=mujoco.mjtTrn.mjTRN_JOINT
    ).set_to_position(kp=50.0, kv=2.0)


def _fmt(v) -> str:
    return " ".join(f"{float(x):g}" for x in v)


def urdf(arm: bool = True) -> str:
    """The robot as a URDF, for `robot_description`."""
    box = f'<box size="{_fmt(BODY)}"/>'
    links = [f'<link name="base_link"><visual><geometry>{box}</geometry></visual></link>']
    joints = []
    for name, x, y in _wheel_positions():
        link = name.replace("_joint", "")
        links.append(
            f'<link name="{link}"><visual><geometry><cylinder radius="{WHEEL_RADIUS}" length="0.06"/></geometry>'
            "</visual></link>"
        )
        joints.append(
            f'<joint name="{name}" type="continuous"><parent link="base_link"/><child link="{link}"/>'
            f'<origin xyz="{x} {y} -0.02" rpy="-1.5708 0 0"/><axis xyz="0 0 1"/></joint>'
        )
    if arm:
        _arm_urdf(links, joints)
    name = "wheeled_base_arm" if arm else "wheeled_base"
    return f'<?xml version="1.0"?><robot name="{name}">{"".join(links)}{"".join(joints)}</robot>'


def _arm_urdf(links: list[str], joints: list[str]) -> None:
    links.append('<link name="arm_base_link"/>')
    joints.append(
        '<joint name="arm_mount" type="fixed"><parent link="base_link"/><child link="arm_base_link"/>'
        f'<origin xyz="{_fmt(ARM_MOUNT)}" rpy="0 0 0"/></joint>'
    )
    for j in ARM:
        visual = (
            f'<visual><origin xyz="0 0 {j.length / 2:g}"/><geometry><cylinder radius="0.04" '
            f'length="{max(j.length, 0.02):g}"/></geometry></visual>'
        )
        links.append(f'<link name="{j.child}">{visual}</link>')
        joints.append(
            f'<joint name="{j.name}" type="revolute"><parent link="{j.parent}"/><child link="{j.child}"/>'
            f'<origin xyz="{_fmt(j.origin)}" rpy="0 0 0"/><axis xyz="{_fmt(j.axis)}"/>'
            f'<limit lower="{j.lower:g}" upper="{j.upper:g}" effort="150" velocity="{j.velocity:g}"/></joint>'
        )
    xyz, rpy = TOOL_ORIGIN
    links += [f'<link name="{TOOL_FRAME}"/>', '<link name="gripper_finger"/>']
    joints.append(
        f'<joint name="tool0_joint" type="fixed"><parent link="link6"/><child link="{TOOL_FRAME}"/>'
        f'<origin xyz="{_fmt(xyz)}" rpy="{_fmt(rpy)}"/></joint>'
    )
    joints.append(
        f'<joint name="{GRIPPER_JOINT}" type="revolute"><parent link="{TOOL_FRAME}"/><child link="gripper_finger"/>'
        f'<origin xyz="{_fmt(GRIPPER_HINGE)}" rpy="0 0 0"/><axis xyz="0 1 0"/>'
        f'<limit lower="{GRIPPER_OPEN:g}" upper="0" effort="20" velocity="2"/></joint>'
    )


def backend_options(domain_id: int, loopback: bool = True, arm: bool = True) -> dict:
    """What `teleop serve --robot ros2` is told to drive this robot (a robot.toml's keys):
    its domain, its arm's joints, tool's limits and gripper. What a real robot's team
    writes for theirs."""
    options: dict = {"domain_id": domain_id, "loopback": loopback}
    if arm:
        options |= {
            "arm_joints": ARM_JOINTS,
            "gripper_command": "gripper_controller/commands",
            "gripper_joint": GRIPPER_JOINT,
            "gripper_closed": 0.0,
            "gripper_open": GRIPPER_OPEN,
            "arm_floor_z": ARM_FLOOR_Z,
            "arm_keepout": (*ARM_KEEPOUT[0], *ARM_KEEPOUT[1]),
            "arm_stow": ARM_STOW,
            "arm_ready": ARM_READY,
        }
    return options


def backend_toml(options: dict) -> str:
    """`backend_options` as a robot.toml."""

    def value(v) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return f'"{v}"'
        if isinstance(v, (tuple, list)):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return f"{v:g}" if isinstance(v, float) else str(v)

    return "".join(f"{k} = {value(v)}\n" for k, v in options.items())

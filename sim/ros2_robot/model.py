"""The wheeled base: a differential-drive platform of four wheels, its MuJoCo model and
the URDF it publishes on `robot_description`, built from the same numbers.

The body glides on servoed planar joints (x, y, yaw: the velocity the wheels would
give, within the base's limits, as the Spot's sim does); the wheels turn to match, so
`joint_states` reads as a real base's.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco

WHEEL_RADIUS = 0.1
TRACK = 0.5  # m between the left and right wheels
WHEELBASE = 0.4
BODY = (0.6, 0.45, 0.2)  # m
WHEELS = ("front_left_wheel_joint", "front_right_wheel_joint", "rear_left_wheel_joint", "rear_right_wheel_joint")
PLANAR = ("base_x", "base_y", "base_yaw")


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


def build() -> mujoco.MjModel:
    spec = mujoco.MjSpec()
    spec.modelname = "wheeled_base"
    spec.option.timestep = 0.005
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST  # stiff velocity servos stay stable
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[20, 20, 0.1], rgba=[0.5, 0.5, 0.5, 1])
    base = spec.worldbody.add_body(name="base_link", pos=[0, 0, WHEEL_RADIUS + 0.02])
    for name, axis, kind in zip(PLANAR, ([1, 0, 0], [0, 1, 0], [0, 0, 1]), ("slide", "slide", "hinge")):
        jtype = mujoco.mjtJoint.mjJNT_SLIDE if kind == "slide" else mujoco.mjtJoint.mjJNT_HINGE
        base.add_joint(name=name, type=jtype, axis=axis, damping=0.0)
        spec.add_actuator(name=f"{name}_vel", target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT).set_to_velocity(
            kv=2000.0 if kind == "slide" else 100.0
        )
    base.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[b / 2 for b in BODY], mass=40.0, rgba=[0.9, 0.7, 0.1, 1])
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
        )
        spec.add_actuator(name=f"{name}_vel", target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT).set_to_velocity(kv=0.5)
    spec.option.gravity = [0, 0, 0]  # the planar joints carry the body; nothing falls
    return spec.compile()


def urdf() -> str:
    """The base as a URDF, for `robot_description`."""
    box = f'<box size="{BODY[0]} {BODY[1]} {BODY[2]}"/>'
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
    return f'<?xml version="1.0"?><robot name="wheeled_base">{"".join(links)}{"".join(joints)}</robot>'

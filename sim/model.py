"""Composes the simulated Spot: the URDF arm and legs, a gliding base, actuators, the
stereo fisheye camera rig and the lab, all through `mujoco.MjSpec`.

The legs hold their standing pose and do not touch the floor while the base glides on
three actuated joints (x, y, yaw), servoed to a pose integrated from Spot-style velocity
commands. The arm is dynamic: position actuators with Spot-like gains and gravity
compensation, so a gripped object's weight still acts on it.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from sim.fisheye import CubeFace, atlas_layout, faces_needed
from sim.lab import ROBOT_CONAFFINITY, ROBOT_CONTYPE, ROBOT_START, LabObject, add_lab
from teleop_hardware import description as desc
from teleop_hardware.camera import CameraMount

PHYSICS_TIMESTEP = 0.002  # 500 Hz

BASE_JOINTS = ("base_x", "base_y", "base_yaw")
ARM_KP, ARM_KV = 500.0, 40.0  # as Menagerie's Spot arm
GRIPPER_KP, GRIPPER_KV = 40.0, 1.0

SPOT_YELLOW = [0.96, 0.76, 0.08, 1.0]
SPOT_BLACK = [0.12, 0.12, 0.13, 1.0]
#: The wrist's markers: a colour nothing else in the lab has, so a picture finds the gripper.
GRIPPER_MARKER_RGBA = [0.95, 0.1, 0.9, 1.0]
#: The robot's own geoms are in this geom group, so perception rays can leave them out.
ROBOT_GEOM_GROUP = 1


@dataclass(frozen=True)
class CameraRigConfig:
    """Where the stereo pair sits on the body and how each eye is rendered."""

    baseline: float = 0.063  # m, about a human interpupillary distance
    mount: tuple = desc.CAMERA_MOUNT  # eye midpoint in the body frame, at the base of the arm
    pitch_deg: float = desc.CAMERA_PITCH_DEG  # positive tilts the cameras down
    fov_deg: float = 180.0
    face_size: int = 480

    def camera_mount(self) -> CameraMount:
        return CameraMount.centred(self.mount, self.baseline, self.pitch_deg)

    def eye_position(self, side: str) -> np.ndarray:
        return self.camera_mount().eye(side)[0]

    def eye_rotation(self) -> np.ndarray:
        """Eye frame (x forward, y left, z up) in the body frame."""
        return self.camera_mount().eye("left")[1]


def face_camera_name(side: str, face: CubeFace) -> str:
    return f"eye_{side}_{face.name}"


@dataclass
class SimModel:
    """The composed MuJoCo scene: model, camera rig and the lab's labelled objects."""

    model: mujoco.MjModel
    objects: list[LabObject]
    door_targets: dict[str, float]
    rig: CameraRigConfig


def _mat2quat(r: np.ndarray) -> list[float]:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(r, dtype=np.float64).ravel())
    return q.tolist()


def _set_options(spec, rig: CameraRigConfig) -> None:
    """Physics (implicit, elliptic cones, no slip for held objects) and rendering on a CPU."""
    spec.option.timestep = PHYSICS_TIMESTEP
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = 10.0
    spec.option.noslip_iterations = 4  # held objects must not creep out of the jaws (soft contacts slip)
    set_render_options(spec, rig)


def set_render_options(spec, rig: CameraRigConfig) -> None:
    """Rendering the rig's cube faces on a CPU, for any robot that carries the rig."""
    # Rendering cost on a CPU rasteriser: no shadows, no multisampling, coarse tessellation
    # of round shapes (the camera renders ten windows a frame).
    spec.visual.quality.shadowsize = 0
    spec.visual.quality.offsamples = 0
    spec.visual.quality.numslices = 12
    spec.visual.quality.numstacks = 6
    spec.visual.quality.numquads = 1
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.headlight.diffuse = [0.45, 0.45, 0.45]
    atlas_h, atlas_w = atlas_layout(rig.fov_deg, rig.face_size)[1]
    spec.visual.global_.offwidth = max(1280, atlas_w)
    spec.visual.global_.offheight = max(960, atlas_h)
    spec.visual.map.znear = 0.0005  # fractions of the model extent (~35 m): near 2 cm, far 35 m
    spec.visual.map.zfar = 1.0


def _dress_robot(spec) -> None:
    """The robot's geoms (colours, what collides: not the legs), the jaws' grip and the joints' armature."""
    leg_names = set(desc.leg_joint_names())
    arm_bodies = set()
    for b in spec.bodies:
        if b.name.startswith("arm_"):
            arm_bodies.add(b.name)
            b.gravcomp = 1.0
    for g in spec.geoms:
        g.group = ROBOT_GEOM_GROUP
        g.contype, g.conaffinity = ROBOT_CONTYPE, ROBOT_CONAFFINITY
        parent = g.parent.name
        g.rgba = SPOT_BLACK if parent in arm_bodies and "jaw" not in g.name else SPOT_YELLOW
        if parent.endswith(("_hip", "_uleg", "_lleg")):
            g.contype, g.conaffinity = 0, 0  # legs are shown, not simulated for contact
        if "jaw" in g.name:
            g.rgba = [0.25, 0.25, 0.27, 1.0]
            g.condim = 4
            g.friction = [1.5, 0.02, 0.002]

    for j in spec.joints:
        if j.name in desc.ARM_JOINTS:
            j.armature = 0.1
            j.damping = 0.5
        elif j.name == desc.GRIPPER_JOINT:
            j.armature = 0.005
        elif j.name in leg_names:
            j.armature = 0.05


def _add_actuators(spec) -> None:
    """Position servos for the base (with velocity feed-forward), the legs, the arm and the gripper."""

    def position_actuator(joint, kp, kv, force):
        a = spec.add_actuator(name=f"{joint}_pos", target=joint, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        a.set_to_position(kp=kp, kv=kv)
        a.forcelimited, a.forcerange = 1, [-force, force]
        return a

    # Base: a stiff pose servo plus velocity feed-forward, so tracking has no lag.
    for joint, kp, kv, force in (
        ("base_x", 60000.0, 3000.0, 3000.0),
        ("base_y", 60000.0, 3000.0, 3000.0),
        ("base_yaw", 8000.0, 500.0, 800.0),
    ):
        position_actuator(joint, kp, 0.0, force)
        v = spec.add_actuator(name=f"{joint}_vel", target=joint, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        v.set_to_velocity(kv=kv)
        v.forcelimited, v.forcerange = 1, [-force, force]
    for name in desc.leg_joint_names():
        position_actuator(name, 300.0, 10.0, 200.0)
    for name in desc.ARM_JOINTS:
        a = position_actuator(name, ARM_KP, ARM_KV, 1000.0)
        a.ctrlrange, a.ctrllimited = list(spec.joint(name).range), 1
    g = position_actuator(desc.GRIPPER_JOINT, GRIPPER_KP, GRIPPER_KV, 16.0)
    g.ctrlrange, g.ctrllimited = [desc.GRIPPER_OPEN_ANGLE, 0.0], 1


def _add_tool(spec) -> None:
    """The tool point and the gripper's markers (what the operator's ghost is aligned by)."""
    spec.body(desc.TOOL_FRAME).add_site(name="tool", size=[0.005, 0, 0], rgba=[1, 0, 0, 0.5], group=5)
    for i, pos in enumerate(desc.GRIPPER_MARKERS):
        spec.body(desc.TOOL_FRAME).add_geom(
            name=f"gripper_marker_{i}",
            type=mujoco.mjtGeom.mjGEOM_SPHERE,
            pos=list(pos),
            size=[desc.GRIPPER_MARKER_RADIUS, 0, 0],
            rgba=GRIPPER_MARKER_RGBA,
            contype=0,
            conaffinity=0,
            density=0.0,
            group=ROBOT_GEOM_GROUP,
        )


def add_eyes(spec, body, rig: CameraRigConfig) -> None:
    """The stereo fisheye pair: a site per eye and one camera per cube face it needs."""
    eye_rot = rig.eye_rotation()
    for side in ("left", "right"):
        pos = rig.eye_position(side)
        body.add_site(name=f"eye_{side}", pos=pos.tolist(), quat=_mat2quat(eye_rot), size=[0.01, 0, 0], group=5)
        for face in faces_needed(rig.fov_deg):
            body.add_camera(
                name=face_camera_name(side, face), pos=pos.tolist(), quat=_mat2quat(eye_rot @ face.rotation), fovy=90.0
            )
    body.add_geom(
        name="camera_housing",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        pos=(np.asarray(rig.mount) - [0.035, 0, 0]).tolist(),
        size=[0.025, 0.06, 0.02],
        rgba=SPOT_BLACK,
        contype=0,
        conaffinity=0,
        group=ROBOT_GEOM_GROUP,
    )


def build_spec(rig: CameraRigConfig = CameraRigConfig(), with_lab: bool = True):
    spec = mujoco.MjSpec.from_file(str(desc.URDF_PATH))
    spec.modelname = "spot_arm_lab"
    # The URDF repeats each shape as <visual> and <collision>: keep one geom per shape, and
    # keep geoms that only show (legs, ceiling), which discardvisual would drop.
    spec.compiler.discardvisual = False
    for g in list(spec.geoms):
        if g.name.endswith("_visual"):
            spec.delete(g)
    _set_options(spec, rig)
    body = spec.body(desc.BODY_LINK)
    body.pos = [0.0, 0.0, desc.STANDING_HEIGHT]
    body.add_joint(name="base_x", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[1, 0, 0])
    body.add_joint(name="base_y", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0, 1, 0])
    body.add_joint(name="base_yaw", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 0, 1])
    _dress_robot(spec)
    _add_actuators(spec)
    _add_tool(spec)
    add_eyes(spec, body, rig)
    objects, doors = ([], {})
    if with_lab:
        objects, doors = add_lab(spec)
    return spec, objects, doors


def build(rig: CameraRigConfig = CameraRigConfig(), with_lab: bool = True) -> SimModel:
    spec, objects, doors = build_spec(rig, with_lab)
    model = spec.compile()
    return SimModel(model=model, objects=objects, door_targets=doors, rig=rig)


def initial_state(sim: SimModel, data: mujoco.MjData, base_pose=ROBOT_START, arm_q=desc.ARM_STOW) -> None:
    """Standing legs, arm at `arm_q`, base at `base_pose`, doors as built; controls to match."""
    m = sim.model
    mujoco.mj_resetData(m, data)

    def qadr(name):
        return m.jnt_qposadr[m.joint(name).id]

    for name, v in zip(BASE_JOINTS, base_pose):
        data.qpos[qadr(name)] = v
    for leg in desc.LEGS:
        for j, v in desc.LEG_STANDING.items():
            data.qpos[qadr(f"{leg}_{j}")] = v
            data.ctrl[m.actuator(f"{leg}_{j}_pos").id] = v
    for name, v in zip(desc.ARM_JOINTS, arm_q):
        data.qpos[qadr(name)] = v
        data.ctrl[m.actuator(f"{name}_pos").id] = v
    for name, v in sim.door_targets.items():
        data.qpos[qadr(f"{name}_hinge")] = v
        data.ctrl[m.actuator(f"{name}_motor").id] = v
    for name, v in zip(BASE_JOINTS, base_pose):
        data.ctrl[m.actuator(f"{name}_pos").id] = v
    mujoco.mj_forward(m, data)

"""An arm as the IK, the smoothing, the workspace and the ghost need it, from a URDF.

The Spot's arm and an arm of any other make are the same thing to the control loop:
a chain of joints from the body frame to a tool frame, each with its range and speed
from the URDF, a stowed and a ready pose, the workspace the tool may reach and the
gripper's shape for the page. `spot_arm()` is the Spot's from the project's URDF;
`arm_from_urdf()` reads one from a robot's own URDF (its `robot_description`).
"""

from __future__ import annotations

import dataclasses
import functools
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field

import numpy as np

from teleop_hardware import description as desc

#: Joint types that move (a fixed joint only places the next link).
MOVING = ("revolute", "prismatic", "continuous")
#: A continuous joint has no range; the IK gives it one turn either way.
CONTINUOUS_RANGE = 2 * np.pi


@dataclass(frozen=True)
class JointLimits:
    """One joint's range (rad or m) and top speed from its URDF `<limit>`."""

    lower: float
    upper: float
    velocity: float


@dataclass(frozen=True)
class ArmModel:
    """An arm's chain, its limits and poses, in the robot's body frame."""

    name: str
    chain_urdf: str  # the body-to-tool chain alone, without meshes: what the IK loads
    joints: tuple[str, ...]
    tool_frame: str
    body_frame: str
    limits: tuple[JointLimits, ...]
    stow: np.ndarray
    ready: np.ndarray
    shoulder: np.ndarray  # the first joint's origin in the body frame (the workspace's centre)
    reach: float  # the chain's length from the shoulder to the tool
    floor_z: float  # the tool stays above this (body frame)
    keepout_min: np.ndarray  # a box around the body the tool stays out of
    keepout_max: np.ndarray
    gripper_shape: dict = field(default_factory=dict)  # for the page's ghost (see generic_gripper_shape)
    seeds: tuple[np.ndarray, ...] = ()  # starting poses for a global IK solve

    @property
    def dof(self) -> int:
        return len(self.joints)

    def lower(self) -> np.ndarray:
        return np.array([lim.lower for lim in self.limits])

    def upper(self) -> np.ndarray:
        return np.array([lim.upper for lim in self.limits])

    def velocity(self) -> np.ndarray:
        return np.array([lim.velocity for lim in self.limits])

    def workspace(self) -> dict:
        """In the form of limits.toml's [workspace]."""
        return {
            "shoulder": self.shoulder.tolist(),
            "reach": self.reach,
            "floor_z": self.floor_z,
            "body_keepout_min": self.keepout_min.tolist(),
            "body_keepout_max": self.keepout_max.tolist(),
        }


def _xyz(el, attr: str = "xyz") -> np.ndarray:
    return np.array([float(v) for v in (el.get(attr, "0 0 0") if el is not None else "0 0 0").split()])


def _rpy_matrix(rpy) -> np.ndarray:
    r, p, y = rpy
    rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
    return rz @ ry @ rx


def _chain(root, body_frame: str, tool_frame: str) -> list:
    """The joints from `body_frame` down to `tool_frame`, in order; a clear error where
    the URDF has no such chain."""
    links = {link.get("name") for link in root.iter("link")}
    for frame in (body_frame, tool_frame):
        if frame not in links:
            raise ValueError(f"the URDF has no link {frame!r}")
    parent_joint = {j.find("child").get("link"): j for j in root.iter("joint") if j.find("child") is not None}
    chain, link = [], tool_frame
    while link != body_frame:
        joint = parent_joint.get(link)
        if joint is None:
            raise ValueError(f"the URDF has no chain from {body_frame!r} to the tool frame {tool_frame!r}")
        chain.append(joint)
        link = joint.find("parent").get("link")
    return chain[::-1]


def _chain_urdf(name: str, body_frame: str, chain) -> str:
    """A URDF of the chain alone: its links bare (no meshes to find), its joints as given."""
    links = [body_frame] + [j.find("child").get("link") for j in chain]
    parts = [f'<link name="{link}"/>' for link in links]
    parts += [ET.tostring(j, encoding="unicode") for j in chain]
    return f'<?xml version="1.0"?><robot name="{name}">{"".join(parts)}</robot>'


def _limits(joint) -> JointLimits:
    kind, limit = joint.get("type"), joint.find("limit")
    name = joint.get("name")
    if kind == "continuous":
        lower, upper = -CONTINUOUS_RANGE, CONTINUOUS_RANGE
    elif limit is None or limit.get("lower") is None or limit.get("upper") is None:
        raise ValueError(f"the URDF's joint {name!r} has no range (<limit lower= upper=>)")
    else:
        lower, upper = float(limit.get("lower")), float(limit.get("upper"))
    velocity = float(limit.get("velocity", "0")) if limit is not None else 0.0
    if not (np.isfinite(lower) and np.isfinite(upper) and lower < upper):
        raise ValueError(f"the URDF's joint {name!r} has an empty range [{lower}, {upper}]")
    if not velocity > 0:
        raise ValueError(f"the URDF's joint {name!r} has no speed limit (<limit velocity=>)")
    return JointLimits(lower, upper, velocity)


def generic_gripper_shape() -> dict:
    """A gripper the page can draw for an arm whose URDF says nothing of its fingers:
    two jaws either side of the tool point, the second opening on a hinge."""
    return {
        "fixed_jaw": {"centre": [-0.04, 0.0, -0.02], "size": [0.08, 0.05, 0.012]},
        "finger": {"centre": [0.04, 0.0, 0.0], "size": [0.08, 0.05, 0.012]},
        "finger_hinge": [-0.08, 0.0, 0.02],
        "finger_open_angle": -0.8,
        "markers": [[-0.06, 0.035, 0.0], [-0.06, -0.035, 0.0]],
        "marker_radius": 0.01,
    }


def arm_from_urdf(
    urdf: str,
    joints: tuple[str, ...],
    tool_frame: str = "",
    body_frame: str = "base_link",
    floor_z: float | None = None,
    keepout: tuple | None = None,
    stow=None,
    ready=None,
    name: str = "arm",
) -> ArmModel:
    """The arm in a robot's URDF: the chain from `body_frame` to `tool_frame` (default:
    the link after the last arm joint's, down to the chain's end), whose moving joints
    must be `joints`, in order. `floor_z` and `keepout` (a (min, max) box) are where the
    tool may not go, in the body frame; the URDF does not say where the floor or the
    body is. Errors say what in the URDF is missing."""
    try:
        root = ET.fromstring(urdf)
    except ET.ParseError as e:
        raise ValueError(f"the URDF does not parse: {e}") from e
    by_name = {j.get("name"): j for j in root.iter("joint")}
    missing = [j for j in joints if j not in by_name]
    if missing:
        raise ValueError(f"the URDF has no joint {', '.join(missing)}")
    if not tool_frame:
        tool_frame = _chain_end(root, _child(by_name[joints[-1]]))
    chain = _chain(root, body_frame, tool_frame)
    moving = [j.get("name") for j in chain if j.get("type") in MOVING]
    if tuple(moving) != tuple(joints):
        raise ValueError(
            f"the chain from {body_frame!r} to {tool_frame!r} moves {', '.join(moving) or 'nothing'}, "
            f"not the arm joints {', '.join(joints)}"
        )
    limits = tuple(_limits(by_name[j]) for j in joints)
    lower, upper = np.array([lim.lower for lim in limits]), np.array([lim.upper for lim in limits])
    home = np.clip(np.zeros(len(joints)), lower, upper)
    points = _joint_points(chain)
    shoulder = points[0]
    reach = float(sum(np.linalg.norm(b - a) for a, b in zip(points[:-1], points[1:])))
    z = shoulder[2]
    rng = np.random.default_rng(0)  # the same seeds every start
    seeds = tuple(rng.uniform(lower, upper) * 0.8 for _ in range(12))
    return ArmModel(
        name=name,
        chain_urdf=_chain_urdf(name, body_frame, chain),
        joints=tuple(joints),
        tool_frame=tool_frame,
        body_frame=body_frame,
        limits=limits,
        stow=np.clip(np.asarray(home if stow is None else stow, float), lower, upper),
        ready=np.clip(np.asarray(home if ready is None else ready, float), lower, upper),
        shoulder=shoulder,
        reach=reach,
        floor_z=float(z - reach if floor_z is None else floor_z),
        # None given: a box nothing is inside (the robot's body unknown).
        keepout_min=np.asarray(keepout[0] if keepout else np.full(3, -1e3), float),
        keepout_max=np.asarray(keepout[1] if keepout else np.full(3, -1e3), float),
        gripper_shape=generic_gripper_shape(),
        seeds=seeds,
    )


def _child(joint) -> str:
    child = joint.find("child")
    if child is None or not child.get("link"):
        raise ValueError(f"the URDF's joint {joint.get('name')!r} has no child link")
    return str(child.get("link"))


def _chain_end(root, link: str) -> str:
    """Down from `link` through fixed joints, to the link nothing fixed hangs from (a tool frame)."""
    children: dict[str, list[str]] = {}
    for j in root.iter("joint"):
        parent = j.find("parent")
        if j.get("type") == "fixed" and parent is not None:
            children.setdefault(str(parent.get("link")), []).append(_child(j))
    while len(children.get(link, [])) == 1:
        link = children[link][0]
    return link


def _joint_points(chain) -> list[np.ndarray]:
    """Each moving joint's origin and the tool's, in the body frame, at zero."""
    t = np.eye(4)
    points = []
    for j in chain:
        origin = j.find("origin")
        step = np.eye(4)
        step[:3, :3] = _rpy_matrix(_xyz(origin, "rpy"))
        step[:3, 3] = _xyz(origin)
        t = t @ step
        if j.get("type") in MOVING:
            points.append(t[:3, 3].copy())
    points.append(t[:3, 3].copy())
    return points


@functools.cache
def spot_arm() -> ArmModel:
    """The Spot's arm from the project's URDF, with the Spot's poses, workspace and gripper."""
    import tomllib

    from teleop_hardware.description import URDF_PATH

    urdf = URDF_PATH.read_text()
    arm = arm_from_urdf(urdf, desc.ARM_JOINTS, desc.TOOL_FRAME, desc.BODY_LINK, name="spot_arm")
    ws = tomllib.loads((URDF_PATH.parent / "spot_workspace.toml").read_text())
    seeds = tuple(np.array([0.0, sh1, el0, 0.0, wr0, 0.0]) for sh1, el0, wr0 in ws["seeds"])
    return dataclasses.replace(
        arm,
        stow=desc.ARM_STOW.copy(),
        ready=desc.ARM_READY.copy(),
        shoulder=np.asarray(ws["shoulder"], float),
        reach=float(ws["reach"]),
        floor_z=float(ws["floor_z"]),
        keepout_min=np.asarray(ws["body_keepout_min"], float),
        keepout_max=np.asarray(ws["body_keepout_max"], float),
        gripper_shape=desc.gripper_shape(),
        seeds=seeds,
    )
